"""Serial pieces of particlesim.mpi: message packing on both backends, slab balancing."""
import numpy as np
import pytest

from particlesim.backend import get_backend
from particlesim.mpi.decomposition import (DecompositionError, SlabDecomposition, balance_shift, choose_axis,
                                           imbalance, slab_counts)
from particlesim.mpi.halo import Layout, Packer
from particlesim.state import ParticleState, register_attribute

register_attribute("mpi_test_quat", 4, "real")
register_attribute("mpi_test_tag", 1, np.int32)
NAMES = ("pos", "vel", "radius", "id", "mpi_test_quat", "mpi_test_tag")


def test_pack_unpack_round_trip(backend):
    rs = np.random.default_rng(1)
    n = 24
    be = get_backend(backend)
    src = ParticleState(be, np.float32, n, NAMES)
    src.set(n, pos=rs.random((n, 3)), vel=rs.normal(size=(n, 3)), radius=rs.random(n),
            id=rs.permutation(1000)[:n].astype(np.int64), mpi_test_quat=rs.normal(size=(n, 4)),
            mpi_test_tag=rs.integers(-9, 9, n).astype(np.int32))
    pick = np.array([5, 0, 23, 7, 7, 11], np.int64)
    buf = Packer(src).pack(be.asarray(pick), len(pick))
    assert buf.dtype == np.uint8 and len(buf) == Layout(src).nbytes(len(pick))
    dst = ParticleState(be, np.float32, 8, NAMES)
    dst.n = 2
    Packer(dst).unpack(buf, len(pick), 2)
    dst.n = 8
    a, b = src.to_host(), dst.to_host()
    for name in NAMES:
        assert np.array_equal(b[name][2:], a[name][pick]), name


def test_balance_shift_evens_out_a_clustered_histogram():
    rs = np.random.default_rng(0)
    hist = np.zeros(160, np.int64)
    np.add.at(hist, rs.integers(0, 40, 400), 1)          # every particle in the first quarter
    start = np.array([0, 40, 80, 120, 160])
    assert imbalance(slab_counts(hist, start)) == 4.0
    b = balance_shift(hist, start, min_cells=1, threshold=1.05, iterations=30)
    assert b[0] == 0 and b[-1] == 160 and np.all(np.diff(b) >= 1)
    assert imbalance(slab_counts(hist, b)) < 1.1
    # determinism and minimum thickness
    assert np.array_equal(b, balance_shift(hist, start, 1, 1.05, 30))
    b3 = balance_shift(hist, start, min_cells=3, threshold=1.0, iterations=30)
    assert np.all(np.diff(b3) >= 3)


def test_decomposition_refuses_too_many_ranks():
    with pytest.raises(DecompositionError, match="at most 4 ranks"):
        SlabDecomposition([0, 0, 0], [1, 1, 1], 2, 4, 5, 0, True, 1)
    d = SlabDecomposition([0, 0, 0], [1, 1, 1], 2, 8, 2, 1, True, 1)
    assert d.neighbour(+1) == 0 and d.neighbour(-1) == 0 and d.cells() == (4, 8)
    assert choose_axis([0, 0, 0], [2, 2, 2]) == 2 and choose_axis([0, 0, 0], [3, 1, 1]) == 0
