"""DEM under MPI: the serial trajectory, id conservation, load balance (run under mpirun -n 1..4)."""
import numpy as np
import pytest

from particlesim.mpi.decomposition import imbalance
from particlesim.mpi.driver import MPISimulation
from particlesim.simulation import Simulation
from scenes import cluster_scene, collective_assert, compare_to_serial, mixing_scene, slab0_scene

RTOL = 1e-9


@pytest.mark.parametrize("case", ["walls-periodic-z", "periodic-x", "periodic-x-verlet-list"])
def test_dem_trajectory_equals_serial(comm, case):
    if case == "walls-periodic-z":
        sc = mixing_scene(300, ("reflect", "periodic", "periodic"), mpi={"balance_every": 25})
        steps = 200
    else:
        # with a Verlet list (skin = half a radius) the ghosts are kept and refreshed between builds
        skin = 0.00625 if case.endswith("list") else 0.0
        sc = mixing_scene(300, ("periodic", "periodic", "periodic"), mpi={"axis": "x", "balance_every": 10},
                          seed=11, skin=skin)
        steps = 120
    ser = Simulation(sc)
    par = MPISimulation(sc)
    scale = {"pos": 0.4, "vel": 0.1}
    ok, msg = True, ""
    for k in range(0, steps, 4):
        ser.step(4)
        par.step(4)
        good, m = compare_to_serial(par, ser, k + 4, ("pos", "vel"), scale, RTOL)
        if not good and ok:
            ok, msg = False, m
    collective_assert(comm, ok, msg)
    # particles really crossed slab faces and periodic boundaries
    moved = comm.allreduce(par.traffic.particles["migrate"])
    assert comm.size == 1 or moved > 50
    if case.endswith("list"):
        nl = par.sim.nlist
        builds = comm.allgather(nl.builds)
        collective_assert(comm, len(set(builds)) == 1 and nl.builds < nl.passes,
                          f"Verlet list builds per rank {builds} in {nl.passes} passes")


def test_ids_conserved_when_a_slab_empties(comm):
    """A drifting cluster crosses every slab face and the periodic boundary; slabs empty and refill."""
    sc = cluster_scene()
    ser = Simulation(sc)
    par = MPISimulation(sc)
    n = ser.n
    empty_seen = False
    ok, msg = True, ""
    for k in range(200):
        ser.step(1)
        par.step(1)
        counts = comm.allgather(par.sim.state.n)
        empty_seen |= min(counts) == 0
        ids = par.gather(("id",))
        if comm.rank == 0 and ok:
            if not np.array_equal(ids["id"], np.arange(n)):
                ok, msg = False, f"step {k + 1}: ids are not exactly 0..{n - 1} once each"
        if k % 20 == 19:  # every rank, whatever the root found so far: the gather is collective
            good, why = compare_to_serial(par, ser, k + 1, ("pos", "vel"), {"pos": 0.4, "vel": 0.1}, RTOL)
            if ok and not good:
                ok, msg = good, why
    collective_assert(comm, ok, msg)
    if comm.size > 1:
        assert empty_seen, "no slab emptied: the test scene does not test empty ranks"


def test_rebalance_from_one_slab(comm):
    sc = slab0_scene()
    par = MPISimulation(sc)
    counts = par.slab_counts()
    if comm.size > 1:
        assert par.balance_count >= 1
        assert imbalance(counts) < 1.1, f"counts {counts.tolist()}"
        thick = np.diff(par.dec.bounds)
        assert thick.min() >= par.dec.min_cells
    assert counts.sum() == sc["particles"]["count"]
    par.step(5)
    h = par.gather(("id",))
    ok = comm.rank != 0 or np.array_equal(h["id"], np.arange(sc["particles"]["count"]))
    collective_assert(comm, ok, "ids lost or duplicated after rebalancing")


@pytest.mark.filterwarnings("ignore:.*overlap the \\[collider\\]")
def test_dem_collider_equals_serial(comm):
    """The collider is a parameter every rank holds: a moving, then moved, collider gives the
    serial trajectory."""
    from particlesim.scene import scene_from_text
    base = mixing_scene(300, ("periodic", "periodic", "periodic"), mpi={"axis": "x"}, seed=11)
    sc = scene_from_text(base.text + "\n[collider]\ncenter = [-0.1, 0.0, 0.0]\nradius = 0.06\n"
                         "velocity = [0.005, 0.0, 0.0]\nrestitution = 0.7\n", "<mpi collider>")
    ser, par = Simulation(sc), MPISimulation(sc)
    ok, msg = True, ""
    for k in range(0, 20, 10):
        if k == 10:
            for sim in (ser, par.sim):
                sim.move_collider(sim.collider.center + [0.0, 0.004, 0.0])
        ser.step(10)
        par.step(10)
        good, m = compare_to_serial(par, ser, k + 10, ("pos", "vel"), {"pos": 0.4, "vel": 0.1}, RTOL)
        if not good and ok:
            ok, msg = False, m
    collective_assert(comm, ok, msg)
    assert np.array_equal(par.sim.collider.center, ser.collider.center)
