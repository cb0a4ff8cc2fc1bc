"""The n-body model under MPI: the ring algorithm gives the serial trajectory (float64, 1e-12)."""
import numpy as np
import pytest

from particlesim.mpi.driver import MPISimulation
from particlesim.scene import validate
from particlesim.simulation import make_simulation
from scenes import collective_assert, compare_to_serial

RTOL = 1e-12


def _scene(integrator, init="plummer", count=90):
    return validate({"scene": {"model": "nbody", "dt": 0.01, "precision": "float64", "seed": 8, "check_every": 5},
                     "box": {"lo": [-3.0] * 3, "hi": [3.0] * 3, "boundary": "open"},
                     "nbody": {"init": init, "count": count, "softening": 0.05, "integrator": integrator}},
                    "<mpi nbody scene>")


@pytest.mark.parametrize("integrator,steps", [("leapfrog", 30), ("yoshida4", 8)])
def test_nbody_ring_equals_serial(comm, integrator, steps):
    """A Plummer sphere: every rank owns its slab's bodies (the bodies cross slab faces as they
    orbit), the ring passes all of them round; positions, velocities and accelerations stay
    the serial run's to 1e-12, and so do the collective energy and the root's observables."""
    sc = _scene(integrator)
    ser = make_simulation(sc)
    par = MPISimulation(sc)
    ok, msg = True, ""
    for k in range(0, steps, 2):
        ser.step(2)
        par.step(2)
        good, why = compare_to_serial(par, ser, k + 2, ("pos", "vel", "nbody_acc"),
                                      {"pos": 1.0, "vel": 1.0, "nbody_acc": 1.0}, RTOL)
        if ok and not good:
            ok, msg = good, why
    collective_assert(comm, ok, msg)
    e_par, e_ser = par.sim.total_energy(), ser.total_energy()
    collective_assert(comm, abs(e_par - e_ser) < RTOL * abs(e_ser), f"energy {e_par!r} vs serial {e_ser!r}")
    obs = par.observables()
    collective_assert(comm, abs(obs["potential_energy"] - ser.potential_energy()) < RTOL, f"observables {obs}")
    counts = par.slab_counts()
    collective_assert(comm, counts.sum() == 90 and (comm.size == 1 or counts.max() < 90),
                      f"bodies per rank {counts.tolist()}")


def test_nbody_ring_with_empty_rank(comm):
    """The Kepler pair: at most two ranks own a body, the others pass empty blocks on."""
    sc = _scene("leapfrog", "kepler", 2)
    ser, par = make_simulation(sc), MPISimulation(sc)
    ser.step(20)
    par.step(20)
    ok, msg = compare_to_serial(par, ser, 20, ("pos", "vel"), {"pos": 1.0, "vel": 1.0}, RTOL)
    collective_assert(comm, ok, msg)
    e = par.sim.total_energy()
    collective_assert(comm, abs(e - ser.total_energy()) < 1e-14, f"energy {e!r}")
    collective_assert(comm, np.isfinite(e), "energy is not finite")
