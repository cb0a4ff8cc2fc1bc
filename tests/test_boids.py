"""Reynolds boids and the Vicsek model: rules by hand, allocation, field of view, obstacles,
frames, CPU = CUDA, Vicsek statistics and the default flock.

Reduced sizes for speed (stated here, as the issue allows): the flock test runs the
default ``flock`` scene with 300 boids in a 14 x 14 x 10 box (the default scene's boid
density, 0.15 per unit volume) around one sphere of radius 1.5, instead of 4,096 boids in
40 x 40 x 17 around three spheres.
"""
import math

import numpy as np
import pytest

import particlesim as ps
from particlesim.models.boids import BoidsSimulation, frame_quaternion
from particlesim.scene import validate

from devices import cuda_available


def scene(positions, velocities, boids=None, box=None, **scene_kw):
    raw = {
        "scene": {"model": "boids", "dt": 0.1, "precision": "float64", "seed": 7, **scene_kw},
        "box": {"lo": [-10.0, -10.0, -10.0], "hi": [10.0, 10.0, 10.0], "boundary": "open", **(box or {})},
        "particles": {"init": "explicit", "radius": 0.1, "mass": 1.0,
                      "positions": [list(map(float, p)) for p in positions],
                      "velocities": [list(map(float, v)) for v in velocities]},
        "boids": {"headings": "given", "separation_weight": 0.0, "alignment_weight": 0.0,
                  "cohesion_weight": 0.0, "max_force": 1e3, "min_speed": 0.0, "max_speed": 1e3,
                  "fov": 360.0, "separation_radius": 1.0, "alignment_radius": 2.0,
                  "cohesion_radius": 3.0, **(boids or {})},
    }
    return validate(raw, "<test>")


def one_step(sc, backend):
    sim = BoidsSimulation(sc, backend=backend)
    h0 = sim.state.to_host(("pos", "vel"))
    sim.step(1)
    h1 = sim.state.to_host(("pos", "vel", "force", "heading", "up", "side"))
    return sim, h0, h1


def check_motion(h0, h1, acc, dt=0.1):
    """Symplectic Euler: v1 = v0 + a dt, x1 = x0 + v1 dt (no limits active)."""
    np.testing.assert_allclose(h1["force"], acc, rtol=1e-12, atol=1e-12)
    v1 = h0["vel"] + acc * dt
    np.testing.assert_allclose(h1["vel"], v1, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(h1["pos"], h0["pos"] + v1 * dt, rtol=1e-12, atol=1e-12)


# -- each rule alone, by hand ---------------------------------------------------------------

def test_separation_alone(backend):
    # r = x_j - x_k = (0.5, 0.2, 0), r^2 = 0.29; a_k = w (-r / r^2), a_j = -a_k
    sc = scene([[0, 0, 0], [0.5, 0.2, 0]], [[1, 0, 0], [-1, 0, 0]], {"separation_weight": 2.0})
    _, h0, h1 = one_step(sc, backend)
    ak = 2.0 * -np.array([0.5, 0.2, 0.0]) / 0.29
    check_motion(h0, h1, np.array([ak, -ak]))


def test_alignment_alone(backend):
    # boid 0 sees 1 and 2 (within 2): a_0 = w (mean(v_1, v_2) - v_0); 1 and 2 are 1.58 apart
    x = [[0, 0, 0], [1, 0.5, 0], [0.5, -1, 0]]
    v = [[1, 0, 0], [0, 1, 0], [1, 1, 0.5]]
    sc = scene(x, v, {"alignment_weight": 0.5})
    _, h0, h1 = one_step(sc, backend)
    v = np.array(v, float)
    a0 = 0.5 * ((v[1] + v[2]) / 2 - v[0])
    a1 = 0.5 * ((v[0] + v[2]) / 2 - v[1])
    a2 = 0.5 * ((v[0] + v[1]) / 2 - v[2])
    assert np.linalg.norm(np.subtract(x[1], x[2])) < 2.0
    np.testing.assert_allclose(a0, [-0.25, 0.5, 0.125])
    check_motion(h0, h1, np.array([a0, a1, a2]))


def test_cohesion_alone(backend):
    # 4 boids; boid 3 is 3.5 from boid 0 (outside R_coh = 3) but within 3 of boids 1 and 2
    x = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [2.5, 2.5, 0]], float)
    v = [[0.1, 0, 0]] * 4
    sc = scene(x, v, {"cohesion_weight": 0.3})
    _, h0, h1 = one_step(sc, backend)
    # a_0 = 0.3 * (mean(x_1, x_2) - x_0) = 0.3 * (1, 1, 0)
    acc = np.zeros((4, 3))
    for k in range(4):
        nb = [j for j in range(4) if j != k and np.linalg.norm(x[j] - x[k]) < 3.0]
        acc[k] = 0.3 * (x[nb].mean(axis=0) - x[k])
    np.testing.assert_allclose(acc[0], [0.3, 0.3, 0.0])
    check_motion(h0, h1, acc)


def test_goal_seeking(backend):
    # a = w (v_max * unit(goal - x) - v)
    sc = scene([[0, 0, 0]], [[1, 0, 0]], {"goal": [0.0, 3.0, 4.0], "goal_weight": 0.5, "max_speed": 2.0})
    _, h0, h1 = one_step(sc, backend)
    a = 0.5 * (2.0 * np.array([0, 0.6, 0.8]) - np.array([1, 0, 0]))
    check_motion(h0, h1, a[None, :])


def test_sphere_look_ahead(backend):
    # heading +x at (-3, 0.5, 0), speed 2, look-ahead 2 s -> L = 4; sphere R = 1 at the origin,
    # body 0.1: the ray passes 0.5 from the centre and enters at s = 3 - sqrt(1.1^2 - 0.5^2);
    # urge = w A (1 - s / L) along +y (away from the centre, perpendicular to the heading)
    sc = scene([[-3, 0.5, 0]], [[2, 0, 0]], {"spheres": [[0.0, 0.0, 0.0, 1.0]], "lookahead": 2.0,
                                             "obstacle_weight": 0.5, "max_force": 3.0})
    _, h0, h1 = one_step(sc, backend)
    s = 3 - math.sqrt(1.1 ** 2 - 0.25)
    check_motion(h0, h1, np.array([[0.0, 0.5 * 3.0 * (1 - s / 4), 0.0]]))
    # heading away from it: no urge
    sc = scene([[-3, 0.5, 0]], [[-2, 0, 0]], {"spheres": [[0.0, 0.0, 0.0, 1.0]], "lookahead": 2.0})
    _, h0, h1 = one_step(sc, backend)
    assert np.all(h1["force"] == 0)


def test_wall_look_ahead(backend):
    # reflecting box wall at x = 10 is a plane n = (-1, 0, 0); gap = 10 - 7 - 0.1 = 2.9, heading
    # (0.8, 0.6, 0) closes at 0.8 -> hit after 3.625 < L = 5; urge along n + 0.8 h, normalised
    sc = scene([[7, 0, 0]], [[0.8, 0.6, 0]], {"lookahead": 5.0, "max_force": 2.0},
               box={"boundary": ["reflect", "open", "open"]})
    _, h0, h1 = one_step(sc, backend)
    q = np.array([-1, 0, 0]) + 0.8 * np.array([0.8, 0.6, 0])
    f = 2.0 * (1 - 3.625 / 5)
    check_motion(h0, h1, (f * q / np.linalg.norm(q))[None, :])


# -- field of view --------------------------------------------------------------------------

@pytest.mark.parametrize("angle,seen", [(0, True), (90, True), (130, True), (140, False), (180, False)])
def test_field_of_view(backend, angle, seen):
    # fov 270: boid 0 (heading +x) sees within 135 degrees of its heading; boid 1 at rest sees all
    t = math.radians(angle)
    sc = scene([[0, 0, 0], [0.8 * math.cos(t), 0.8 * math.sin(t), 0]], [[1, 0, 0], [0, 0, 0]],
               {"cohesion_weight": 1.0, "fov": 270.0})
    _, h0, h1 = one_step(sc, backend)
    r = h0["pos"][1] - h0["pos"][0]
    np.testing.assert_allclose(h1["force"][0], r if seen else 0.0, atol=1e-12)
    np.testing.assert_allclose(h1["force"][1], -r, atol=1e-12)


# -- prioritised allocation -----------------------------------------------------------------

def test_separation_takes_precedence():
    # separation urge 2 * 1/0.5 = 4 (-x) > budget 1.5: all of the budget goes to separation,
    # the opposing cohesion urge 5 * mean(r) = (9.17, 0, 0) gets nothing (a plain sum would
    # point the other way)
    x = [[0, 0, 0], [0.5, 0, 0], [2.5, 0.5, 0], [2.5, -0.5, 0]]
    v = [[0, 1, 0], [0, 1, 0], [0, 1, 0], [0, 1, 0]]
    base = {"separation_weight": 2.0, "cohesion_weight": 5.0, "max_force": 1.5}
    _, _, h1 = one_step(scene(x, v, base), "cpu")
    np.testing.assert_allclose(h1["force"][0], [-1.5, 0, 0], atol=1e-12)
    # with a large budget the cohesion urge is added on top
    _, _, h2 = one_step(scene(x, v, {**base, "max_force": 100.0}), "cpu")
    coh = 5.0 * np.mean(np.array(x[1:], float), axis=0)
    np.testing.assert_allclose(h2["force"][0], [-4, 0, 0] + coh, atol=1e-12)
    # budget between the two: separation in full, cohesion scaled to what is left
    _, _, h3 = one_step(scene(x, v, {**base, "max_force": 5.0}), "cpu")
    np.testing.assert_allclose(h3["force"][0], [-4, 0, 0] + coh / np.linalg.norm(coh), atol=1e-12)


def reference_steer(x, v, p, L=None):
    """O(N^2) NumPy reference of the neighbour rules and the priority allocation (no obstacles)."""
    n = len(x)
    out = np.zeros((n, 3))
    c = math.cos(math.radians(p["fov"] / 2)) if p["fov"] < 360 else -1.0
    for k in range(n):
        r = x - x[k]
        if L is not None:
            r -= L * np.round(r / L)
        d2 = (r ** 2).sum(1)
        sp = np.linalg.norm(v[k])
        cosang = (r @ v[k]) / np.maximum(np.sqrt(d2) * sp, 1e-300)
        see = (np.arange(n) != k) & ((cosang >= c) | (sp == 0))
        urges = []
        s = see & (d2 < p["separation_radius"] ** 2)
        urges.append(p["separation_weight"] * (-(r[s] / d2[s, None]).sum(0)))
        s = see & (d2 < p["alignment_radius"] ** 2)
        urges.append(p["alignment_weight"] * (v[s].mean(0) - v[k]) if s.any() else np.zeros(3))
        s = see & (d2 < p["cohesion_radius"] ** 2)
        urges.append(p["cohesion_weight"] * r[s].mean(0) if s.any() else np.zeros(3))
        rem = p["max_force"]
        for u in urges:
            m = np.linalg.norm(u)
            if m == 0 or rem <= 0:
                continue
            f = min(1.0, rem / m)
            out[k] += u * f
            rem -= m * f
    return out


def test_allocation_matches_reference_and_never_exceeds_max_force():
    g = np.random.default_rng(3)
    n = 64
    x = g.uniform(-2.5, 2.5, (n, 3))
    v = g.normal(0, 1, (n, 3))
    p = {"separation_weight": 1.5, "alignment_weight": 1.0, "cohesion_weight": 2.0, "max_force": 3.0,
         "fov": 300.0, "separation_radius": 0.8, "alignment_radius": 1.5, "cohesion_radius": 2.0}
    sim, h0, h1 = one_step(scene(x, v, p), "cpu")
    ref = reference_steer(h0["pos"], h0["vel"], p)
    np.testing.assert_allclose(h1["force"], ref, rtol=1e-10, atol=1e-12)
    mags = np.linalg.norm(h1["force"], axis=1)
    assert np.all(mags <= 3.0 * (1 + 1e-12))
    assert np.sum(mags > 3.0 * (1 - 1e-9)) > n // 4     # the budget does bind
    # the same with obstacles and walls in the mix, over many steps of a denser swarm
    sc = scene(x, v, {**p, "spheres": [[0.0, 0.0, 0.0, 1.0]], "min_speed": 0.5, "max_speed": 2.0},
               box={"lo": [-4.0, -4.0, -4.0], "hi": [4.0, 4.0, 4.0], "boundary": "reflect"})
    sim = BoidsSimulation(sc, backend="cpu")
    for _ in range(20):
        sim.step(1)
        h = sim.state.to_host(("force", "vel"))
        assert np.all(np.linalg.norm(h["force"], axis=1) <= 3.0 * (1 + 1e-12))
        sp = np.linalg.norm(h["vel"], axis=1)
        assert np.all((sp >= 0.5 - 1e-12) & (sp <= 2.0 + 1e-12))


# -- frames ---------------------------------------------------------------------------------

def test_frames_bank_into_the_turn():
    # a lateral separation push (-y) while flying +x: up leans towards the acceleration,
    # up* = normalize(g z + a_lat), then orthogonalised to the new heading; side = heading x up
    x = [[0, 0, 0], [0.0, 0.5, 0]]
    v = [[1, 0, 0], [1, 0, 0]]
    sc = scene(x, v, {"separation_weight": 1.0, "bank_gravity": 4.0, "bank_smoothing": 1.0})
    _, h0, h1 = one_step(sc, "cpu")
    a = h1["force"][0]
    np.testing.assert_allclose(a, [0, -2.0, 0], atol=1e-12)
    hd = h1["vel"][0] / np.linalg.norm(h1["vel"][0])
    np.testing.assert_allclose(h1["heading"][0], hd, atol=1e-12)
    alat = a - (a @ hd) * hd
    u = np.array([0, 0, 4.0]) + alat
    u -= (u @ hd) * hd
    u /= np.linalg.norm(u)
    np.testing.assert_allclose(h1["up"][0], u, atol=1e-12)
    np.testing.assert_allclose(h1["side"][0], np.cross(hd, u), atol=1e-12)
    assert h1["up"][0][1] < 0          # banked towards the turn (-y)
    q = frame_quaternion(h1["heading"], h1["up"], h1["side"])
    for k in range(2):
        w, qv = q[k, 0], q[k, 1:]

        def rot(e):
            return e + 2 * w * np.cross(qv, e) + 2 * np.cross(qv, np.cross(qv, e))

        np.testing.assert_allclose(rot(np.array([1.0, 0, 0])), h1["heading"][k], atol=1e-12)
        np.testing.assert_allclose(rot(np.array([0, 0, 1.0])), h1["up"][k], atol=1e-12)


# -- CPU and CUDA agree ---------------------------------------------------------------------

def flock_small(n, **extra):
    ov = [f"particles.count={n}", "box.lo=[-4.0, -4.0, -3.0]", "box.hi=[4.0, 4.0, 3.0]",
          "boids.spheres=[[0.0, 0.0, 0.0, 1.0]]", "scene.precision='float64'"]
    return ps.load_scene("flock", ov + [f"{k}={v}" for k, v in extra.items()])


@pytest.mark.skipif(not cuda_available(), reason="no CUDA GPU and NUMBA_ENABLE_CUDASIM is not set")
@pytest.mark.parametrize("rules", ["reynolds", "vicsek"])
def test_cpu_and_cuda_agree(rules):
    if rules == "reynolds":
        sc = flock_small(24, **{"boids.goal": "[1.0, 2.0, 0.5]"})
    else:
        sc = ps.load_scene("vicsek", ["particles.count=24", "box.hi=[3.0, 3.0, 1.0]", "boids.eta=1.0"])
    out = {}
    for be in ("cpu", "cuda"):
        sim = BoidsSimulation(sc, backend=be)
        sim.step(3)
        out[be] = (sim.state.to_host(("pos", "vel", "force", "heading", "up", "side")), sim.observables())
    for k in out["cpu"][0]:
        np.testing.assert_allclose(out["cuda"][0][k], out["cpu"][0][k], rtol=1e-9, atol=1e-11, err_msg=k)
    for k in out["cpu"][1]:
        np.testing.assert_allclose(out["cuda"][1][k], out["cpu"][1][k], rtol=1e-9, atol=1e-11, err_msg=k)


# -- Vicsek ---------------------------------------------------------------------------------

def test_vicsek_disordered_at_full_noise():
    # eta = 2 pi: headings are independent and uniform every step, so for N unit vectors
    # E[v_a] = sqrt(pi) / (2 sqrt(N)) (the Rayleigh mean); compare within 4 standard errors
    n, steps = 400, 300
    sc = ps.load_scene("vicsek", [f"particles.count={n}", "box.hi=[10.0, 10.0, 1.0]",
                                  f"boids.eta={2 * math.pi}"])
    sim = BoidsSimulation(sc, backend="cpu")
    va = []
    for _ in range(steps):
        sim.step(1)
        h = sim.state.to_host(("vel",))["vel"]
        va.append(np.linalg.norm(h.sum(0)) / (n * 0.03))
    va = np.array(va)
    np.testing.assert_allclose(np.linalg.norm(sim.state.to_host(("vel",))["vel"], axis=1), 0.03, rtol=1e-12)
    assert sim.observables()["order_parameter"] == pytest.approx(va[-1], rel=1e-9)
    expect = math.sqrt(math.pi) / (2 * math.sqrt(n))
    se = va.std(ddof=1) / math.sqrt(steps)
    assert abs(va.mean() - expect) < 4 * se, (va.mean(), expect, se)


def test_vicsek_orders_at_low_noise():
    sc = ps.load_scene("vicsek", ["particles.count=400", "box.hi=[10.0, 10.0, 1.0]", "boids.eta=0.1",
                                  "boids.v0=0.1"])
    sim = BoidsSimulation(sc, backend="cpu")
    va0 = sim.observables()["order_parameter"]
    sim.step(400)
    obs = sim.observables()
    assert va0 < 0.2
    assert obs["order_parameter"] > 0.9
    assert obs["polarisation"] == pytest.approx(obs["order_parameter"], rel=1e-9)


# -- the default flock ----------------------------------------------------------------------

def test_flock_polarises_without_collisions(tmp_path):
    """Reduced flock (see the module docstring): polarisation > 0.8 within 600 steps (12 s) from
    random starts, and no pair closer than min_distance (0.2, body contact) at any step after
    the first second."""
    sc = ps.load_scene("flock", ["particles.count=300", "box.lo=[-7.0, -7.0, -5.0]", "box.hi=[7.0, 7.0, 5.0]",
                                 "boids.spheres=[[0.0, 0.0, 0.0, 1.5]]", "scene.precision='float64'"])
    sim = BoidsSimulation(sc, backend="cpu")
    assert sim.observables()["polarisation"] < 0.3
    per_second = round(1.0 / sim.dt)
    sim.step(per_second)
    pol = []
    for _ in range(600 - per_second):
        sim.step(1)
        d, close = sim.neighbour_stats()
        assert d.min() >= 0.2, f"step {sim.step_count}: two boids {d.min():.3f} apart"
        assert close.sum() == 0
        pol.append(sim.observables()["polarisation"]) if sim.step_count % 10 == 0 else None
    assert pol[-1] > 0.8, pol
    assert sim.observables()["close_pairs"] == 0
    h = sim.state.to_host(("pos",))["pos"]
    assert np.all(np.linalg.norm(h, axis=1) >= 1.5 + 0.1 - 1e-9)   # none inside the obstacle
    assert np.all(np.abs(h[:, 2]) <= 5.0 - 0.1 + 1e-9)

    # orientation goes to the trajectory
    path = tmp_path / "flock.h5"
    with sim.open_writer(path) as w:
        sim.write_frame(w)
    from particlesim.io import Trajectory
    with Trajectory(path) as t:
        f = t.frame(0, "all")
        assert f["heading"].shape == (300, 3)
        assert f["orientation"].shape == (300, 4)
        np.testing.assert_allclose(np.linalg.norm(f["orientation"], axis=1), 1.0, rtol=1e-6)
        assert t.observable("polarisation")[-1] > 0.8


def test_scene_errors():
    with pytest.raises(ps.SceneError, match=r"\[boids\] min_speed"):
        BoidsSimulation(scene([[0, 0, 0]], [[1, 0, 0]], {"min_speed": 5.0, "max_speed": 1.0}))
    with pytest.raises(ps.SceneError, match=r"\[boids\] min_distance"):
        BoidsSimulation(scene([[0, 0, 0]], [[1, 0, 0]], {"min_distance": 5.0}))
    with pytest.raises(ps.SceneError, match=r"\[boids\] spheres"):
        validate({"scene": {"model": "boids"}, "particles": {"count": 2, "radius": 0.1},
                  "boids": {"spheres": [[0, 0, 0]]}}, "<test>")
