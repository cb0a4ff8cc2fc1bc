"""File input/output: H5MD trajectories (:mod:`particlesim.io.h5md`)."""
from .h5md import H5MDError, Trajectory, TrajectoryWriter, read_frame, summarize

__all__ = ["H5MDError", "Trajectory", "TrajectoryWriter", "read_frame", "summarize"]
