"""``particlesim export``: GSD, XYZ and LAMMPS dumps read back with each format's own reader
(gsd.hoomd, MDAnalysis's XYZ and LAMMPS dump readers) against the H5MD frames; and the frame
interval that MDAnalysis reads as ``ts.dt`` from the H5MD files themselves."""
import warnings

import numpy as np
import pytest

from particlesim.cli import main
from particlesim.export import ExportError, export
from particlesim.io import Trajectory, TrajectoryWriter

LO, HI = np.array([-1.0, -2.0, -0.5]), np.array([1.0, 2.0, 0.5])
BOUNDARY = ["periodic", "reflect", "open"]
SCENE = '[scene]\nname = "export-test"\n[particles]\ncount = 20\nradius = 0.05\n'


def _fixed_file(path, n=20, frames=4, every=5, dt=0.01):
    """A fixed-count float64 trajectory with an orientation (n, 4) and an integer field,
    ids stored out of order, two observables; returns the frames written."""
    rng = np.random.default_rng(7)
    out = []
    with TrajectoryWriter(path, n_capacity=n, box_lo=LO, box_hi=HI, boundary=BOUNDARY,
                          dtype=np.float64, scene_text=SCENE) as w:
        for k in range(frames):
            fr = {"position": LO + (HI - LO) * rng.random((n, 3)),
                  "velocity": rng.standard_normal((n, 3)),
                  "ids": rng.permutation(n).astype(np.int64)}
            q = rng.standard_normal((n, 4))
            extra = {"orientation": q / np.linalg.norm(q, axis=1, keepdims=True),
                     "generation": rng.integers(0, 5, n).astype(np.int32)}
            obs = {"kinetic_energy": float(k) + 0.25, "particle_count": float(n)}
            w.write_frame(every * k, every * dt * k, **fr, extra=extra, observables=obs)
            out.append({**fr, **extra, "step": every * k, "time": every * dt * k, **obs})
    return out


def _varying_file(path):
    """A Reeves-like float32 trajectory: the count changes every frame (0 at the start), with
    colour (n, 3) and alpha (n,) fields appearing from the second frame."""
    rng = np.random.default_rng(11)
    counts = [0, 5, 13, 8]
    out = []
    with TrajectoryWriter(path, n_capacity=1, box_lo=LO, box_hi=HI, boundary=["open"] * 3,
                          dtype=np.float32) as w:
        for k, n in enumerate(counts):
            fr = {"position": (LO + (HI - LO) * rng.random((n, 3))).astype(np.float32),
                  "velocity": rng.standard_normal((n, 3)).astype(np.float32),
                  "ids": (100 * k + np.arange(n)).astype(np.int64)}
            extra = {"color": rng.random((n, 3)).astype(np.float32),
                     "alpha": rng.random(n).astype(np.float32)} if k else None
            w.write_frame(10 * k, 0.1 * k, **fr, extra=extra, observables={"particle_count": float(n)})
            out.append({**fr, **(extra or {}), "step": 10 * k, "time": 0.1 * k})
    return out


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("export")
    fixed, varying = d / "fixed.h5", d / "varying.h5"
    return {"dir": d, "fixed": (fixed, _fixed_file(fixed)), "varying": (varying, _varying_file(varying))}


def _by_id(ids, *arrays):
    order = np.argsort(ids)
    return [np.asarray(a)[order] for a in arrays]


@pytest.mark.parametrize("which", ["fixed", "varying"])
def test_gsd_export_read_with_gsd_hoomd(files, which):
    hoomd = pytest.importorskip("gsd.hoomd")
    src, frames = files[which]
    out = files["dir"] / f"{which}.gsd"
    info = export(src, out)
    assert info["frames"] == len(frames)
    center = 0.5 * (LO + HI)
    with hoomd.open(str(out), "r") as g:
        assert len(g) == len(frames)
        for s, fr in zip(g, frames):
            n = len(fr["ids"])
            assert s.particles.N == n and s.configuration.step == fr["step"]
            np.testing.assert_allclose(s.configuration.box, [*(HI - LO), 0, 0, 0])
            assert s.log["particlesim/time"][0] == pytest.approx(fr["time"])
            np.testing.assert_array_equal(s.log["particlesim/box_center"], center)
            if n == 0:
                continue
            np.testing.assert_array_equal(s.log["particles/id"], fr["ids"])
            # float32 positions, centred on the origin like every HOOMD box
            np.testing.assert_allclose(s.particles.position + center, fr["position"], atol=1e-6)
            assert np.all(np.abs(s.particles.position) <= 0.5 * (HI - LO) + 1e-6)
            np.testing.assert_allclose(s.particles.velocity, fr["velocity"], rtol=1e-6)
            if which == "fixed":
                np.testing.assert_allclose(s.particles.orientation, fr["orientation"], rtol=1e-6)
                np.testing.assert_array_equal(s.log["particles/generation"], fr["generation"])
                np.testing.assert_allclose(s.particles.diameter, 0.1, rtol=1e-6)
                assert s.log["particlesim/kinetic_energy"][0] == fr["kinetic_energy"]
            else:
                np.testing.assert_array_equal(s.log["particles/color"], fr["color"])
                np.testing.assert_array_equal(s.log["particles/alpha"], fr["alpha"])


def test_xyz_export_read_with_mdanalysis(files):
    mda = pytest.importorskip("MDAnalysis")
    src, frames = files["fixed"]
    out = files["dir"] / "fixed.xyz"
    export(src, out)
    u = mda.Universe(str(out), format="XYZ")
    assert len(u.trajectory) == len(frames) and len(u.atoms) == 20
    for ts, fr in zip(u.trajectory, frames):
        np.testing.assert_array_equal(ts.positions, fr["position"].astype(np.float32))
    # the comment line carries the box, the step, the time and the observables
    lines = out.read_text().splitlines()
    assert 'Lattice="2.0 0.0 0.0 0.0 4.0 0.0 0.0 0.0 1.0"' in lines[1]
    assert 'Origin="-1.0 -2.0 -0.5"' in lines[1] and 'pbc="T F F"' in lines[1]
    assert "Step=15" in lines[-21] and "kinetic_energy=3.25" in lines[-21]
    assert "Properties=species:S:1:pos:R:3:velo:R:3:id:I:1:generation:I:1:orientation:R:4" in lines[1]
    row, last = lines[-20].split(), frames[-1]
    assert len(row) == 1 + 3 + 3 + 1 + 1 + 4
    np.testing.assert_array_equal([float(x) for x in row[4:7]], last["velocity"][0])
    assert int(row[7]) == last["ids"][0] and int(row[8]) == last["generation"][0]
    np.testing.assert_array_equal([float(x) for x in row[9:13]], last["orientation"][0])


def test_lammps_export_read_with_mdanalysis(files):
    mda = pytest.importorskip("MDAnalysis")
    src, frames = files["fixed"]
    out = files["dir"] / "fixed.lammpstrj"
    export(src, out)
    u = mda.Universe(str(out), format="LAMMPSDUMP", additional_columns=True, dt=0.01)  # the step dt
    assert len(u.trajectory) == len(frames) and len(u.atoms) == 20
    head = out.read_text().splitlines()[:10]
    assert head[4] == "ITEM: BOX BOUNDS pp ff ss"
    assert head[8] == "ITEM: ATOMS id type x y z vx vy vz generation " + " ".join(f"orientation[{i}]" for i in (1, 2, 3, 4))
    for ts, fr in zip(u.trajectory, frames):
        assert ts.data["step"] == fr["step"] and ts.time == pytest.approx(fr["time"])
        np.testing.assert_allclose(ts.dimensions, [*(HI - LO), 90, 90, 90])
        pos, vel, gen = _by_id(fr["ids"], fr["position"], fr["velocity"], fr["generation"])
        # the reader sorts atoms by id and moves positions to a box from the origin
        np.testing.assert_allclose(ts.positions, (pos - LO).astype(np.float32), atol=1e-6)
        np.testing.assert_allclose(ts.velocities, vel.astype(np.float32), rtol=1e-6)
        np.testing.assert_array_equal(ts.data["generation"], gen)


@pytest.mark.parametrize("ext", ["xyz", "lammpstrj"])
def test_text_exports_carry_every_frames_own_count(files, ext):
    """MDAnalysis refuses a changing count, so the varying file is read frame by frame from
    the counts each format puts before its rows."""
    src, frames = files["varying"]
    out = files["dir"] / f"varying.{ext}"
    export(src, out)
    lines = out.read_text().splitlines()
    i = 0
    for fr in frames:
        n = len(fr["ids"])
        if ext == "xyz":
            assert int(lines[i]) == n and f"Step={fr['step']}" in lines[i + 1]
            rows, i = lines[i + 2:i + 2 + n], i + 2 + n
            cols = slice(1, 4)
        else:
            assert lines[i:i + 2] == ["ITEM: TIMESTEP", str(fr["step"])] and int(lines[i + 3]) == n
            rows, i = lines[i + 9:i + 9 + n], i + 9 + n
            cols = slice(2, 5)
        got = np.array([[float(x) for x in r.split()[cols]] for r in rows]).reshape(n, 3)
        np.testing.assert_array_equal(got.astype(np.float32), fr["position"])   # 9 digits: float32 exactly
    assert i == len(lines)


def test_export_command_and_its_errors(files, tmp_path, capsys):
    src, _ = files["fixed"]
    out = tmp_path / "a.xyz"
    assert main(["export", str(src), "--to", str(out)]) == 0
    assert "4 frames (xyz), 20 particles" in capsys.readouterr().out
    before = out.read_bytes()
    for args, problem in ((["--to", str(out)], "output exists (use --overwrite"),
                          (["--to", str(tmp_path / "a.pdb")], "unknown extension '.pdb'"),
                          (["--to", str(tmp_path / "no" / "a.gsd")], "does not exist"),
                          (["--to", str(tmp_path)], "extension")):
        assert main(["export", str(src), *args]) == 2
        err = capsys.readouterr().err.strip()
        assert problem in err and len(err.splitlines()) == 1, err
    assert out.read_bytes() == before
    assert main(["export", str(tmp_path / "missing.h5"), "--to", str(tmp_path / "b.gsd")]) == 2
    assert "file not found" in capsys.readouterr().err
    assert not (tmp_path / "b.gsd").exists()
    with pytest.raises(ExportError, match="no extension"):
        export(src, tmp_path / "noext")
    assert main(["export", str(src), "--to", str(out), "--overwrite"]) == 0


def test_mdanalysis_reads_the_frame_interval_as_dt(tmp_path):
    """ts.dt is the time between frames, with no "no dt information" warning, also for a file
    appended to after a restart; a caller's own ``dt`` observable is kept as ``step_dt``."""
    mda = pytest.importorskip("MDAnalysis")
    path = tmp_path / "dt.h5"
    pos = np.zeros((3, 3))
    with TrajectoryWriter(path, n_capacity=3, box_lo=LO, box_hi=HI, boundary=BOUNDARY) as w:
        w.write_frame(0, 0.0, position=pos, observables={"dt": 1e-3})
    with Trajectory(path) as t:
        assert t.observable_names == ["step_dt"]      # one frame: no interval yet
    with TrajectoryWriter(path, n_capacity=3, append=True) as w:
        for k in (1, 2, 3):
            w.write_frame(4 * k, 0.02 * k, position=pos + k, observables={"dt": 1e-3})
    with Trajectory(path) as t:
        assert t.observable_names == ["step_dt"]
        steps, times, dt = t.observable("dt")
        np.testing.assert_array_equal(steps, [0, 4, 8, 12])
        np.testing.assert_allclose(dt, 0.02)
    u = mda.Universe.empty(3, trajectory=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        u.load_new(str(path), format="H5MD", convert_units=False)
        assert u.trajectory.dt == pytest.approx(0.02)
        for ts in u.trajectory:
            assert ts.dt == pytest.approx(0.02) and ts.time == pytest.approx(0.02 * ts.frame)
            assert ts.data["step_dt"] == 1e-3


def test_frame_interval_stays_aligned_after_a_truncating_resume(tmp_path):
    """A restart drops the frames after its checkpoint; the resumed run's frames (here at
    another interval) keep one dt sample per frame."""
    mda = pytest.importorskip("MDAnalysis")
    path = tmp_path / "resume.h5"
    pos = np.zeros((2, 3))
    with TrajectoryWriter(path, n_capacity=2, box_lo=LO, box_hi=HI, boundary=BOUNDARY) as w:
        for k in range(4):
            w.write_frame(10 * k, 0.1 * k, position=pos)
    with TrajectoryWriter(path, n_capacity=2, append=True, truncate_after_step=10) as w:
        for k in (1, 2, 3):
            w.write_frame(10 + 5 * k, 0.1 + 0.05 * k, position=pos)
    with Trajectory(path) as t:
        steps, _, dt = t.observable("dt")
        np.testing.assert_array_equal(steps, t.steps)
        np.testing.assert_array_equal(t.steps, [0, 10, 15, 20, 25])
        np.testing.assert_allclose(dt, [0.1, 0.1, 0.05, 0.05, 0.05])
    u = mda.Universe.empty(2, trajectory=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        u.load_new(str(path), format="H5MD", convert_units=False)
        assert [round(float(ts.dt), 9) for ts in u.trajectory] == [0.1, 0.1, 0.05, 0.05, 0.05]
