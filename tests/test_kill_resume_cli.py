"""A real `particlesim run` SIGKILLed inside a frame write (between the frame's values and its
step), then `--resume`d: every frame completed before the kill reads back equal to the
uninterrupted run's, the resumed trajectory is the uninterrupted one frame for frame (bitwise),
and no temporary file is left after the next run."""
import os
import signal
import subprocess
import sys
import warnings

import numpy as np
import pytest

from particlesim.cli import main
from particlesim.io import Trajectory
from particlesim.io.h5md import H5MDRecoveryWarning

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")

# the CLI in a child process whose trajectory writer pauses inside the write of frame number
# PAUSE_FRAME (after its values, before its step) and says so on stdout
CHILD = r"""
import sys, time
from particlesim import cli
from particlesim.io import h5md
pause_frame = int(sys.argv[1])
count = {"frames": 0}
orig = h5md._put   # every dataset write of a frame goes through it
def hooked(ds, start, values):
    if ds.name.endswith("position/step"):
        if count["frames"] == pause_frame:
            print("pause", flush=True)
            time.sleep(120)
        count["frames"] += 1
    return orig(ds, start, values)
h5md._put = hooked
sys.exit(cli.main(sys.argv[2:]))
"""

COMMON = ["--set", "particles.count=343", "--precision", "float64", "--every", "5"]


@pytest.mark.parametrize("pause_frame", [13])
def test_kill_inside_a_frame_write_then_resume_is_bitwise(tmp_path, pause_frame):
    out, ck = tmp_path / "run.h5", tmp_path / "run.ckpt.h5"
    args = ["run", "cube", "--steps", "200", "--out", str(out), "--checkpoint", str(ck),
            "--checkpoint-every", "25", *COMMON]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen([sys.executable, "-c", CHILD, str(pause_frame), *args], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env=env)
    try:
        # the child may first say that it compiles kernels (a cold cache): read on to "pause"
        line = ""
        while line != "pause":
            raw = p.stdout.readline()
            assert raw, p.stderr.read().decode()
            line = raw.decode().strip()
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()
    full = tmp_path / "full.h5"
    assert main(["run", "cube", "--steps", "200", "--out", str(full), *COMMON]) == 0
    with Trajectory(str(full)) as f:
        ref_steps = list(f.steps)
        ref = [f.frame(k)["position"] for k in range(f.n_frames)]
    # the killed file: exactly the frames completed before the kill, equal to the full run's
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", H5MDRecoveryWarning)  # "kept N complete frames, dropped 1"
        with Trajectory(str(out)) as t:
            assert t.n_frames == pause_frame
            for k in range(t.n_frames):
                np.testing.assert_array_equal(t.frame(k)["position"], ref[k])
    # resume from the last checkpoint written before the kill: the whole trajectory, bitwise
    assert main(["run", "--resume", str(ck), "--steps", "200", "--out", str(out), "--every", "5"]) == 0
    with Trajectory(str(out)) as t:
        assert list(t.steps) == ref_steps
        for k in range(t.n_frames):
            np.testing.assert_array_equal(t.frame(k)["position"], ref[k])
    # no temporary file of the killed run or of the resume is left
    left = [n for n in os.listdir(tmp_path) if ".tmp" in n]
    assert not left, left
