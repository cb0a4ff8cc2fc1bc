"""Position-based fluids (:class:`PBFModel`, Macklin & Mueller 2013): density constraints projected
a few iterations a step, with the SPH model's smoothing kernels and boundary particles; the
passes' kernels in :mod:`.kernels`."""
from . import kernels  # noqa: F401  (registers the PBF passes)
from .model import PBFModel  # noqa: F401
