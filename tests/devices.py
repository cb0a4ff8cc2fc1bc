"""Which backends the suite can run (imported by tests; conftest modules are not importable
by name reliably: tests/ and tests/mpi/ both have one)."""
import os


def cuda_available():
    if os.environ.get("NUMBA_ENABLE_CUDASIM", "0") == "1":
        return True
    try:
        from numba import cuda
        return cuda.is_available()
    except Exception:
        return False


def simulated():
    return os.environ.get("NUMBA_ENABLE_CUDASIM", "0") == "1"
