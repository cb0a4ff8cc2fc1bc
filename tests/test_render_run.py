"""Pictures drawn during a run (``particlesim run --render-every K --frames DIR``), against
``particlesim render`` of the trajectory frame of the same step.

A tiny scene without collisions (27 falling spheres, no grid) keeps the compile short; the
picture is 32x24. Float atomics add in thread order, so the CPU runs these with one numba
thread (the sums are then the same in both renderings, bit for bit).
"""
import os

import numpy as np
import pytest

SCENE = """
[scene]
name = "drops"
model = "dem"
dt = 0.01
steps = 6
precision = "{precision}"
gravity = [0.0, -9.8, 0.0]
[box]
lo = [-1.0, -1.0, -1.0]
hi = [1.0, 1.0, 1.0]
[particles]
count = 27
radius = 0.1
init = "lattice"
spacing = 0.6
region_lo = [-0.6, -0.6, -0.6]
[output]
every = 2
[render]
width = 32
height = 24
eye = [0.5, 1.0, 6.0]
fov = 30.0
{extra}
"""


def write_scene(path, precision="float32", extra=""):
    path.write_text(SCENE.format(precision=precision, extra=extra))
    return path


def cli(*args):
    from particlesim.cli import main
    return main([str(a) for a in args])


@pytest.fixture
def one_thread():
    import numba
    t = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(t)


def test_frames_at_the_right_steps_match_render_of_the_trajectory(tmp_path, backend, one_thread, capsys):
    import imageio.v2 as iio
    from particlesim.io import Trajectory
    precision = "float64" if backend == "cpu" else "float32"  # float64: the state is cast on the device
    scene = write_scene(tmp_path / "drops.toml", precision)
    traj, frames, gif = tmp_path / "t.h5", tmp_path / "frames", tmp_path / "m.gif"
    assert cli("run", scene, "--steps", 6, "--out", traj, "--backend", backend, "--render-every", 2,
               "--frames", frames, "--movie", gif) == 0
    out = capsys.readouterr().out
    assert "frames" in out and "4 pictures every 2 steps" in out
    names = sorted(os.listdir(frames))
    assert names == [f"frame_{k:06d}.png" for k in (0, 2, 4, 6)]
    with Trajectory(traj) as t:
        steps = [int(s) for s in t.steps]
    assert steps == [0, 2, 4, 6]
    previous = None
    for j, step in enumerate(steps):
        live = iio.imread(frames / f"frame_{step:06d}.png")
        assert live.shape == (24, 32, 3) and live.max() > 0
        ref = tmp_path / f"ref{j}.png"
        assert cli("render", traj, "--frame", j, "-o", ref, "--render-backend", backend) == 0
        np.testing.assert_array_equal(live, iio.imread(ref))
        if previous is not None:
            assert not np.array_equal(live, previous)  # the spheres fall: the pictures change
        previous = live
    import imageio.v3 as iio3
    assert iio3.improps(gif).shape[0] == 4


def test_scene_render_section_and_the_overwrite_refusal(tmp_path, one_thread, capsys):
    frames = tmp_path / "shots"
    scene = write_scene(tmp_path / "drops.toml", extra=f'every = 3\nframes = "{frames}"\n')
    assert cli("run", scene, "--steps", 3, "--out", tmp_path / "a.h5") == 0
    assert sorted(os.listdir(frames)) == ["frame_000000.png", "frame_000003.png"]
    capsys.readouterr()
    before = {p: (frames / p).read_bytes() for p in os.listdir(frames)}
    # a non-empty frames directory: one error line, exit 2, nothing run or written
    assert cli("run", scene, "--steps", 3, "--out", tmp_path / "b.h5") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("particlesim: error:") and "not empty" in err[0]
    assert "--overwrite" in err[0] and str(frames) in err[0]
    assert not (tmp_path / "b.h5").exists()
    assert {p: (frames / p).read_bytes() for p in os.listdir(frames)} == before
    # --overwrite writes into it; --render-every on the command line wins over the scene's
    assert cli("run", scene, "--steps", 2, "--out", tmp_path / "b.h5", "--overwrite", "--render-every", 1) == 0
    assert sorted(os.listdir(frames)) == ["frame_000000.png", "frame_000001.png", "frame_000002.png",
                                          "frame_000003.png"]


@pytest.mark.parametrize("bad", ["no_frames", "no_every", "file", "movie_ext", "color_by", "scene_key"])
def test_bad_frame_options_exit_2_before_running(tmp_path, bad, capsys):
    scene = write_scene(tmp_path / "drops.toml", extra='fps = -1\n' if bad == "scene_key" else "")
    out = tmp_path / "t.h5"
    args = ["run", scene, "--steps", 1, "--out", out]
    if bad == "no_frames":
        args += ["--render-every", 2]
    elif bad == "no_every":
        args += ["--frames", tmp_path / "f"]
    elif bad == "file":
        (tmp_path / "f").write_text("x")
        args += ["--render-every", 1, "--frames", tmp_path / "f"]
    elif bad == "movie_ext":
        args += ["--render-every", 1, "--frames", tmp_path / "f", "--movie", tmp_path / "m.avi"]
    elif bad == "color_by":
        args += ["--render-every", 1, "--frames", tmp_path / "f", "--color-by", "height"]
    assert cli(*args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("particlesim: error:")
    if bad == "scene_key":
        assert "[render] fps" in err[0] and "drops.toml" in err[0]
    assert not out.exists()
    assert bad == "file" or not (tmp_path / "f").exists()


def test_heading_field_skips_quaternions(tmp_path):
    """Boids trajectories hold 'orientation' as (n, 4) quaternions and 'heading' as (n, 3):
    glyphs follow 'heading'; naming the quaternion field is a clear error."""
    from particlesim.io import TrajectoryWriter
    from particlesim.render import RenderError
    from particlesim.render.files import FrameSource, render_file
    n = 5
    rng = np.random.default_rng(1)
    path = tmp_path / "b.h5"
    head = rng.normal(size=(n, 3))
    with TrajectoryWriter(path, n_capacity=n, box_lo=[-1] * 3, box_hi=[1] * 3, boundary=["periodic"] * 3,
                          scene_text="[particles]\nradius = 0.05\n") as w:
        w.write_frame(0, 0.0, position=rng.uniform(-0.5, 0.5, (n, 3)), velocity=head,
                      extra={"orientation": rng.normal(size=(n, 4)), "heading": head})
    src = FrameSource(path)
    a = src.attributes(0)
    src.close()
    np.testing.assert_allclose(a["heading"], head.T)
    assert a["shape"].tolist() == [3]  # glyphs
    with pytest.raises(RenderError, match="4 components"):
        FrameSource(path, heading_field="orientation")
    pixels, _ = render_file(path, 0, width=32, height=24)
    assert pixels.max() > 0
