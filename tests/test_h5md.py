"""Tests for particlesim.io.h5md: round trips, padding, growth, safety, MDAnalysis."""
import signal
import subprocess
import sys

import h5py
import numpy as np
import pytest

from particlesim.io import h5md
from particlesim.io.h5md import H5MDError, Trajectory, TrajectoryWriter, read_frame, summarize

BOX = dict(box_lo=[0.0, 0.0, 0.0], box_hi=[2.0, 2.0, 2.0],
           boundary=("periodic", "periodic", "periodic"))


def _frames(rng, counts, dtype):
    return [dict(position=rng.random((n, 3)).astype(dtype),
                 velocity=rng.standard_normal((n, 3)).astype(dtype)) for n in counts]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_round_trip_fixed_count(tmp_path, dtype):
    path = tmp_path / "traj.h5"
    rng = np.random.default_rng(1)
    frames = _frames(rng, [10, 10, 10], dtype)
    steps, times = [0, 100, 250], [0.0, 0.5, 1.25]
    energies = [1.5, -2.25, 3.0]
    with TrajectoryWriter(path, n_capacity=10, dtype=dtype, scene_text="[box]\nn = 10\n",
                          **BOX) as w:
        for s, t, e, fr in zip(steps, times, energies, frames):
            w.write_frame(s, t, **fr, observables={"energy": e, "temperature": 2 * e})
        assert w.n_frames == 3

    with Trajectory(path) as traj:
        assert traj.n_frames == len(traj) == 3
        np.testing.assert_array_equal(traj.steps, steps)
        np.testing.assert_array_equal(traj.times, times)
        np.testing.assert_array_equal(traj.box_lo, [0, 0, 0])
        np.testing.assert_array_equal(traj.box_hi, [2, 2, 2])
        assert traj.boundary == ("periodic",) * 3
        assert traj.field_names[:2] == ["position", "velocity"] and "id" in traj.field_names
        assert traj.observable_names == ["energy", "temperature"]
        assert traj.scene_text == "[box]\nn = 10\n"
        for k, fr in enumerate(frames):
            got = traj.frame(k)
            assert got["position"].dtype == dtype
            np.testing.assert_array_equal(got["position"], fr["position"])
            np.testing.assert_array_equal(got["velocity"], fr["velocity"])
            np.testing.assert_array_equal(got["id"], np.arange(10))
        np.testing.assert_array_equal(traj.frame(-1)["position"], frames[-1]["position"])
        with pytest.raises(IndexError):
            traj.frame(3)
        with pytest.raises(KeyError):
            traj.frame(0, ("positon",))
        s, t, v = traj.observable("energy")
        np.testing.assert_array_equal(s, steps)
        np.testing.assert_array_equal(t, times)
        np.testing.assert_array_equal(v, energies)
        np.testing.assert_array_equal(traj.observable("temperature")[2],
                                      2 * np.array(energies))

    # The H5MD header that other tools look for.
    with h5py.File(path, "r") as f:
        np.testing.assert_array_equal(f["h5md"].attrs["version"], [1, 1])
        assert f["h5md/creator"].attrs["name"] == "particlesim"
        assert f["h5md/author"].attrs["name"] == "particlesim user"
        box = f["particles/all/box"]
        assert box.attrs["dimension"] == 3
        assert [b.decode() for b in box.attrs["boundary"]] == ["periodic"] * 3
        assert f["particles/all/position/value"].compression == "gzip"
        assert f["particles/all/position/value"].maxshape == (None, None, 3)

    np.testing.assert_array_equal(read_frame(path, 1)["position"], frames[1]["position"])
    text = summarize(path)
    assert "frames: 3" in text and "steps 0..250" in text
    assert "energy: 3 samples, first 1.5, last 3" in text


def test_observable_sample_of_an_unpublished_frame_is_not_read(tmp_path):
    """A writer killed between an observable's step and the frame's position step (the frame's
    last write) leaves one sample more than complete frames: the reader keeps the samples of
    the complete frames only, as a resumed writer does (test_kill_safety found the window)."""
    path = tmp_path / "killed.h5"
    with TrajectoryWriter(path, n_capacity=4, **BOX) as w:
        for k in range(3):
            w.write_frame(10 * k, 0.5 * k, position=np.full((4, 3), 0.1 * k), observables={"energy": 0.5 * k})
    with h5py.File(path, "r+") as f:   # the interrupted frame 3: its observable, not its position
        og = f["observables/energy"]
        for name, v in (("value", 1.5), ("time", 1.5), ("step", 30)):
            og[name].resize(4, axis=0)
            og[name][3] = v
    with Trajectory(path) as traj:
        assert traj.n_frames == 3
        steps, times, e = traj.observable("energy")
        np.testing.assert_array_equal(steps, [0, 10, 20])
        np.testing.assert_array_equal(e, [0.0, 0.5, 1.0])


def test_varying_count_and_growth(tmp_path):
    path = tmp_path / "vary.h5"
    rng = np.random.default_rng(2)
    counts = [10, 4, 12]
    frames = _frames(rng, counts, np.float32)
    ids = [np.arange(10), np.array([7, 2, 9, 0]), np.arange(100, 112)]
    colors = [rng.integers(0, 255, (n, 3)).astype(np.uint8) for n in counts]
    with TrajectoryWriter(path, n_capacity=10, boundary=("periodic", "reflect", "open"),
                          box_lo=[-1, -1, 0], box_hi=[1, 1, 5]) as w:
        for k, fr in enumerate(frames):
            w.write_frame(k, 0.1 * k, **fr, ids=ids[k], extra={"color": colors[k]})
        assert w.n_capacity >= 12

    with Trajectory(path) as traj:
        assert traj.boundary == ("periodic", "none", "none")
        assert traj.boundary_kinds == ("periodic", "reflect", "open")
        np.testing.assert_array_equal(traj.box_lo, [-1, -1, 0])
        np.testing.assert_array_equal(traj.box_hi, [1, 1, 5])
        for k, n in enumerate(counts):
            got = traj.frame(k, ("position", "velocity", "id", "color"))
            assert got["position"].shape == (n, 3)
            np.testing.assert_array_equal(got["position"], frames[k]["position"])
            np.testing.assert_array_equal(got["velocity"], frames[k]["velocity"])
            np.testing.assert_array_equal(got["id"], ids[k])
            np.testing.assert_array_equal(got["color"], colors[k])
            assert got["color"].dtype == np.uint8
    assert "10 in first frame, 12 in last" in summarize(path)

    # Growth padded the earlier frames with the fill values.
    with h5py.File(path, "r") as f:
        pos = f["particles/all/position/value"]
        idv = f["particles/all/id/value"]
        assert pos.shape[1] == idv.shape[1] >= 12
        assert np.isnan(pos[0, 10:]).all() and np.isnan(pos[1, 4:]).all()
        assert (idv[0, 10:] == -1).all() and (idv[1, 4:] == -1).all()
        assert idv.fillvalue == -1


def test_count_selects_live_rows_and_extra_appears_late(tmp_path):
    path = tmp_path / "count.h5"
    buf = np.arange(30, dtype=np.float64).reshape(10, 3)
    with TrajectoryWriter(path, n_capacity=10, fields=("position",), **BOX) as w:
        w.write_frame(0, 0.0, position=buf, count=6)
        w.write_frame(1, 1.0, position=buf, count=3, extra={"charge": np.ones(10)})
        with pytest.raises(ValueError, match="velocity"):
            w.write_frame(2, 2.0, position=buf, velocity=buf)
        with pytest.raises(ValueError, match="steps must increase"):
            w.write_frame(1, 2.0, position=buf)
    with Trajectory(path) as traj:
        assert traj.n_frames == 2  # the rejected frames left nothing behind
        f0 = traj.frame(0, "all")
        assert set(f0) == {"position", "id", "charge"}
        np.testing.assert_array_equal(f0["position"], buf[:6].astype(np.float32))
        assert np.isnan(f0["charge"]).all()  # not given in frame 0: fill value
        np.testing.assert_array_equal(traj.frame(1, ("charge",))["charge"], np.ones(3))


def test_existing_file_is_protected(tmp_path):
    path = tmp_path / "keep.h5"
    pos = np.random.default_rng(3).random((5, 3))
    with TrajectoryWriter(path, n_capacity=5, **BOX) as w:
        w.write_frame(0, 0.0, position=pos)
    before = path.read_bytes()
    with pytest.raises(FileExistsError) as exc:
        TrajectoryWriter(path, n_capacity=5, **BOX)
    assert str(path) in str(exc.value)
    assert path.read_bytes() == before
    np.testing.assert_array_equal(read_frame(path, 0)["position"], pos.astype(np.float32))

    with TrajectoryWriter(path, n_capacity=5, overwrite=True, **BOX) as w:
        w.write_frame(7, 0.0, position=pos[:2])
    with Trajectory(path) as traj:
        assert traj.n_frames == 1 and list(traj.steps) == [7]


def test_corrupt_or_foreign_input(tmp_path):
    text = tmp_path / "notes.h5"
    text.write_text("this is not HDF5\n")
    with pytest.raises(H5MDError, match="notes.h5: not an HDF5 file"):
        Trajectory(text)

    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["data"] = np.arange(3)
    with pytest.raises(H5MDError, match="foreign.h5: missing group 'h5md'"):
        Trajectory(foreign)

    with pytest.raises(H5MDError, match="nothere.h5: file not found"):
        Trajectory(tmp_path / "nothere.h5")

    nopos = tmp_path / "nopos.h5"
    with TrajectoryWriter(nopos, n_capacity=2, **BOX):
        pass
    with h5py.File(nopos, "r+") as f:
        del f["particles/all/position"]
    with pytest.raises(H5MDError, match="nopos.h5: missing group 'particles/all/position'"):
        Trajectory(nopos)

    # Appending refuses a file it cannot continue, and leaves it alone.
    with pytest.raises(H5MDError, match="foreign.h5"):
        TrajectoryWriter(foreign, n_capacity=2, append=True, **BOX)
    with h5py.File(foreign, "r") as f:
        assert list(f) == ["data"]


def test_append_continues_after_last_frame(tmp_path):
    path = tmp_path / "restart.h5"
    rng = np.random.default_rng(4)
    frames = _frames(rng, [8, 8, 8], np.float32)
    with TrajectoryWriter(path, n_capacity=8, **BOX) as w:
        for k in range(2):
            w.write_frame(10 * k, float(k), **frames[k], observables={"e": float(k)})
    with TrajectoryWriter(path, n_capacity=8, append=True, **BOX) as w:
        assert w.n_frames == 2
        w.write_frame(20, 2.0, **frames[2], observables={"e": 2.0})
    with Trajectory(path) as traj:
        assert traj.n_frames == 3
        np.testing.assert_array_equal(traj.steps, [0, 10, 20])
        for k in range(3):
            np.testing.assert_array_equal(traj.frame(k)["position"], frames[k]["position"])
        np.testing.assert_array_equal(traj.observable("e")[2], [0.0, 1.0, 2.0])

    # A restart from the checkpoint at step 10 drops the frames after it.
    with TrajectoryWriter(path, n_capacity=8, append=True, truncate_after_step=10) as w:
        assert w.n_frames == 2
        w.write_frame(15, 1.5, **frames[0], observables={"e": 9.0})
    with Trajectory(path) as traj:
        np.testing.assert_array_equal(traj.steps, [0, 10, 15])
        np.testing.assert_array_equal(traj.frame(-1)["position"], frames[0]["position"])
        np.testing.assert_array_equal(traj.observable("e")[0], [0, 10, 15])
        np.testing.assert_array_equal(traj.observable("e")[2], [0.0, 1.0, 9.0])

    with pytest.raises(ValueError, match="does not match"):
        TrajectoryWriter(path, n_capacity=8, append=True, box_lo=[0, 0, 0],
                         box_hi=[3, 3, 3], boundary=BOX["boundary"])


_KILLED_WRITER = """
import importlib.util, os, signal, sys
import numpy as np
spec = importlib.util.spec_from_file_location("h5md", sys.argv[1])
h5md = importlib.util.module_from_spec(spec)
spec.loader.exec_module(h5md)
w = h5md.TrajectoryWriter(sys.argv[2], n_capacity=4, box_lo=[0, 0, 0], box_hi=[1, 1, 1],
                          boundary=["open"] * 3)
for k in range(3):
    w.write_frame(k, float(k), position=np.full((4, 3), k, dtype=np.float32),
                  observables={"e": float(k)})
os.kill(os.getpid(), signal.SIGKILL)  # die without closing the file
"""


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_killed_run_keeps_completed_frames(tmp_path):
    path = tmp_path / "killed.h5"
    proc = subprocess.run([sys.executable, "-c", _KILLED_WRITER, h5md.__file__, str(path)],
                          capture_output=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()
    with Trajectory(path) as traj:
        assert traj.n_frames == 3
        for k in range(3):
            np.testing.assert_array_equal(traj.frame(k)["position"], np.full((4, 3), k))
        np.testing.assert_array_equal(traj.observable("e")[2], [0.0, 1.0, 2.0])

    # A kill in the middle of a frame leaves values one frame longer than step
    # (write_frame writes step last): readers ignore that frame, append drops it.
    with h5py.File(path, "r+") as f:
        f["particles/all/position/value"].resize(4, axis=0)
        f["particles/all/id/value"].resize(4, axis=0)
    with Trajectory(path) as traj:
        assert traj.n_frames == 3
    with TrajectoryWriter(path, n_capacity=4, append=True) as w:
        assert w.n_frames == 3
        w.write_frame(3, 3.0, position=np.zeros((4, 3)))
    with Trajectory(path) as traj:
        np.testing.assert_array_equal(traj.steps, [0, 1, 2, 3])
        np.testing.assert_array_equal(traj.frame(3)["position"], np.zeros((4, 3)))


def test_mdanalysis_reads_fixed_count_trajectory(tmp_path):
    mda = pytest.importorskip("MDAnalysis")
    path = tmp_path / "md.h5"
    rng = np.random.default_rng(5)
    frames = _frames(rng, [20, 20, 20], np.float32)
    with TrajectoryWriter(path, n_capacity=20, **BOX) as w:
        for k, fr in enumerate(frames):
            w.write_frame(5 * k, 0.5 * k, **fr, observables={"energy": float(k)})

    # MDAnalysis 2.x cannot build a topology from H5MD alone (its minimal parser looks
    # for 'particles/trajectory' only), so attach the trajectory to an empty universe.
    # The file has no unit attributes, hence convert_units=False.
    u = mda.Universe.empty(20, trajectory=True)
    u.load_new(str(path), format="H5MD", convert_units=False)
    assert len(u.trajectory) == 3
    for ts in u.trajectory:
        k = ts.frame
        np.testing.assert_array_equal(ts.positions, frames[k]["position"])
        np.testing.assert_array_equal(ts.velocities, frames[k]["velocity"])
        np.testing.assert_allclose(ts.dimensions, [2, 2, 2, 90, 90, 90])
        assert ts.time == pytest.approx(0.5 * k)
        assert ts.data["step"] == 5 * k
        assert ts.data["energy"] == float(k)
