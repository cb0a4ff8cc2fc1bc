"""DEM spheres (:class:`DEMModel`), with the contact kernels beside it (:mod:`.kernels`)."""
from . import kernels  # noqa: F401  (registers the contact algorithms)
from .model import COLLISIONS, DEMModel  # noqa: F401
