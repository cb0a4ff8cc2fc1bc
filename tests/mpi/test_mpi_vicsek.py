"""The Vicsek model under MPI: 2-D periodic, the serial trajectory (ghosts in the neighbour pass)."""
import numpy as np

from particlesim.mpi.driver import MPISimulation
from particlesim.scene import load_scene
from particlesim.simulation import make_simulation
from scenes import collective_assert, compare_to_serial

RTOL = 1e-9
STEPS = 50


def _scene():
    # 256 boids at density 4 in an 8 x 8 periodic square; v0 = 0.1: over 50 steps a boid moves
    # 5 lengths, so boids cross the slab faces and the periodic boundary
    return load_scene("vicsek", ["particles.count=256", "scene.steps=50", "box.lo=[0.0, 0.0, -1.0]",
                                 "box.hi=[8.0, 8.0, 1.0]", "boids.v0=0.1", "boids.eta=0.8",
                                 "mpi.balance_every=10"])


def test_vicsek_equals_serial(comm):
    sc = _scene()
    ser = make_simulation(sc)
    par = MPISimulation(sc)
    names = ("pos", "vel", "id", "heading")
    ok, msg = True, ""
    ghosts = 0
    for k in range(0, STEPS, 5):
        ser.step(5)
        par.step(5)
        ghosts += par.n_ghost
        good, why = compare_to_serial(par, ser, k + 5, names,
                                      {"pos": 8.0, "vel": 0.1, "heading": 1.0}, RTOL)
        if ok and not good:
            ok, msg = good, why
    collective_assert(comm, ok, msg)
    ghosts = comm.allreduce(ghosts)
    collective_assert(comm, comm.size == 1 or ghosts > 0, "no ghosts were exchanged")
    obs = par.observables()
    if comm.rank == 0:
        want = ser.observables()
        ok = all(np.isclose(obs[key], want[key], rtol=1e-9, atol=1e-12) for key in want)
        msg = f"observables {obs} != serial {want}"
    collective_assert(comm, ok, msg)
