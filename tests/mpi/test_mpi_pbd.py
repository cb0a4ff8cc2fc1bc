"""PBD under MPI: ``mpirun -n P`` gives the serial answer (float64, short runs, 1e-9).

Bonds are found by particle id among the owned and ghost rows, so they hold across the slab
faces and through migration: a free rope thrown along the slab axis crosses the slab faces (its
particles migrate), and a small cloth with particle-particle contacts falls
onto a sphere that straddles the slab faces. The ghosts' predicted positions are refreshed
before each Jacobi iteration.
"""
import numpy as np
import pytest

from particlesim.mpi.driver import MPISimulation
from particlesim.scene import validate
from particlesim.simulation import Simulation
from scenes import collective_assert, compare_to_serial

RTOL = 1e-9


def swing_scene():
    """A free 16-particle rope thrown along x (the slab axis), bending as it falls."""
    return validate({
        "scene": {"model": "pbd", "dt": 4e-3, "precision": "float64", "gravity": [0.0, -9.81, 0.0]},
        "box": {"lo": [-1.2, -1.2, -0.3], "hi": [1.2, 0.3, 0.3]},
        "pbd": {"body": "rope", "count": 16, "start": [-1.0, 0.0, 0.0], "end": [0.6, 0.0, 0.0], "pins": [],
                "velocity": [2.5, 1.0, 0.0],
                "compliance": 1e-5, "bending": True, "bend_compliance": 1e-2, "iterations": 4,
                "self_collision": True},
        "mpi": {"balance_every": 5}}, "<mpi pbd rope>")


def cloth_scene():
    """An 8 x 8 cloth pinned at two corners over a sphere; x is the longest axis."""
    return validate({
        "scene": {"model": "pbd", "dt": 4e-3, "precision": "float64", "gravity": [0.0, -9.81, 0.0],
                  "global_damping": 0.5},
        "box": {"lo": [-1.2, -1.0, -0.8], "hi": [1.2, 0.5, 0.8], "wall_restitution": 0.0},
        "pbd": {"body": "cloth", "origin": [-0.35, 0.1, -0.35], "u": [0.7, 0.0, 0.0], "v": [0.0, 0.0, 0.7],
                "nu": 8, "nv": 8, "pins": [0, 7], "particle_mass": 0.002, "compliance": 1e-6,
                "bend_compliance": 0.05, "iterations": 4, "spheres": [[0.0, -0.2, 0.05, 0.2]], "friction": 0.5},
        "mpi": {"balance_every": 5}}, "<mpi pbd cloth>")


@pytest.mark.parametrize("make", [swing_scene, cloth_scene], ids=["rope", "cloth"])
def test_pbd_equals_serial(comm, make):
    sc = make()
    ser = Simulation(sc)
    par = MPISimulation(sc)
    ok, msg = True, ""
    # the rope: 15 steps (every MPI message costs on an oversubscribed machine), the cloth 30
    every = 5 if make is swing_scene else 10
    for k in range(0, 3 * every, every):
        ser.step(every)
        par.step(every)
        good, m = compare_to_serial(par, ser, k + every, ("pos", "vel"), {"pos": 1.0, "vel": 10.0}, RTOL)
        if not good and ok:
            ok, msg = False, m
    collective_assert(comm, ok, msg)
    # the bonds and rest lengths travelled with their particles
    h = par.gather(("id", "pbd_bond", "pbd_rest"))
    s = ser.host_state(("id", "pbd_bond", "pbd_rest"))
    if comm.rank == 0:
        ok = np.array_equal(h["pbd_bond"], s["pbd_bond"]) and np.array_equal(h["pbd_rest"], s["pbd_rest"])
    collective_assert(comm, ok, "bond slots changed on the way")
    obs, ref = par.observables(), ser.observables()
    collective_assert(comm, np.isclose(obs["strain_max"], ref["strain_max"], rtol=1e-6, atol=1e-12),
                      f"strain {obs['strain_max']} vs {ref['strain_max']}")
    if comm.size > 1:
        moved = comm.allreduce(par.traffic.particles["migrate"])
        refreshed = comm.allreduce(par.traffic.particles.get("refresh", 0))
        collective_assert(comm, refreshed > 0, "no ghost refresh")
        if make is swing_scene:
            collective_assert(comm, moved > 0, "no particle migrated")
