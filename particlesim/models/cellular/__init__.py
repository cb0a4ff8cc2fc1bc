"""Cellular growth after Klemmt (:class:`CellularModel`), kernels in :mod:`.kernels`, the
``[cellular]`` section in :mod:`.schema`, a benchmark in :mod:`.bench`."""
from . import kernels  # noqa: F401  (registers the cellular algorithms)
from .model import CellularModel, initial_cells  # noqa: F401
