"""SPH fluids (:class:`SPHModel`): Mueller et al. 2003 and weakly compressible SPH, with boundary
particles for walls and obstacles; the passes' kernels in :mod:`.kernels`, the smoothing kernels
in :mod:`particlesim.kernels.sph`."""
from . import kernels  # noqa: F401  (registers the SPH passes)
from .model import SPHModel  # noqa: F401
