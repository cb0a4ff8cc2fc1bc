"""Counter-based random numbers: identical bits in kernels (both backends) and on the host."""
import numpy as np
import pytest

from particlesim import rng
from particlesim.backend import get_backend


@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_kernel_draws_equal_host_draws(backend, precision):
    be = get_backend(backend)
    ks = be.kernel_set(precision)
    ids = np.array([0, 1, 2, 77, 2**31 + 5, 2**40 + 3], np.int64)
    for kname, host in (("k_rand_uniform", rng.uniform), ("k_rand_normal", rng.normal)):
        out = be.zeros(len(ids), precision)
        ks.launch(kname, len(ids), 12345, be.asarray(ids), 7, 99, 1, out)
        ref = host(12345, ids, 7, 99, 1).astype(precision)
        tol = 0 if kname == "k_rand_uniform" else 4 * np.finfo(precision).eps
        np.testing.assert_allclose(be.to_host(out), ref, rtol=tol, atol=tol)


def test_uniform_statistics_and_independence():
    ids = np.arange(200_000)
    u = rng.uniform(3, ids, rng.POSITION)
    assert 0 <= u.min() and u.max() < 1
    # mean 1/2 and variance 1/12 within 5 standard errors
    assert abs(u.mean() - 0.5) < 5 * np.sqrt(1 / 12 / len(u))
    assert abs(u.var() - 1 / 12) < 5 * np.sqrt(1 / 180 / len(u))
    # streams differing in one counter are uncorrelated
    for other in (rng.uniform(4, ids, rng.POSITION), rng.uniform(3, ids, rng.VELOCITY),
                  rng.uniform(3, ids, rng.POSITION, step=1), rng.uniform(3, ids, rng.POSITION, lane=1)):
        assert abs(np.corrcoef(u, other)[0, 1]) < 5 / np.sqrt(len(u))
    z = rng.normal(3, ids, rng.VELOCITY)
    assert abs(z.mean()) < 5 / np.sqrt(len(z)) and abs(z.std() - 1) < 0.01
