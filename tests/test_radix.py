"""The shared radix sort orders keys exactly as numpy.argsort(kind='stable')."""
import numpy as np
import pytest

from devices import simulated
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
