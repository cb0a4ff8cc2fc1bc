"""One test body for every backend (NVIDIA Warp's pattern): ``backend`` is 'cpu' and 'cuda'.

'cuda' runs on a real GPU when there is one, else on numba's CUDA simulator
(``NUMBA_ENABLE_CUDASIM=1``, which ``make test`` sets on machines without a GPU); tests
then use small N because the simulator runs every GPU thread in Python.
"""
import os

import pytest

from devices import cuda_available, simulated


def pytest_configure(config):
    """Workers x threads within the cores: ``pytest -n 2`` on 2 cores gives each worker one
    numba thread (the MPI driver's rule for ranks). Two workers of two OpenMP threads each on
    two cores wait on each other at every parallel loop. The tests that compare thread counts
    set them themselves (``numba.set_num_threads``, up to ``NUMBA_NUM_THREADS``)."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers > 1:
        import numba
        import particlesim
        numba.set_num_threads(max(1, min(numba.config.NUMBA_NUM_THREADS, particlesim.available_cores() // workers)))


@pytest.fixture(params=["cpu", "cuda"])
def backend(request):
    if request.param == "cuda" and not cuda_available():
        pytest.skip("no CUDA GPU and NUMBA_ENABLE_CUDASIM is not set")
    return request.param


@pytest.fixture
def small_n(backend):
    """A particle count that keeps the CUDA simulator quick."""
    return 48 if (backend == "cuda" and simulated()) else 400
