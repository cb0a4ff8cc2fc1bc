"""One test body for every backend (NVIDIA Warp's pattern): ``backend`` is 'cpu' and 'cuda'.

'cuda' runs on a real GPU when there is one, else on numba's CUDA simulator
(``NUMBA_ENABLE_CUDASIM=1``, which ``make test`` sets on machines without a GPU); tests
then use small N because the simulator runs every GPU thread in Python.
"""
import pytest

from devices import cuda_available, simulated


@pytest.fixture(params=["cpu", "cuda"])
def backend(request):
    if request.param == "cuda" and not cuda_available():
        pytest.skip("no CUDA GPU and NUMBA_ENABLE_CUDASIM is not set")
    return request.param


@pytest.fixture
def small_n(backend):
    """A particle count that keeps the CUDA simulator quick."""
    return 48 if (backend == "cuda" and simulated()) else 400
