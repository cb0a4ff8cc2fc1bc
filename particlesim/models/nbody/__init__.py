"""The brute-force n-body gravity model (``[scene] model = "nbody"``): kernels in
:mod:`.kernels`, the ``[nbody]`` section in :mod:`.schema`, initial conditions in
:mod:`.initial`, the benchmark in :mod:`.bench`."""
from . import kernels  # noqa: F401  (registers the algorithms)
from .model import NBodyModel  # noqa: F401
