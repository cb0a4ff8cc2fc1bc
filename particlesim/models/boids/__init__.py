"""Reynolds boids and the Vicsek model (:class:`BoidsSimulation`), with their kernels beside
them (:mod:`.kernels`) and the ``[boids]`` section (:mod:`.schema`)."""
from . import kernels  # noqa: F401  (registers the steering algorithms)
from .model import BoidsSimulation, frame_quaternion  # noqa: F401
