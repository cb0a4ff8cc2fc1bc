"""The shared radix sort orders keys exactly as numpy.argsort(kind='stable')."""
import numpy as np
import pytest

from devices import cuda_available, simulated
from particlesim.backend import get_backend
from particlesim.radix import RadixSorter


@pytest.mark.parametrize("nbits", [1, 5, 13, 18, 24])
def test_radix_equals_stable_argsort(backend, nbits):
    be = get_backend(backend)
    ks = be.kernel_set("float32")
    n = 300 if (backend == "cuda" and simulated()) else 20011
    rng = np.random.default_rng(nbits)
    keys = rng.integers(0, 2 ** nbits, n).astype(np.int32)
    keys[: n // 3] = keys[0]            # long runs of equal keys test stability
    vals = np.arange(n, dtype=np.int32)
    s = RadixSorter(be, ks, n)
    dk, dv = s.sort(be.asarray(keys), be.asarray(vals), n, nbits)
    order = np.argsort(keys, kind="stable")
    np.testing.assert_array_equal(be.to_host(dv)[:n], order)
    np.testing.assert_array_equal(be.to_host(dk)[:n], keys[order])


def test_radix_partial_prefix(backend):
    """Only the first n entries are sorted; the rest of the buffers is left alone."""
    be = get_backend(backend)
    ks = be.kernel_set("float32")
    keys = np.array([5, 3, 5, 1, 0, 9, 9], np.int32)
    vals = np.arange(7, dtype=np.int32)
    dk, dv = RadixSorter(be, ks, 7).sort(be.asarray(keys), be.asarray(vals), 5, 4)
    np.testing.assert_array_equal(be.to_host(dv)[:5], np.argsort(keys[:5], kind="stable"))


def _sort_and_check(be, ks, keys, nbits):
    n = len(keys)
    vals = np.arange(n, dtype=np.int32)
    dk, dv = RadixSorter(be, ks, max(n, 1)).sort(be.asarray(keys), be.asarray(vals), n, nbits)
    order = np.argsort(keys, kind="stable")
    np.testing.assert_array_equal(be.to_host(dv)[:n], order)
    np.testing.assert_array_equal(be.to_host(dk)[:n], keys[order])


def _sizes(backend):
    """0, 1, a short last tile; the CUDA simulator runs Python per thread: 2^12 there, 2^22 on the CPU."""
    if backend == "cuda" and simulated():
        return [0, 1, 33, 1 << 12]
    return [0, 1, 257, 100_003, 1 << 22]


@pytest.mark.parametrize("kind", ["random", "equal"])
def test_radix_against_numpy_up_to_large_n(backend, kind):
    """Random keys and all-equal keys (every key in one digit: the stability worst case)."""
    be = get_backend(backend)
    ks = be.kernel_set("float32")
    rng = np.random.default_rng(5)
    nbits = 13 if (backend == "cuda" and simulated()) else 22     # 3 passes on the simulator, 2 on the CPU
    for n in _sizes(backend):
        keys = (rng.integers(0, 1 << nbits, n) if kind == "random" else np.full(n, 1234)).astype(np.int32)
        _sort_and_check(be, ks, keys, nbits)


@pytest.mark.skipif(simulated() or not cuda_available(), reason="needs a real CUDA GPU (NUMBA_ENABLE_CUDASIM=0)")
def test_radix_2_22_keys_on_a_cuda_device():
    be = get_backend("cuda")
    ks = be.kernel_set("float32")
    rng = np.random.default_rng(9)
    _sort_and_check(be, ks, rng.integers(0, 1 << 22, 1 << 22).astype(np.int32), 22)
    _sort_and_check(be, ks, np.full(1 << 22, 7, np.int32), 22)
    _sort_and_check(be, ks, rng.integers(0, 1 << 30, 1 << 22).astype(np.int32), 30)
