"""The renderer (particlesim.render, kernels in particlesim.kernels.render) on both backends.

Float atomics add in thread order, so sums are compared with a tolerance. Images are
tiny (32x24) and particle counts small so the CUDA simulator stays quick.
"""
import math
import os

import numpy as np
import pytest

from particlesim.render import Camera, RenderError, render_frame, tonemap

W, H = 32, 24


def ortho():
    """One pixel per length unit, looking down -z; world (0, 0) is the corner of pixel (16, 12)."""
    return Camera("orthographic", (0.0, 0.0, 10.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), view_height=H)


def at_pixel_centre(px, py):
    """World (x, y, 0) that the ortho camera maps to the centre of pixel (px, py)."""
    return [px + 0.5 - W / 2, H / 2 - (py + 0.5), 0.0]


def test_two_particles_on_one_pixel_add(backend):
    p = np.array([at_pixel_centre(10, 5), at_pixel_centre(10, 5)])
    col = np.array([[0.25, 0.5, 0.125], [0.5, 0.0, 1.0]])
    alpha = np.array([1.0, 0.5])
    img = render_frame(p, colors=col, alphas=alpha, shapes="point", camera=ortho(), width=W, height=H,
                       backend=backend)
    assert img.shape == (H, W, 3) and img.dtype == np.float32
    np.testing.assert_allclose(img[5, 10], col[0] * alpha[0] + col[1] * alpha[1], rtol=1e-6)
    img[5, 10] = 0
    assert not img.any()


def test_overlapping_blobs_are_the_sum_of_single_blobs(backend):
    p = np.array([at_pixel_centre(14, 11), [at_pixel_centre(14, 11)[0] + 1.3, -0.7, 0.0]])
    col = np.array([[1.0, 0.2, 0.1], [0.1, 0.3, 1.0]])
    kw = dict(sizes=2.5, camera=ortho(), width=W, height=H, backend=backend)
    both = render_frame(p, colors=col, **kw)
    one = render_frame(p[:1], colors=col[:1], **kw)
    two = render_frame(p[1:], colors=col[1:], **kw)
    assert (one > 0).sum() > 9 and (two > 0).sum() > 9  # real footprints, not points
    np.testing.assert_allclose(both, one + two, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("footprint", ["gaussian", "disc", "sphere"])
def test_intensity_is_conserved(backend, footprint):
    rng = np.random.default_rng(7)
    n = 24
    p = np.zeros((n, 3))
    p[:, 0] = rng.uniform(-8, 8, n)   # at least 4 px from the edges, sizes <= 2.2 px
    p[:, 1] = rng.uniform(-5, 5, n)
    p[:, 2] = rng.uniform(-2, 2, n)
    col = rng.uniform(0, 1, (n, 3))
    alpha = rng.uniform(0.2, 1, n)
    size = rng.uniform(0.0, 2.2, n)   # includes sub-pixel blobs (drawn as points)
    img = render_frame(p, colors=col, alphas=alpha, sizes=size, camera=ortho(), width=W, height=H,
                       backend=backend, footprint=footprint, gain=2.0)
    want = 2.0 * (col * alpha[:, None]).sum(0)
    np.testing.assert_allclose(img.astype(np.float64).sum((0, 1)), want, rtol=1e-4)
    assert (img.sum(2) > 0).sum() > n  # footprints cover more than one pixel each


def test_private_and_atomic_accumulation_agree(backend):
    rng = np.random.default_rng(11)
    n = 40
    p = np.zeros((n, 3))
    p[:, 0] = rng.uniform(-14, 14, n)  # some footprints cross the image edges
    p[:, 1] = rng.uniform(-10, 10, n)
    kw = dict(colors=rng.uniform(0, 1, (n, 3)), sizes=rng.uniform(0, 2.5, n), shapes=np.arange(n) % 4,
              velocities=rng.normal(0, 8, (n, 3)), headings=rng.normal(0, 1, (n, 3)), shutter=0.5,
              camera=ortho(), width=W, height=H, backend=backend)
    atomic = render_frame(p, accumulate="atomic", **kw)
    private = render_frame(p, accumulate="private", **kw)
    assert (atomic > 0).sum() > 3 * n
    np.testing.assert_allclose(private, atomic, rtol=1e-5, atol=1e-7)
    # private copies add in a fixed order: the same image, bit for bit
    assert np.array_equal(render_frame(p, accumulate="private", **kw), private)
    # only plain points: the two-pass point path alone
    kw.update(shapes=np.zeros(n, np.int64), shutter=0.0)
    pts = render_frame(p, accumulate="private", **kw)
    assert (pts > 0).any()
    np.testing.assert_allclose(pts, render_frame(p, accumulate="atomic", **kw), rtol=1e-5, atol=1e-7)


def test_light_outside_the_image_or_behind_the_camera_is_dropped(backend):
    p = np.array([[-W, 0.0, 0.0], [0.0, 4 * H, 0.0]])  # left of and above the image
    img = render_frame(p, sizes=1.0, camera=ortho(), width=W, height=H, backend=backend)
    assert not img.any()
    cam = Camera("perspective", (0.0, 0.0, 10.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), fov=40.0)
    img = render_frame(np.array([[0.0, 0.0, 12.0], [0.0, 0.0, 0.0]]), camera=cam, width=W, height=H,
                       backend=backend, shapes="point")
    assert np.argwhere(img.sum(2) > 0).tolist() == [[H // 2, W // 2]]


def lit_extent(img):
    """Distance in pixels between the centres of the two lit pixels farthest apart."""
    ys, xs = np.nonzero(img.sum(2) > 0)
    pts = np.stack([xs, ys], 1).astype(float)
    d = np.sqrt(((pts[:, None] - pts[None]) ** 2).sum(-1))
    return d.max()


@pytest.mark.parametrize("length,direction", [(10.0, (1.0, 0.0)), (15.0, (0.6, 0.8)), (7.5, (-0.8, 0.6))])
def test_streak_is_speed_times_shutter_long(backend, length, direction):
    shutter = 0.5
    speed = length / shutter  # pixels per time unit under the 1 px/unit camera
    v = np.array([[direction[0] * speed, direction[1] * speed, 0.0]])
    p = np.array([at_pixel_centre(15, 11)])
    img = render_frame(p, velocities=v, shapes="streak", colors=[1.0, 0.5, 0.25], camera=ortho(),
                       width=W, height=H, backend=backend, shutter=shutter)
    assert abs(lit_extent(img) - length) <= 1.0
    # the streak is centred on the particle and keeps its intensity
    np.testing.assert_allclose(img.astype(np.float64).sum((0, 1)), [1.0, 0.5, 0.25], rtol=1e-5)
    ys, xs = np.nonzero(img.sum(2) > 0)
    assert abs(xs.mean() - 15) <= 1 and abs(ys.mean() - 11) <= 1
    # a zero shutter or a blob shape without motion_blur draws no streak
    for kw in (dict(shapes="streak", shutter=0.0), dict(shapes="blob", shutter=shutter)):
        still = render_frame(p, velocities=v, camera=ortho(), width=W, height=H, backend=backend, **kw)
        assert (still.sum(2) > 0).sum() == 1
    blur = render_frame(p, velocities=v, shapes="blob", motion_blur=True, shutter=shutter, camera=ortho(),
                        width=W, height=H, backend=backend)
    assert abs(lit_extent(blur) - length) <= 1.0


def test_perspective_streak_length_after_projection(backend):
    cam = Camera("perspective", (0.0, 0.0, 8.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), fov=60.0)
    p = np.array([[0.1, 0.2, 1.0]])
    v = np.array([[2.0, -1.0, 0.5]])
    shutter = 1.5
    ends = cam.project(np.array([p[0] - v[0] * shutter / 2, p[0] + v[0] * shutter / 2]), W, H)
    length = float(np.linalg.norm(ends[1] - ends[0]))
    assert length > 5
    img = render_frame(p, velocities=v, shapes="streak", shutter=shutter, camera=cam, width=W, height=H,
                       backend=backend)
    assert abs(lit_extent(img) - length) <= 1.5


def camera_basis(eye, look, up):
    f = np.subtract(look, eye)
    f = f / np.linalg.norm(f)
    r = np.cross(f, up)
    r = r / np.linalg.norm(r)
    return f, r, np.cross(r, f)


def test_perspective_puts_a_point_at_the_expected_pixel(backend):
    eye, look, up, fov = (1.0, 2.0, 6.0), (0.5, 0.0, 0.0), (0.0, 1.0, 0.0), 50.0
    f, r, u = camera_basis(eye, look, up)
    focal = (H / 2) / math.tan(math.radians(fov) / 2)
    targets = [(20, 7, 4.0), (3, 20, 9.0), (16, 12, 2.5)]
    pts = []
    for px, py, depth in targets:
        # the ray through the centre of pixel (px, py), at this depth along the view axis
        sx, sy = (px + 0.5 - W / 2) / focal, (H / 2 - (py + 0.5)) / focal
        pts.append(np.add(eye, depth * (f + sx * r + sy * u)))
    cam = Camera("perspective", eye, look, up, fov=fov)
    for (px, py, _), q in zip(targets, pts):
        img = render_frame(np.array([q]), shapes="point", camera=cam, width=W, height=H, backend=backend)
        lit = np.argwhere(img.sum(2) > 0)
        assert lit.tolist() == [[py, px]]
    # the look-at point is the image centre
    assert np.allclose(cam.project(np.array([look]), W, H), [[W / 2, H / 2]])


def test_perspective_blob_shrinks_with_distance(backend):
    cam = Camera("perspective", (0.0, 0.0, 10.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), fov=40.0)
    near = render_frame(np.array([[0.0, 0.0, 5.0]]), sizes=0.4, camera=cam, width=W, height=H,
                        backend=backend, footprint="disc")
    far = render_frame(np.array([[0.0, 0.0, -5.0]]), sizes=0.4, camera=cam, width=W, height=H,
                       backend=backend, footprint="disc")
    focal = (H / 2) / math.tan(math.radians(20.0))
    for img, depth in ((near, 5.0), (far, 15.0)):
        area = (img.sum(2) > 0).sum()
        rad = 0.4 * focal / depth
        assert abs(area - math.pi * rad * rad) < 2 * math.pi * rad + 2  # pixel-count circle
    assert (near.sum(2) > 0).sum() > 3 * (far.sum(2) > 0).sum()


def test_orthographic_projection(backend):
    cam = Camera("orthographic", (5.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), view_height=12.0)
    f, r, u = camera_basis((5.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    q = 3.1 * r + 1.6 * u + np.array([40.0, 0, 0])  # depth does not matter, even behind the eye
    img = render_frame(np.array([q]), shapes="point", camera=cam, width=W, height=H, backend=backend)
    s = H / 12.0
    want = [[math.floor(H / 2 - 1.6 * s), math.floor(W / 2 + 3.1 * s)]]
    assert np.argwhere(img.sum(2) > 0).tolist() == want


def test_glyphs_point_along_the_heading(backend):
    c = at_pixel_centre(15, 11)
    p = np.array([c])
    for heading, axis, sign in (((1.0, 0.0, 0.0), 1, +1), ((0.0, 1.0, 0.0), 0, -1), ((-1, 0.0, 0.3), 1, -1)):
        img = render_frame(p, headings=np.array([heading]), sizes=5.0, colors=[0.5, 0.5, 0.5], camera=ortho(),
                           width=W, height=H, backend=backend)
        lit = np.argwhere(img.sum(2) > 0)
        d = (lit[:, axis] - (15 if axis == 1 else 11)) * sign
        assert d.max() >= 4 and -d.min() <= 3.5   # tip 5 px ahead, base 3 px behind
        np.testing.assert_allclose(img.astype(np.float64).sum((0, 1)), [0.5] * 3, rtol=1e-5)
    # a heading along the view axis cannot be drawn as a glyph: it becomes a blob
    img = render_frame(p, headings=np.array([[0.0, 0.0, 1.0]]), sizes=2.0, camera=ortho(), width=W, height=H,
                       backend=backend)
    lit = np.argwhere(img.sum(2) > 0)
    assert np.allclose(lit.mean(0), [11, 15], atol=0.01)


def test_tonemap_kernel_matches_the_formula(backend):
    vals = np.array([0.0, 1e-4, 0.05, 0.3, 1.0, 3.0, 100.0, -1.0], dtype=np.float32)
    img = np.zeros((2, 4, 3), np.float32)
    img.reshape(-1)[: len(vals)] = vals
    for op in ("exp", "reinhard"):
        out = tonemap(img, exposure=1.5, operator=op, backend=backend)
        y = np.maximum(img.astype(np.float64) * 1.5, 0)
        m = 1 - np.exp(-y) if op == "exp" else y / (1 + y)
        srgb = np.where(m <= 0.0031308, 12.92 * m, 1.055 * np.power(m, 1 / 2.4) - 0.055)
        want = np.clip(np.floor(srgb * 255 + 0.5), 0, 255).astype(np.uint8)
        assert out.dtype == np.uint8 and out.shape == img.shape
        assert np.abs(out.astype(int) - want).max() <= 1
    assert tonemap(img, exposure=1.0, backend=backend).reshape(-1)[6] >= 254


def test_bad_arguments_raise():
    p = np.zeros((2, 3))
    with pytest.raises(RenderError):
        render_frame(np.zeros((2, 2)), width=W, height=H)
    with pytest.raises(RenderError):
        render_frame(p, colors=np.ones((3, 3)), width=W, height=H)
    with pytest.raises(RenderError):
        render_frame(p, shapes=7, width=W, height=H)
    with pytest.raises(RenderError):
        render_frame(p, footprint="square", width=W, height=H)
    with pytest.raises(RenderError):
        render_frame(p, width=0, height=H)
    with pytest.raises(ValueError):
        Camera("perspective", (0, 0, 5), (0, 0, 0), up=(0, 0, 1))
    with pytest.raises(ValueError):
        Camera("fisheye")


# -- files and the command line -------------------------------------------------------------

def write_traj(path, extras=True, frames=3):
    from particlesim.io import TrajectoryWriter
    rng = np.random.default_rng(3)
    n = 12
    text = '[scene]\ngravity = [0.0, 0.0, -9.8]\n[particles]\nradius = 0.05\n'
    with TrajectoryWriter(path, n_capacity=n, box_lo=[-1, -1, -1], box_hi=[1, 1, 1],
                          boundary=["reflect"] * 3, scene_text=text) as w:
        for k in range(frames):
            pos = rng.uniform(-0.8, 0.8, (n, 3))
            ex = None
            if extras:
                ex = {"color": rng.uniform(0, 1, (n, 3)).astype(np.float32),
                      "alpha": np.full(n, 0.8, np.float32), "size": np.full(n, 0.06, np.float32),
                      "shape": (np.arange(n) % 3).astype(np.int32)}
            w.write_frame(k * 10, k * 0.1, position=pos, velocity=rng.normal(0, 1, (n, 3)), extra=ex)
    return path


def cli(*args):
    from particlesim.cli import main
    return main([str(a) for a in args])


def test_cli_render_writes_png_and_refuses_to_overwrite(tmp_path, backend, capsys):
    import imageio.v2 as iio
    traj = write_traj(tmp_path / "t.h5")
    png = tmp_path / "t.png"
    base = ("render", traj, "--width", W, "--height", H, "--render-backend", backend)
    assert cli(*base, "-o", png) == 0
    pic = iio.imread(png)
    assert pic.shape == (H, W, 3) and pic.dtype == np.uint8 and pic.max() > 0
    before = png.read_bytes()
    assert cli(*base, "--frame", 0, "-o", png) == 2
    assert "exists" in capsys.readouterr().err
    assert png.read_bytes() == before
    assert cli(*base, "--frame", 0, "-o", png, "--overwrite", "--camera", "orthographic",
               "--eye", "0,0,5", "--up", "0,1,0") == 0
    assert png.read_bytes() != before


def test_cli_render_defaults_without_extra_fields(tmp_path):
    from particlesim.render.files import render_file
    traj = write_traj(tmp_path / "plain.h5", extras=False, frames=1)
    pixels, exposure = render_file(traj, 0, tmp_path / "p.png", width=W, height=H)
    assert pixels.max() > 0 and exposure > 0 and os.path.exists(tmp_path / "p.png")
    # motion blur from --shutter when the file has no shapes
    assert cli("render", traj, "-o", tmp_path / "b.png", "--width", W, "--height", H, "--shutter", 0.2) == 0


@pytest.mark.parametrize("bad", ["not_hdf5", "missing", "frame", "extension", "vector", "exposure"])
def test_cli_render_bad_input_exits_2_and_writes_nothing(tmp_path, bad, capsys):
    traj = write_traj(tmp_path / "t.h5", frames=2)
    out = tmp_path / "o.png"
    args = ["render", traj, "-o", out, "--width", W, "--height", H]
    if bad == "not_hdf5":
        args[1] = tmp_path / "x.h5"
        args[1].write_text("this is not HDF5\n")
    elif bad == "missing":
        args[1] = tmp_path / "nope.h5"
    elif bad == "frame":
        args += ["--frame", 5]
    elif bad == "extension":
        out = tmp_path / "o.jpg"
        args[3] = out
    elif bad == "vector":
        args += ["--eye", "1,2"]
    elif bad == "exposure":
        args += ["--exposure", "-3"]
    assert cli(*args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("particlesim: error:")
    assert not out.exists()


def test_cli_render_movie(tmp_path):
    import imageio.v3 as iio3
    traj = write_traj(tmp_path / "t.h5", frames=3)
    gif = tmp_path / "m.gif"
    assert cli("render", traj, "--movie", gif, "--width", W, "--height", H) == 0
    assert iio3.improps(gif).shape[0] == 3
    assert cli("render", traj, "--movie", gif, "--width", W, "--height", H) == 2  # exists
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        assert cli("render", traj, "--movie", tmp_path / "m.mp4", "--width", W, "--height", H) == 2
        assert not (tmp_path / "m.mp4").exists()


def test_run_render_option_checks_before_running(tmp_path):
    from particlesim.render.command import check_run_render
    png = tmp_path / "a.png"
    assert check_run_render(png, tmp_path / "t.h5", False) is None
    png.write_bytes(b"x")
    assert "exists" in check_run_render(png, tmp_path / "t.h5", False)
    assert check_run_render(png, tmp_path / "t.h5", True) is None
    assert "needs a trajectory" in check_run_render(png, None, True)
    assert "unsupported" in check_run_render(tmp_path / "a.bmp", tmp_path / "t.h5", True)
