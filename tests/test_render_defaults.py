"""The picture defaults: DEM spheres coloured by height with sphere footprints (not washed-out
white), colour ranges from the data, the camera framing the particles when they fill little
of the box, 2-D scenes seen from above, and frames drawn during a run equal to `render` of
the trajectory under these defaults.

Tiny DEM scenes without collisions (no grid, a short compile) and 64x48 pictures."""
import os

import numpy as np
import pytest

from particlesim.render.files import (auto_camera, color_values, frame_region, is_planar,
                                      scene_picture_defaults)

BED = """
[scene]
name = "bed"
model = "dem"
dt = 0.01
steps = 2
precision = "float64"
gravity = [0.0, -9.8, 0.0]
[box]
lo = [-1.0, -1.0, -1.0]
hi = [1.0, 1.0, 1.0]
[particles]
count = 300
radius = 0.06
init = "lattice"
region_lo = [-0.9, -0.94, -0.9]
[output]
every = 1
[render]
width = 64
height = 48
"""

# a small cluster in a big box (fireworks fill the bottom of an 80 m box)
CLUSTER = BED.replace('count = 300', 'count = 27').replace('lo = [-1.0, -1.0, -1.0]', 'lo = [-20.0, -1.0, -20.0]') \
             .replace('hi = [1.0, 1.0, 1.0]', 'hi = [20.0, 40.0, 20.0]').replace('region_lo = [-0.9, -0.94, -0.9]',
                                                                                'region_lo = [0.0, 0.0, 0.0]')


def cli(*args):
    from particlesim.cli import main
    return main([str(a) for a in args])


@pytest.fixture(scope="module")
def bed(tmp_path_factory):
    d = tmp_path_factory.mktemp("bed")
    (d / "bed.toml").write_text(BED)
    assert cli("run", d / "bed.toml", "--out", d / "bed.h5", "--render", d / "bed.png") == 0
    return d


def test_default_dem_picture_is_coloured_by_height_not_white(bed):
    import imageio.v2 as iio
    img = iio.imread(bed / "bed.png").astype(int)
    lit = img.max(axis=2) > 40
    assert lit.mean() > 0.05
    white = (img.min(axis=2) > 200) & lit
    assert white.sum() < 0.05 * lit.sum()
    # the spheres fill the lowest 0.9 of a 2 m box, yet their colours span the ramp (the
    # range follows the heights, not the box): blue low spheres and red-orange high ones
    r, b = img[..., 0][lit], img[..., 2][lit]
    assert np.mean(b > r + 60) > 0.05 and np.mean(r > b + 60) > 0.05


def test_colour_range_follows_the_data():
    pos = np.zeros((200, 3))
    pos[:, 1] = np.linspace(-0.95, -0.8, 200)  # a settled bed low in a [-1, 1] box
    v, (lo, hi) = color_values("height", pos, None, None, (0.0, 1.0, 0.0))
    assert lo == pytest.approx(np.percentile(pos[:, 1], 1)) and hi == pytest.approx(np.percentile(pos[:, 1], 99))
    assert v.min() < 0.01 and v.max() > 0.99
    vel = np.zeros((200, 3))
    vel[:, 0] = np.arange(200.0)
    v, _ = color_values("speed", pos, vel, None, (0.0, 1.0, 0.0), fixed=(0.0, 398.0))
    assert v.max() == pytest.approx(0.5)  # a movie's fixed range is used as given


def test_auto_framing_puts_the_particles_inside_a_tight_frame():
    lo, hi = np.array([-20.0, -1.0, -20.0]), np.array([20.0, 40.0, 20.0])
    rs = np.random.default_rng(2)
    pos = rs.uniform([0, 0, 0], [3, 2, 1], (500, 3))
    flo, fhi = frame_region(lo, hi, pos, 0.05)
    assert np.all(flo <= pos.min(0)) and np.all(fhi >= pos.max(0)) and np.linalg.norm(fhi - flo) < 8
    cam = auto_camera(lo, hi, pos, 640, 480, (0.0, 1.0, 0.0), 0.05)
    corners = np.array([[(pos.max(0) if (c >> a) & 1 else pos.min(0))[a] for a in range(3)] for c in range(8)])
    px = cam.project(corners, 640, 480)
    assert np.all(np.isfinite(px)) and np.all((px >= 0) & (px <= [640, 480]))
    # and the frame is tight: the particles span a good part of the picture
    span = px.max(0) - px.min(0)
    assert span.max() > 0.4 * 640
    # particles filling the box: the box is framed as before
    full = rs.uniform(lo, hi, (500, 3))
    assert all(np.array_equal(a, b) for a, b in zip(frame_region(lo, hi, full, 0.05), (lo, hi)))


def test_small_cluster_render_is_framed(tmp_path):
    import imageio.v2 as iio
    (tmp_path / "c.toml").write_text(CLUSTER)
    assert cli("run", tmp_path / "c.toml", "--out", tmp_path / "c.h5", "--steps", 1,
               "--render", tmp_path / "c.png") == 0
    img = iio.imread(tmp_path / "c.png")
    ys, xs = np.nonzero(img.max(axis=2) > 40)
    # a 0.4 m cluster in a 40 m box, framed: it spans a third of the picture, not a pixel
    assert (ys.max() - ys.min()) > 0.3 * img.shape[0] and (xs.max() - xs.min()) > 0.25 * img.shape[1]


def test_two_d_scenes_are_seen_from_above():
    assert is_planar({"scene": {"model": "boids"}, "boids": {"dims": 2}})
    assert not is_planar({"scene": {"model": "boids"}, "boids": {"dims": 3}})
    lo, hi = np.array([0.0, 0.0, -0.01]), np.array([10.0, 10.0, 0.01])
    pos = np.random.default_rng(3).uniform(lo, hi, (400, 3))
    cam = auto_camera(lo, hi, pos, 640, 480, (0.0, 1.0, 0.0), 0.0, planar=True)
    np.testing.assert_allclose(cam.forward, [0.0, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(cam.true_up, [0.0, 1.0, 0.0], atol=1e-12)
    # an up along z (gravity along z) cannot be the picture's up when looking down z
    cam = auto_camera(lo, hi, pos, 640, 480, (0.0, 0.0, 1.0), 0.0, planar=True)
    np.testing.assert_allclose(cam.forward, [0.0, 0.0, -1.0], atol=1e-12)


def test_model_defaults():
    assert scene_picture_defaults({"scene": {}}) == {"color_by": "height", "footprint": "sphere"}
    assert scene_picture_defaults({"scene": {"model": "reeves"}}) == {}


def test_frames_during_a_run_match_render_under_the_defaults(tmp_path):
    import numba
    import imageio.v2 as iio
    t = numba.get_num_threads()
    numba.set_num_threads(1)  # float atomics add in thread order
    try:
        (tmp_path / "c.toml").write_text(CLUSTER)
        assert cli("run", tmp_path / "c.toml", "--out", tmp_path / "t.h5", "--steps", 2, "--render-every", 2,
                   "--frames", tmp_path / "f") == 0
        assert sorted(os.listdir(tmp_path / "f")) == ["frame_000000.png", "frame_000002.png"]
        for j, step in enumerate((0, 2)):  # a trajectory frame every step
            assert cli("render", tmp_path / "t.h5", "--frame", step, "-o", tmp_path / f"r{j}.png") == 0
            np.testing.assert_array_equal(iio.imread(tmp_path / "f" / f"frame_{step:06d}.png"),
                                          iio.imread(tmp_path / f"r{j}.png"))
    finally:
        numba.set_num_threads(t)
