"""Kill safety of the trajectory writer: SIGKILL inside frame writes, write failures.

A child process writes frames of known content in a loop; the parent kills it with
SIGKILL, either while it sleeps at a chosen point inside ``write_frame`` (between the
values and the step, or in the middle of the value writes) or at random moments, and
checks that every frame the child reported complete reads back equal, that a new
writer with ``append=True`` continues the file, and that MDAnalysis opens the result.
"""
import errno
import os
import random
import signal
import subprocess
import sys
import time
import warnings

import h5py
import numpy as np
import pytest

from particlesim.io import h5md
from particlesim.io.h5md import H5MDRecoveryWarning, Trajectory, TrajectoryWriter

N = 2048  # particles per frame (capacity); small so that a trial takes well under 1 s
BOX = dict(box_lo=[0, 0, 0], box_hi=[1, 1, 1], boundary=["periodic"] * 3)

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")


def expected(k):
    """Frame ``k``'s content: (live count, position (n, 3), ids (n,), energy)."""
    n = N if k % 3 else N // 2 + k  # varying count, so padding is exercised too
    pos = (np.arange(n * 3, dtype=np.float32).reshape(n, 3) + k) / np.float32(N)
    return n, pos, np.arange(n, dtype=np.int64) * 7 + k, float(k) * 0.5


# The child: writes frames 0, 1, ... and prints "done k" after each write_frame
# returns. PAUSE_AT=<k>:<where> makes it print "pause" and sleep inside frame k's
# write, where 'values' is after the first value dataset write and 'step' is between
# the values' flush and the step write.
CHILD = r"""
import os, sys, time
import numpy as np
import h5py
sys.path.insert(0, sys.argv[1])
import test_kill_safety as t
from particlesim.io import h5md
path, start, count = sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
pause = os.environ.get("PAUSE_AT")
pk, where = (int(pause.split(":")[0]), pause.split(":")[1]) if pause else (-1, "")
state = {"k": -1, "writes": 0}
orig_put = h5md._put   # every dataset write of a frame goes through it
def hooked(ds, start, values):
    if state["k"] == pk:
        state["writes"] += 1
        if where == "values" and state["writes"] == 2:
            print("pause", flush=True); time.sleep(60)
        if where == "step" and ds.name.endswith("position/step"):
            print("pause", flush=True); time.sleep(60)
    return orig_put(ds, start, values)
h5md._put = hooked
if start == 0:
    w = h5md.TrajectoryWriter(path, n_capacity=t.N, overwrite=True, **t.BOX)
else:
    w = h5md.TrajectoryWriter(path, n_capacity=t.N, append=True)
for k in range(start, start + count):
    n, pos, ids, e = t.expected(k)
    state["k"] = k
    w.write_frame(10 * k, 0.1 * k, position=pos, velocity=-pos, ids=ids,
                  observables={"energy": e})
    print("done", k, flush=True)
w.close()
print("closed", flush=True)
"""


def start_child(path, start=0, count=10 ** 6, pause=None):
    env = dict(os.environ)
    env.pop("PAUSE_AT", None)
    if pause:
        env["PAUSE_AT"] = pause
    return subprocess.Popen(
        [sys.executable, "-c", CHILD, os.path.dirname(__file__), str(path), str(start),
         str(count)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True)


def wait_for(proc, word):
    """Read the child's lines until one starts with ``word``; return the last 'done'."""
    last = -1
    for line in proc.stdout:
        if line.startswith("done"):
            last = int(line.split()[1])
        if line.startswith(word):
            return last
    raise AssertionError(f"child ended before {word!r}: {proc.stderr.read()}")


def kill(proc):
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL


def check_frames(path, at_least):
    """Every complete frame equals what was written, and there are >= at_least."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", H5MDRecoveryWarning)
        traj = Trajectory(path)
    with traj:
        n = traj.n_frames
        assert n >= at_least, (n, at_least)
        np.testing.assert_array_equal(traj.steps, 10 * np.arange(n))
        for k in range(n):
            cnt, pos, ids, _ = expected(k)
            got = traj.frame(k)
            np.testing.assert_array_equal(got["position"], pos)
            np.testing.assert_array_equal(got["velocity"], -pos)
            np.testing.assert_array_equal(got["id"], ids)
        _, _, e = traj.observable("energy")
        np.testing.assert_array_equal(e, 0.5 * np.arange(n))
        return n, traj.dropped_frames


def test_hdf5_opens_after_kill_between_values_and_step(tmp_path):
    path = tmp_path / "aimed.h5"
    proc = start_child(path, pause="5:step")
    done = wait_for(proc, "pause")
    kill(proc)
    assert done == 4
    with h5py.File(path, "r"):  # plain HDF5, as any other tool opens it
        pass
    with pytest.warns(H5MDRecoveryWarning, match="kept 5 complete frame"):
        Trajectory(path).close()
    n, dropped = check_frames(path, 5)
    assert (n, dropped) == (5, 1)


def test_kill_inside_value_writes_then_append_and_mdanalysis(tmp_path):
    path = tmp_path / "mid.h5"
    proc = start_child(path, pause="3:values")
    done = wait_for(proc, "pause")
    kill(proc)
    assert check_frames(path, done + 1)[0] == done + 1
    # A new writer continues the file after its last complete frame.
    proc = start_child(path, start=done + 1, count=4)
    assert wait_for(proc, "closed") == done + 4
    proc.wait()
    n, dropped = check_frames(path, done + 5)
    assert n == done + 5 and dropped == 0
    mda = pytest.importorskip("MDAnalysis")
    u = mda.Universe.empty(N, trajectory=True)
    u.load_new(str(path), format="H5MD", convert_units=False)
    assert len(u.trajectory) == n
    u.trajectory[1]
    np.testing.assert_array_equal(u.trajectory.ts.positions, expected(1)[1])


def test_random_kills(tmp_path):
    """Kills at random moments of a running writer, then resume from the killed file
    each time; every completed frame survives every kill."""
    rng = random.Random(2024)
    path = tmp_path / "random.h5"
    start, total_done = 0, 0
    t_end = time.monotonic() + 25  # wall-clock budget of this test on a busy machine
    trials = 0
    while trials < 10 and time.monotonic() < t_end:
        proc = start_child(path, start=start)
        first = wait_for(proc, "done")  # the writer is running
        time.sleep(rng.uniform(0.0, 0.15))
        kill(proc)
        rest = proc.stdout.read().split()
        done = max([first] + [int(x) for x, y in zip(rest[1:], rest) if y == "done"])
        n, _ = check_frames(path, done + 1)
        assert n in (done + 1, done + 2)  # the frame being written may have completed
        start = n
        trials += 1
        total_done = n
    assert trials >= 3 and total_done > 0


def test_write_failure_is_one_clean_oserror(tmp_path, monkeypatch):
    path = tmp_path / "full.h5"
    w = TrajectoryWriter(path, n_capacity=N, **BOX)
    for k in range(3):
        n, pos, ids, e = expected(k)
        w.write_frame(10 * k, 0.1 * k, position=pos, velocity=-pos, ids=ids,
                      observables={"energy": e})
    calls = {"n": 0}
    orig = h5md._put

    def full(ds, start, values):
        calls["n"] += 1
        if calls["n"] == 2:  # after position, inside velocity: mid-frame
            raise OSError("Can't write data (file write failed: errno = 28, error "
                          "message = 'No space left on device')")
        return orig(ds, start, values)

    monkeypatch.setattr(h5md, "_put", full)
    n, pos, ids, e = expected(3)
    with pytest.raises(OSError) as exc:
        w.write_frame(30, 0.3, position=pos, velocity=-pos, ids=ids,
                      observables={"energy": e})
    assert exc.value.errno == errno.ENOSPC
    assert exc.value.filename == str(path)
    assert exc.value.__cause__ is None and exc.value.__suppress_context__
    w.close()  # no second traceback
    w.close()
    with pytest.raises(OSError):
        w.write_frame(40, 0.4, position=pos)
    monkeypatch.undo()
    assert check_frames(path, 3)[0] == 3


EFBIG_CHILD = r"""
import resource, signal, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
import test_kill_safety as t
from particlesim.io import h5md
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # as the CLI does: EFBIG, not a signal
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[3]), int(sys.argv[3])))
w = h5md.TrajectoryWriter(sys.argv[2], n_capacity=t.N, compression=None, **t.BOX)
k = 0
try:
    while True:
        n, pos, ids, e = t.expected(k)
        w.write_frame(10 * k, 0.1 * k, position=pos, velocity=-pos, ids=ids,
                      observables={"energy": e})
        k += 1
except OSError as exc:
    print("error", k, exc.errno, exc.filename == sys.argv[2], flush=True)
w.close()
print("closed", flush=True)
"""


@pytest.mark.skipif(not hasattr(signal, "SIGXFSZ"), reason="needs RLIMIT_FSIZE")
def test_file_size_limit_gives_efbig_and_keeps_frames(tmp_path):
    path = tmp_path / "limit.h5"
    proc = subprocess.run([sys.executable, "-c", EFBIG_CHILD, os.path.dirname(__file__),
                           str(path), str(1_000_000)], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.split("\n")
    err = lines[0].split()
    assert err[0] == "error" and int(err[2]) == errno.EFBIG and err[3] == "True", proc.stdout
    assert "closed" in lines[1]
    assert "Traceback" not in proc.stderr
    assert check_frames(path, int(err[1]))[0] == int(err[1])
