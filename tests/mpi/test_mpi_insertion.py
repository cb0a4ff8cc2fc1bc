"""The DEM pour under MPI: the births (places, ids, counts) are the serial ones for every rank
count. Run under ``mpirun -n 1, 2, 3``."""
import numpy as np

from particlesim.mpi.driver import MPISimulation
from particlesim.scene import validate
from particlesim.simulation import Simulation
from scenes import collective_assert, compare_to_serial

RTOL = 1e-9


def pour_scene():
    """Spheres poured from a long slot along z (the slab axis): births land in every slab,
    above a few spheres already on the floor, at three insertion steps."""
    raw = {
        "scene": {"name": "mpi-pour", "dt": 2e-4, "precision": "float64", "integrator": "velocity-verlet",
                  "seed": 7, "gravity": [0.0, -9.81, 0.0], "check_every": 10},
        "box": {"lo": [0.0, 0.0, 0.0], "hi": [0.1, 0.1, 0.6], "boundary": "reflect"},
        "particles": {"count": 20, "radius": 0.005, "mass": 1e-3, "init": "fcc",
                      "region_hi": [0.095, 0.02, 0.595]},
        "collisions": {"stiffness": 200.0, "restitution": 0.5},
        "pour": [{"region_lo": [0.01, 0.06, 0.01], "region_hi": [0.09, 0.09, 0.59], "count": 150,
                  "rate": 1.5e5, "every": 2, "velocity": [0.0, -1.0, 0.0]}],
        "mpi": {"axis": "z", "balance_every": 10},
    }
    return validate(raw, "<mpi pour scene>")


def test_pour_equals_serial(comm):
    sc = pour_scene()
    ser = Simulation(sc)
    par = MPISimulation(sc)
    ok, msg = True, ""
    for k in range(0, 12, 4):
        ser.step(4)
        par.step(4)
        good, m = compare_to_serial(par, ser, k + 4, ("pos", "vel"), {"pos": 0.1, "vel": 1.0}, RTOL)
        if not good and ok:
            ok, msg = False, m
    collective_assert(comm, ok, msg)
    total = comm.allreduce(par.sim.state.n)
    collective_assert(comm, total == ser.n == 170 and par.sim.pour.next_id == ser.pour.next_id,
                      f"{total} spheres under MPI, {ser.n} serially (170 expected)")
    counts = comm.allgather(par.sim.state.n)
    collective_assert(comm, comm.size == 1 or min(counts) > 0, f"spheres per rank {counts}")
    np.testing.assert_array_equal(par.sim.pour.born, ser.pour.born)
