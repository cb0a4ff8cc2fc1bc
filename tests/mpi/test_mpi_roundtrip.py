"""Round trips (mpi4py-fft style): pack then unpack, halo out and back, migrate out and back."""
import numpy as np

from particlesim.backend import get_backend
from particlesim.mpi.driver import MPISimulation
from particlesim.mpi.halo import Packer
from particlesim.mpi.ids import BlockIds, EmissionIds
from particlesim.state import ParticleState, register_attribute
from scenes import mixing_scene

register_attribute("mpi_test_quat", 4, "real")
register_attribute("mpi_test_tag", 1, np.int32)
NAMES = ("pos", "vel", "force", "radius", "inv_mass", "id", "mpi_test_quat", "mpi_test_tag")


def _state(n, seed):
    rs = np.random.default_rng(seed)
    st = ParticleState(get_backend("cpu"), np.float64, n, NAMES)
    st.set(n, pos=rs.random((n, 3)), vel=rs.normal(size=(n, 3)), force=rs.normal(size=(n, 3)),
           radius=rs.random(n), inv_mass=rs.random(n), id=rs.permutation(10 * n)[:n].astype(np.int64),
           mpi_test_quat=rs.normal(size=(n, 4)), mpi_test_tag=rs.integers(-5, 5, n).astype(np.int32))
    return st


def test_pack_unpack_returns_the_input_exactly(comm):
    src = _state(57, comm.rank)
    pick = np.array([3, 0, 56, 17, 17 + 1, 40], np.int64)
    buf = Packer(src).pack(pick, len(pick))
    assert buf.dtype == np.uint8  # bytes, no pickling
    dst = _state(10, 99)
    dst.grow(16)
    Packer(dst).unpack(buf, len(pick), 10)
    dst.n = 16
    a, b = src.to_host(), dst.to_host()
    for name in NAMES:
        assert np.array_equal(b[name][10:], a[name][pick]), name
        assert b[name].dtype == a[name].dtype


def test_halo_out_and_back(comm):
    """The ghosts each rank receives are, bit for bit, what the neighbours packed; sent back, they
    equal the sender's message."""
    sc = mixing_scene(200, ("periodic", "periodic", "periodic"), mpi={"balance": False}, seed=2)
    par = MPISimulation(sc)
    if comm.size == 1:
        return
    st = par.sim.state
    par.sim.step(1)  # a full exchange happened inside the force pass
    n_own = st.n
    st.n = n_own
    par.migrator.classify(0, n_own)
    ng = par.halo.exchange(par.migrator.cells, n_own)
    plan = par.halo._plan
    packer = Packer(st)
    from particlesim.mpi.halo import sendrecv_message
    ok = True
    for phase, (side, idx, m, offset, mr) in enumerate(plan):
        # what this rank sent in this phase, and the ghosts it got from the other side
        sent = packer.pack(idx, m).copy()
        ghosts = np.arange(offset, offset + mr, dtype=np.int64)
        back = packer.pack(ghosts, mr)
        # return the ghosts to where they came from: reverse direction
        rbuf, got = sendrecv_message(comm, packer, back, mr, par.dec.neighbour(-side), par.dec.neighbour(side),
                                     900 + 2 * phase)
        ok &= got == m and np.array_equal(rbuf[:len(sent)], sent)
    st.n = n_own
    assert ng == sum(p[4] for p in plan)
    assert comm.allreduce(0 if ok else 1) == 0


def test_migrate_out_and_back(comm):
    sc = mixing_scene(200, mpi={"balance": False}, seed=4)
    par = MPISimulation(sc)
    st = par.sim.state
    before = st.to_host()
    n_before = comm.allgather(st.n)
    if comm.size > 1:
        be = par.sim.be
        owner = par.dec.cell_owner
        # everyone's particles belong to the next rank ...
        par.migrator.set_lattice(par.ga, be.asarray((owner + 1) % comm.size, np.int64))
        par.migrator.migrate()
        assert st.n == n_before[(comm.rank - 1) % comm.size]
        # ... and back
        par.migrator.set_lattice(par.ga, be.asarray(owner, np.int64))
        par.migrator.migrate()
    after = st.to_host()
    for name in st.names:
        assert np.array_equal(after[name], before[name]), name


def test_ids_unique_without_communication(comm):
    # P-independent emission ids: the same on every rank, whatever P
    e = EmissionIds(base=1000)
    a = np.concatenate([e.take(m) for m in (3, 0, 5, 1)])
    assert np.array_equal(a, 1000 + np.arange(9))
    assert all(np.array_equal(x, a) for x in comm.allgather(a))
    # rank-strided blocks: unique across ranks
    b = BlockIds(base=5000, rank=comm.rank, size=comm.size, block=4)
    mine = np.concatenate([b.take(m) for m in (3, 2, 7, 1)])
    every = np.concatenate(comm.allgather(mine))
    assert len(np.unique(every)) == len(every) == 13 * comm.size
    assert every.min() >= 5000
