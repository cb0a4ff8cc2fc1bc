"""Migration and the halo exchange with attributes of any row count and of every role.

A state with 2- and 4-component attributes (real and integer), a 4-component ghost-role one and
a 4-component scratch one, on slabs of a unit box: migration scatters particles to their owners
exactly, a round trip to other ranks and back gives back exactly the input, the halo delivers
exact copies of the neighbours' face particles, and scratch never travels (ghost receive leaves
it untouched). No scene: the pieces (SlabDecomposition, Migrator, Halo) are driven directly.
"""
import numpy as np
import pytest

from particlesim.backend import get_backend
from particlesim.mpi.decomposition import SlabDecomposition
from particlesim.mpi.halo import Halo, Packer
from particlesim.mpi.migrate import Migrator
from particlesim.state import ATTRIBUTES, ParticleState, register_attribute

register_attribute("mpi_attr_pair2", 2, "real")
register_attribute("mpi_attr_quad4", 4, "real")
register_attribute("mpi_attr_tag2i", 2, np.int32)
register_attribute("mpi_attr_pred4", 4, "real", role="ghost")
register_attribute("mpi_attr_work4", 4, "real", role="scratch")

NAMES = ("pos", "vel", "mpi_attr_pair2", "id", "mpi_attr_work4", "mpi_attr_quad4", "mpi_attr_tag2i",
         "mpi_attr_pred4", "radius")
TRAVEL = tuple(a for a in NAMES if a != "mpi_attr_work4")
CELLS_PER_RANK = 4   # > 2 ghost layers: each face sends its own cells


def _glob(n, seed):
    """The global particle set (the same on every rank), in id order: (n, k) or (n,) arrays."""
    rs = np.random.default_rng(seed)
    out = {"id": 3 + 7 * np.arange(n, dtype=np.int64)}
    for name in NAMES:
        if name == "id":
            continue
        comps, kind, _ = ATTRIBUTES[name]
        shape = (n, comps) if comps > 1 else (n,)
        out[name] = rs.random(shape) if kind == "real" else rs.integers(-10**6, 10**6, shape).astype(kind)
    return out


def _pick(glob, mask):
    return {k: v[mask] for k, v in glob.items()}


def _setup(backend, comm, periodic, host, capacity):
    be = get_backend(backend)
    dec = SlabDecomposition((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 0, CELLS_PER_RANK * comm.size, comm.size,
                            comm.rank, periodic, 1)
    st = ParticleState(be, np.float64, capacity, NAMES)
    st.set(len(host["id"]), **host)
    mig = Migrator(comm, dec, st)
    # the lattice the kernels see: origin 0, inverse cell width g (the box is 1 long)
    mig.set_lattice(be.asarray(np.array([0.0, float(dec.g)]), np.float64),
                    be.asarray(dec.cell_owner, np.int64))
    return be, dec, st, mig


def _assert_state(st, want, names=TRAVEL):
    got = st.to_host(names)
    assert st.n == len(want["id"])
    for name in names:
        assert got[name].dtype == want[name].dtype, name
        assert np.array_equal(got[name], want[name]), name


def _shifted_lattice(be, mig, dec, shift):
    mig.set_lattice(mig.ga, be.asarray((dec.cell_owner + shift) % dec.size, np.int64))


@pytest.mark.parametrize("periodic", [True, False])
def test_travelling_names_and_layout(backend, comm, periodic):
    glob = _glob(8, 0)
    be, dec, st, mig = _setup(backend, comm, periodic, glob, 16)
    assert st.travelling_names == TRAVEL
    halo = Halo(comm, dec, st)
    for p in (Packer(st), mig.packer, halo.packer):
        assert tuple(f[0] for f in p.layout.fields) == TRAVEL
    per = sum(ATTRIBUTES[a][0] * (4 if ATTRIBUTES[a][1] == np.int32 else 8) for a in TRAVEL)
    assert mig.packer.layout.bytes_per_particle == per


@pytest.mark.parametrize("periodic", [True, False])
def test_migration_scatters_exactly(backend, comm, periodic):
    n = 30 * comm.size
    glob = _glob(n, 11)
    start = _pick(glob, np.arange(n) % comm.size == comm.rank)  # anyone's, in id order
    be, dec, st, mig = _setup(backend, comm, periodic, start, n + 8)
    mig.migrate()
    owner = dec.owner_of(glob["pos"][:, 0])
    _assert_state(st, _pick(glob, owner == comm.rank))
    assert comm.allreduce(st.n) == n


@pytest.mark.parametrize("periodic", [True, False])
def test_migration_round_trip(backend, comm, periodic):
    n = 30 * comm.size
    glob = _glob(n, 12)
    owner0 = SlabDecomposition((0.0,) * 3, (1.0,) * 3, 0, CELLS_PER_RANK * comm.size, comm.size, 0,
                               periodic, 1).owner_of(glob["pos"][:, 0])
    mine = _pick(glob, owner0 == comm.rank)
    be, dec, st, mig = _setup(backend, comm, periodic, mine, 4)  # grows on arrival
    for shift in range(1, comm.size):
        # everyone's particles belong `shift` ranks further (several hops without a ring) ...
        _shifted_lattice(be, mig, dec, shift)
        hops = mig.migrate()
        assert hops >= 1
        _assert_state(st, _pick(glob, owner0 == (comm.rank - shift) % comm.size))
        # ... and back
        _shifted_lattice(be, mig, dec, 0)
        mig.migrate()
        _assert_state(st, mine)


@pytest.mark.parametrize("periodic", [True, False])
def test_halo_delivers_exact_copies(backend, comm, periodic):
    n = 30 * comm.size
    glob = _glob(n, 13)
    be, dec, st, mig = _setup(backend, comm, periodic, _pick(glob, np.arange(n) % comm.size == comm.rank), 2 * n)
    mig.migrate()
    n_own = st.n
    owned = st.to_host(NAMES)
    # a scratch pattern over the whole capacity: ghost receive must not write any of it
    pattern = np.random.default_rng(99 + comm.rank).random((4, st.capacity))
    st.arrays["mpi_attr_work4"] = be.asarray(pattern)
    mig.classify(0, n_own)
    halo = Halo(comm, dec, st)
    ng = halo.exchange(mig.cells, n_own)
    assert st.capacity == 2 * n                 # no growth: the scratch check covers every slot
    assert np.array_equal(be.to_host(st["mpi_attr_work4"]), pattern)
    # owned particles unchanged
    got = st.to_host(NAMES)
    for name in TRAVEL:
        assert np.array_equal(got[name][:n_own], owned[name]), name
    # ghosts: phase 1 brings the left neighbour's top cell, phase 2 the right neighbour's bottom
    # cell, each in the sender's (id) order
    cell = np.clip(np.floor(glob["pos"][:, 0] * dec.g), 0, dec.g - 1).astype(np.int64)
    owner = dec.cell_owner[cell]
    blocks = []
    for side in (-1, +1):
        nb = dec.neighbour(side)
        if nb is None:
            continue
        c0, c1 = dec.cells(nb)
        face = c1 - 1 if side < 0 else c0
        blocks.append(np.flatnonzero((owner == nb) & (cell == face)))
    want = np.concatenate(blocks) if blocks else np.zeros(0, np.int64)
    assert ng == len(want) and st.n == n_own + ng
    for name in TRAVEL:
        assert np.array_equal(got[name][n_own:], glob[name][want]), name
