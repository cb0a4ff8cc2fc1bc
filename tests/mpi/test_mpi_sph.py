"""SPH under MPI: ``mpirun -n P`` gives the serial answer (float64, short runs, 1e-9).

A 2-D dam break crosses the slab faces (the front runs along x, the longest axis, which the
slabs cut): the density pass's ghosts are refreshed before the force pass (summation: Mueller;
continuity: WCSPH, whose carried density travels with the particles), the boundary particles
stay with the ranks that own their cells, and an emitter's births are shared between the ranks.
"""
import numpy as np
import pytest

from particlesim.mpi.driver import MPISimulation
from particlesim.scene import validate
from particlesim.simulation import Simulation
from scenes import collective_assert, compare_to_serial

RTOL = 1e-9


def dam_scene(solver, integrator="symplectic", emitter=False, skin=None):
    a = 0.05
    sph = {"solver": solver, "dims": 2, "spacing": a / 8, "integrator": integrator}
    if skin is not None:
        sph["skin"] = skin
    raw = {"scene": {"model": "sph", "dt": 0.004, "precision": "float64", "gravity": [0.0, -9.81, 0.0],
                     "check_every": 5},
           "box": {"lo": [0.0, 0.0, -0.01], "hi": [5 * a, 2.5 * a, 0.01], "boundary": "reflect",
                   "wall_restitution": 0.0},
           "sph": sph,
           "fluid": [{"lo": [0.0, 0.0, 0.0], "hi": [a, 2 * a, 0.0]}],
           "mpi": {"balance_every": 5}}
    if emitter:
        raw["emitters"] = [{"center": [3 * a, 2 * a, 0.0], "direction": [0.0, -1.0, 0.0], "radius": a / 4,
                            "speed": 0.5, "stop": 0.05}]
    return validate(raw)


@pytest.mark.parametrize("solver,integrator,emitter,skin", [
    ("wcsph", "symplectic", False, None),
    ("mueller", "symplectic", True, None),
    ("wcsph", "predictor-corrector", False, 0.0),
])
def test_sph_equals_serial(comm, solver, integrator, emitter, skin):
    sc = dam_scene(solver, integrator, emitter, skin)
    ser = Simulation(sc)
    par = MPISimulation(sc)
    ok, msg = True, ""
    for k in range(0, 20, 5):
        ser.step(5)
        par.step(5)
        good, m = compare_to_serial(par, ser, k + 5, ("pos", "vel", "sph_rho"),
                                    {"pos": 0.1, "vel": 1.0, "sph_rho": 1000.0}, RTOL)
        if not good and ok:
            ok, msg = False, m
    collective_assert(comm, ok, msg)
    # the same substeps (the adaptive step comes from global maxima), mass and no leaks
    collective_assert(comm, par.sim.last_substeps == ser.last_substeps,
                      f"substeps {par.sim.last_substeps} vs {ser.last_substeps}")
    nf = comm.allreduce(par.sim.fluid_count())
    collective_assert(comm, nf == ser.fluid_count(), f"fluid {nf} vs {ser.fluid_count()}")
    collective_assert(comm, par.sim.leaks() == 0, "leaks")
    moved = comm.allreduce(par.traffic.particles["migrate"])
    assert comm.size == 1 or moved > 0
    if solver == "mueller":
        refreshed = comm.allreduce(par.traffic.particles.get("refresh", 0))
        assert comm.size == 1 or refreshed > 0
    obs = par.observables()
    collective_assert(comm, np.isclose(obs["fluid_mass"], ser.observables()["fluid_mass"], rtol=0),
                      "fluid mass differs")
