"""File input/output: H5MD trajectories (:mod:`particlesim.io.h5md`)."""
from .h5md import (H5MDError, H5MDRecoveryWarning, Trajectory, TrajectoryWriter, bench_write,
                   read_frame, summarize)

__all__ = ["H5MDError", "H5MDRecoveryWarning", "Trajectory", "bench_write", "TrajectoryWriter", "read_frame", "summarize", "open_trajectory"]


def open_trajectory(sim, path, n_capacity, overwrite=False, resume=False):
    """The one place a run opens its trajectory: a new file for ``sim``'s scene (box,
    boundaries, float type, scene text), or with ``resume`` the existing file appended after
    ``sim``'s step (frames written after the checkpoint, before a crash, are dropped)."""
    # Chunks are sized from the capacity: a run that starts with few particles (the
    # fountain starts with none) would otherwise get chunks fit for its first frame.
    n_capacity = max(int(n_capacity), int(getattr(getattr(sim, "state", None), "capacity", 0) or 0), 1)
    if resume:
        return TrajectoryWriter(path, n_capacity=n_capacity, append=True, truncate_after_step=sim.step_count,
                                dtype=sim.dtype)
    box = sim.scene["box"]
    return TrajectoryWriter(path, n_capacity=n_capacity, box_lo=box["lo"], box_hi=box["hi"],
                            boundary=box["boundary"], dtype=sim.dtype, scene_text=sim.scene.text,
                            overwrite=overwrite)
