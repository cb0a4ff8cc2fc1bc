"""Position-based dynamics (:class:`PBDModel`): ropes and cloth by XPBD constraint projection
(Jacobi, the same on CPU and CUDA); kernels in :mod:`.kernels`, bodies and bonds in
:mod:`.topology`, the ``[pbd]`` section in :mod:`.schema`."""
from . import kernels  # noqa: F401  (registers the PBD kernels)
from .model import PBDModel  # noqa: F401
