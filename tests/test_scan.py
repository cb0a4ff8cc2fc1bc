"""The multi-block exclusive scan (particlesim.scan) equals numpy.cumsum on both backends.

CPU up to 2^22 counts; the CUDA simulator (it runs every thread in Python) at sizes that
still take every path: one level, two levels (more than 256 x 32 counts), a short last tile,
n = 0 and 1. The 2^22 CUDA case runs on a real GPU only (gpu/check.sh selects it by 'cuda').
"""
import numpy as np
import pytest

from devices import cuda_available, simulated
from particlesim.backend import get_backend
from particlesim.scan import CUDA_TILE, SERIAL_MAX, PrefixSum, exclusive_offsets, prefix_sum


def _sizes(backend, kind):
    if backend == "cuda" and simulated():
        # 0, 1, a short last tile, one level, two levels (> SERIAL_MAX tiles of CUDA_TILE)
        return [0, 1, 33, SERIAL_MAX * CUDA_TILE + 100] if kind == "random" else [0, 1, 4096 + 7]
    return [0, 1, 63, 65, 4097, 300_001, 1 << 22]


def _check_offsets(be, ks, cnt):
    n = len(cnt)
    want = np.concatenate([[0], np.cumsum(cnt, dtype=np.int64)])
    off = be.zeros(max(n, 1), np.int64)
    total = exclusive_offsets(be, ks, be.asarray(cnt if n else np.zeros(1, cnt.dtype)), n, off)
    assert total == want[n]
    np.testing.assert_array_equal(be.to_host(off)[:n], want[:n])


@pytest.mark.parametrize("kind", ["random", "equal", "zeros"])
def test_offsets_equal_numpy_cumsum(backend, kind):
    be = get_backend(backend)
    ks = be.kernel_set("float32")
    rng = np.random.default_rng(7)
    for n in _sizes(backend, kind):
        if kind == "random":
            cnt = rng.integers(0, 1000, n).astype(np.int32)
        elif kind == "equal":
            cnt = np.full(n, 3, np.int32)
        else:
            cnt = np.zeros(n, np.int32)
        _check_offsets(be, ks, cnt)


def test_scan_in_place_writes_the_total_after_the_counts(backend):
    """arr[:m] becomes its exclusive scan and arr[m] the total; entries after m stay untouched;
    a second, smaller scan reuses the level buffers (no allocation)."""
    be = get_backend(backend)
    ks = be.kernel_set("float32")
    m = SERIAL_MAX * CUDA_TILE + 100 if (backend == "cuda" and simulated()) else 1_000_003
    rng = np.random.default_rng(3)
    host = np.concatenate([rng.integers(0, 50, m), [0, -5]]).astype(np.int64)
    arr = be.asarray(host)
    ps = PrefixSum(be, ks)
    ps.scan_in_place(arr, m)
    got = be.to_host(arr)
    np.testing.assert_array_equal(got[:m + 1], np.concatenate([[0], np.cumsum(host[:m])]))
    assert got[m + 1] == -5
    levels = [a for a in ps._levels]
    ps.scan_in_place(be.asarray(host[:1001]), 1000)
    assert all(a is b for a, b in zip(levels, ps._levels))


def test_int32_counts_into_int64_offsets_beyond_2_31(backend):
    """Totals past 2^31 (int32 counts, int64 offsets) do not wrap."""
    be = get_backend(backend)
    ks = be.kernel_set("float32")
    n = 3000 if (backend == "cuda" and simulated()) else 100_000
    cnt = np.full(n, 2_000_000, np.int32)
    _check_offsets(be, ks, cnt)


def test_prefix_sum_is_one_per_kernel_set():
    be = get_backend("cpu")
    ks = be.kernel_set("float32")
    assert prefix_sum(be, ks) is prefix_sum(be, ks)


@pytest.mark.skipif(simulated() or not cuda_available(), reason="needs a real CUDA GPU (NUMBA_ENABLE_CUDASIM=0)")
def test_scan_2_22_counts_on_a_cuda_device():
    be = get_backend("cuda")
    ks = be.kernel_set("float32")
    rng = np.random.default_rng(11)
    for kind in ("random", "equal"):
        cnt = (rng.integers(0, 1000, 1 << 22) if kind == "random" else np.ones(1 << 22)).astype(np.int32)
        _check_offsets(be, ks, cnt)
