"""Position-based fluids under MPI: ``mpirun -n P`` gives the serial answer (float64, short runs, 1e-9).

A 2-D dam break crosses the slab faces (the front runs along x, which the slabs cut); every
constraint iteration's lambda and positions, the velocities and the vorticity are refreshed on
the ghosts between the passes, and the boundary particles stay with the ranks that own them.
"""
import numpy as np
import pytest

from particlesim.mpi.driver import MPISimulation
from particlesim.scene import validate
from particlesim.simulation import Simulation
from scenes import collective_assert, compare_to_serial

RTOL = 1e-9


def dam_scene(skin=None, vorticity=0.05):
    a = 0.05
    pbf = {"dims": 2, "spacing": a / 8, "iterations": 3, "vorticity": vorticity}
    if skin is not None:
        pbf["skin"] = skin
    raw = {"scene": {"model": "pbf", "dt": 0.003, "precision": "float64", "gravity": [0.0, -9.81, 0.0],
                     "check_every": 5},
           "box": {"lo": [0.0, 0.0, -0.01], "hi": [5 * a, 2.5 * a, 0.01], "boundary": "reflect",
                   "wall_restitution": 0.0},
           "pbf": pbf,
           "fluid": [{"lo": [0.0, 0.0, 0.0], "hi": [a, 2 * a, 0.0]}],
           "mpi": {"balance_every": 5}}
    return validate(raw)


@pytest.mark.parametrize("skin,vorticity", [(None, 0.05), (0.0, 0.0)])
def test_pbf_equals_serial(comm, skin, vorticity):
    sc = dam_scene(skin, vorticity)
    ser = Simulation(sc)
    par = MPISimulation(sc)
    ok, msg = True, ""
    for k in range(0, 15, 5):
        ser.step(5)
        par.step(5)
        good, m = compare_to_serial(par, ser, k + 5, ("pos", "vel", "sph_rho"),
                                    {"pos": 0.1, "vel": 1.0, "sph_rho": 1000.0}, RTOL)
        if not good and ok:
            ok, msg = False, m
    collective_assert(comm, ok, msg)
    nf = comm.allreduce(par.sim.fluid_count())
    collective_assert(comm, nf == ser.fluid_count(), f"fluid {nf} vs {ser.fluid_count()}")
    collective_assert(comm, par.sim.leaks() == 0, "leaks")
    moved = comm.allreduce(par.traffic.particles["migrate"])
    refreshed = comm.allreduce(par.traffic.particles.get("refresh", 0))
    assert comm.size == 1 or (moved > 0 and refreshed > 0)
    obs, sobs = par.observables(), ser.observables()
    for key in ("density_error_mean", "density_error_max", "fluid_mass"):
        collective_assert(comm, np.isclose(obs[key], sobs[key], rtol=1e-9, atol=1e-12),
                          f"{key}: {obs[key]} vs {sobs[key]}")
