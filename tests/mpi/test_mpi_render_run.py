"""``mpirun -n P particlesim run SCENE --render-every K --frames DIR``: rank 0 draws the gathered state;
the pictures are those of the trajectory frames of the same steps."""
import os
import shutil
import tempfile

import numpy as np

from scenes import collective_assert
from test_mpi_checkpoint import _toml, mixing_raw


def test_frames_during_an_mpi_run_match_the_trajectory(comm):
    import imageio.v2 as iio
    from particlesim.cli import _main
    from particlesim.io import Trajectory
    import tomllib
    from particlesim.render.files import render_file, scene_picture_defaults
    d = comm.bcast(tempfile.mkdtemp(prefix="psim-mpi-render-") if comm.rank == 0 else None, root=0)
    try:
        scene = os.path.join(d, "mix.toml")
        if comm.rank == 0:
            with open(scene, "w") as f:
                f.write(_toml(mixing_raw(n=300)))
        comm.Barrier()
        traj, frames = os.path.join(d, "t.h5"), os.path.join(d, "frames")
        assert _main(["run", scene, "--steps", "10", "--every", "5", "--out", traj, "--render-every", "5",
                      "--frames", frames, "--width", "32", "--height", "24"]) == 0
        ok, msg = True, ""
        if comm.rank == 0:
            names = sorted(os.listdir(frames))
            if names != ["frame_000000.png", "frame_000005.png", "frame_000010.png"]:
                ok, msg = False, f"frames {names}"
            else:
                with Trajectory(traj) as t:
                    steps = [int(s) for s in t.steps]
                    # the model's picture defaults, as `particlesim render` takes them (DEM: height, spheres)
                    defaults = scene_picture_defaults(tomllib.loads(t.scene_text))
                for j, step in enumerate(steps):
                    live = iio.imread(os.path.join(frames, f"frame_{step:06d}.png"))
                    ref, _ = render_file(traj, j, width=32, height=24, **defaults)
                    if not (live.max() > 0 and np.array_equal(live, ref)):
                        ok, msg = False, f"frame of step {step} differs from the trajectory's picture"
                        break
        collective_assert(comm, ok, msg)
    finally:
        comm.Barrier()
        if comm.rank == 0:
            shutil.rmtree(d, ignore_errors=True)
