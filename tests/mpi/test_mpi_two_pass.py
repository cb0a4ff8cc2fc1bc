"""A model registered from tests/ runs under mpirun with the serial answer: the two-pass model
(density, ghost refresh, a force reading the neighbours' densities), and the DEM energy check
made collective (ghost pairs in the contact energy, one global reference)."""
import os
import sys
import warnings

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(__file__)))

from particlesim.mpi.driver import MPISimulation  # noqa: E402
from particlesim.simulation import Simulation  # noqa: E402
from scenes import collective_assert, compare_to_serial, mixing_scene  # noqa: E402
from two_pass_model import two_pass_scene  # noqa: E402

RTOL = 1e-12


@pytest.mark.parametrize("boundary", ["reflect", "periodic"])
def test_two_pass_model_equals_serial(comm, boundary):
    sc = two_pass_scene(360, boundary=boundary)
    ser = Simulation(sc)
    par = MPISimulation(sc)
    ok, msg = True, ""
    for k in range(0, 40, 5):
        ser.step(5)
        par.step(5)
        good, m = compare_to_serial(par, ser, k + 5, ("pos", "vel", "tp_density"),
                                    {"pos": 1.0, "vel": 0.01, "tp_density": 1.0}, RTOL)
        if not good and ok:
            ok, msg = False, m
    collective_assert(comm, ok, msg)
    # the particles moved between slabs, and the ghosts' densities were refreshed each step
    moved = comm.allreduce(par.traffic.particles["migrate"])
    refreshed = comm.allreduce(par.traffic.particles.get("refresh", 0))
    assert comm.size == 1 or (moved > 0 and refreshed > 0)


def test_energy_check_is_collective(comm):
    """The contact energy sums ghost pairs and the energy check sees the global total: equal to
    the serial run's on every rank."""
    sc = mixing_scene(300, ("reflect", "periodic", "periodic"), mpi={"balance_every": 25})
    ser = Simulation(sc)
    par = MPISimulation(sc)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no spurious EnergyWarning
        ser.step(100)
        par.step(100)
    e_ser = ser.total_energy()
    e_par = par.sim.total_energy()
    ce_ser, ce_par = ser.contact_energy(), par.sim.contact_energy()
    assert ce_ser > 0, "the scene must have contacts"
    collective_assert(comm, np.isclose(ce_par, ce_ser, rtol=1e-9), f"contact energy {ce_par} vs serial {ce_ser}")
    collective_assert(comm, np.isclose(e_par, e_ser, rtol=1e-9), f"total energy {e_par} vs serial {e_ser}")
    # the reference the check compares against is the global one on every rank
    ref = comm.allgather(par.sim._energy_ref[1])
    collective_assert(comm, np.allclose(ref, ser._energy_ref[1], rtol=1e-9), f"references {ref} vs {ser._energy_ref}")
