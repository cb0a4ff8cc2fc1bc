"""Reeves particle systems: emission statistics, the life cycle, division, determinism, output.

CPU cases run in float64 (one compiled kernel set for the whole file); CUDA-simulator
cases use a few dozen particles and a few steps.
"""
import numba
import numpy as np
import pytest

from particlesim import rng
from particlesim.models.reeves import emitters as E
from particlesim.models.reeves import ReevesSimulation, emission_count
from particlesim.scene import SceneError, scene_from_text
from particlesim.simulation import make_simulation

PREC = "float64"

BASE = """
[scene]
model = "reeves"
dt = 0.01
seed = 7
precision = "float64"
gravity = [0.0, -9.81, 0.0]
[box]
lo = [-5.0, -5.0, -5.0]
hi = [5.0, 5.0, 5.0]
boundary = "open"
[attributes]
use = ["color", "alpha", "size", "shape"]
capacity = 64
"""


def make(text, backend="cpu", extra=""):
    return make_simulation(scene_from_text(BASE + extra + text, "<test>"), backend=backend, precision=PREC)


def by_id(sim, names=("pos", "vel", "age", "lifetime", "color", "alpha", "size", "shape", "group")):
    h = sim.state.to_host(("id",) + tuple(names))
    return h, {int(i): k for k, i in enumerate(h["id"])}


# -- emission -----------------------------------------------------------------------------

def test_emission_count_mean_and_variance():
    """N = floor(mean + variance (2u - 1) + u'): E[N] = mean, Var[N] = variance^2 / 3 + 1/6."""
    mean, var, steps = 40.0, 12.0, 20000
    c = np.array([emission_count(11, 2, s, mean, var) for s in range(steps)], float)
    want_var = var ** 2 / 3 + 1 / 6
    # 4 standard errors (the variance of a sample variance ~ 2 sigma^4 / n for this flat law)
    assert abs(c.mean() - mean) < 4 * np.sqrt(want_var / steps)
    assert abs(c.var() - want_var) < 4 * want_var * np.sqrt(2 / steps)
    assert c.min() >= mean - var and c.max() <= mean + var + 1


EMIT = """
[[emitters]]
name = "a"
shape = "sphere"
radius = 0.5
rate_mean = 30.0
rate_variance = 10.0
lifetime_mean = 0.2
lifetime_spread = 0.1
speed_mean = 1.0
color_mean = [0.5, 0.5, 0.5]
color_spread = 0.2
[[emitters]]
name = "b"
shape = "box"
extent = [1.0, 0.5, 0.2]
rate_mean = 5.0
rate_variance = 5.0
lifetime_mean = 0.5
alpha_mean = 0.5
alpha_spread = 0.5
size_mean = 0.1
size_spread = 0.05
size_dist = "normal"
particle_shape = "streak"
"""


def test_births_per_step_follow_the_counts_and_lifetime_death_is_exact():
    sim = make(EMIT)
    seen = set()
    dt = np.float64(sim.dt)
    for s in range(40):
        h0, idx0 = by_id(sim)
        next0 = sim.next_id
        sim.step(1)
        want = sum(emission_count(7, e, s, *sim._rate(em, s * sim.dt)) for e, em in enumerate(sim.emitters))
        assert sim.last["births"] == want
        h1, idx1 = by_id(sim)
        # every old particle lives on iff age + dt < lifetime, and keeps its attributes
        survive = {int(i) for k, i in enumerate(h0["id"]) if h0["age"][k] + dt < h0["lifetime"][k]}
        old_now = {i for i in idx1 if i < next0}
        assert old_now == survive
        for i in old_now:
            a, b = idx0[i], idx1[i]
            for name in ("lifetime", "size", "shape", "group"):
                assert h1[name][b] == h0[name][a]
            np.testing.assert_array_equal(h1["color"][b], h0["color"][a])
            assert h1["age"][b] == h0["age"][a] + dt
        # ids: unique, never reused, new ones are next0 .. next_id-1
        ids = h1["id"]
        assert len(np.unique(ids)) == len(ids)
        new = set(int(i) for i in ids if i >= next0)
        assert new == set(range(next0, sim.next_id))
        assert not (new & seen)
        seen |= set(int(i) for i in ids)
        # attribute bounds
        assert np.all((h1["alpha"] >= 0) & (h1["alpha"] <= 1)) and np.all(h1["size"] >= 0)
        assert np.all((h1["color"] >= 0) & (h1["color"] <= 1))
    assert sim.state.capacity > 64  # grew from the initial 64


def test_emitted_particles_lie_in_their_shape():
    sim = make(EMIT.replace("lifetime_mean = 0.2", "lifetime_mean = 5.0")
               + '[death]\nlifetime = true\n', extra="")
    sim.step(1)
    h, _ = by_id(sim)
    g = h["group"]
    p0 = h["pos"] - h["vel"] * sim.dt  # undo the one drift step
    r = np.linalg.norm(p0[g == 0], axis=1)
    assert r.max() <= 0.5 + 1e-9
    b = np.abs(p0[g == 1])
    assert np.all(b <= np.array([0.5, 0.25, 0.1]) + 1e-9)
    assert np.all(h["shape"][g == 1] == 2)


# -- the other death criteria ---------------------------------------------------------------

def _pulse(extra_emitter=""):
    return f"""
[[emitters]]
name = "p"
shape = "sphere"
radius = 1.0
rate_mean = 200.0
stop = 0.005
speed_mean = 3.0
speed_spread = 3.0
direction = "normal"
lifetime_mean = 100.0
color_mean = [0.5, 0.5, 0.5]
color_spread = 0.5
alpha_mean = 0.5
alpha_spread = 0.5
{extra_emitter}
"""


@pytest.mark.parametrize("death,extra,predict", [
    ("ground = 'die'\nground_point = [0.0, -0.5, 0.0]\nground_normal = [0.0, 1.0, 0.0]", "",
     lambda h, dt: h["pos1"][:, 1] + 0.5 >= 0),
    ("region_lo = [-1.0, -1.0, -1.0]\nregion_hi = [1.0, 1.0, 1.0]", "",
     lambda h, dt: ~np.any(((h["pos1"] > 1) & (h["vel1"] > 0)) | ((h["pos1"] < -1) & (h["vel1"] < 0)), axis=1)),
    ("alpha_below = 0.3", "alpha_rate = -1.0",
     lambda h, dt: np.clip(h["alpha"] - dt, 0, 1) > 0.3),
    ("alpha_below = 0.0", "alpha_rate = -1.0",
     lambda h, dt: np.clip(h["alpha"] - dt, 0, 1) > 0.0),
    ("brightness_below = 0.4", "color_rate = [-0.5, -0.5, -0.5]",
     lambda h, dt: (np.clip(h["color"] - 0.5 * dt, 0, 1) @ [0.2126, 0.7152, 0.0722]) >= 0.4),
])
def test_death_criterion_removes_exactly_its_particles(death, extra, predict):
    sim = make(_pulse(extra) + "[death]\nlifetime = false\n" + death)
    g = np.array([0.0, -9.81, 0.0])
    dt = sim.dt
    sim.step(1)
    died_total = 0
    for _ in range(30):
        h, _ = by_id(sim)
        vel1 = h["vel"] + g * dt
        h["vel1"], h["pos1"] = vel1, h["pos"] + vel1 * dt
        alive = predict(h, dt)
        sim.step(1)
        assert sim.last["births"] == 0
        h2, _ = by_id(sim)
        np.testing.assert_array_equal(h2["id"], h["id"][alive])  # stable order, exactly these
        died_total += int((~alive).sum())
    assert died_total > 0


def test_ground_bounce_keeps_particles_above_the_plane():
    sim = make(_pulse() + "[death]\nground = 'bounce'\nrestitution = 0.5\nground_point = [0.0, -1.5, 0.0]")
    n0 = None
    for _ in range(60):
        sim.step(1)
        n0 = n0 or sim.n
        h, _ = by_id(sim)
        assert np.all(h["pos"][:, 1] >= -1.5 - 1e-12)
    assert sim.n == n0  # nobody died


# -- division -----------------------------------------------------------------------------

FIREWORK = """
[[emitters]]
name = "shell"
rate_mean = 1.0
stop = 0.03
speed_mean = 5.0
lifetime_mean = 0.1
lifetime_spread = 0.05
color_mean = [0.2, 0.9, 0.3]
[[emitters]]
name = "spark"
shape = "sphere"
surface = true
radius = 0.1
direction = "normal"
speed_mean = 2.0
lifetime_mean = 0.2
color_spread = 0.05
inherit_color = true
inherit_velocity = 1.0
[[division]]
parent = "shell"
children = "spark"
count_mean = 20.0
count_variance = 8.0
"""


def test_division_spawns_the_drawn_children_at_the_parent():
    sim = make(FIREWORK)
    dt = sim.dt
    total_children = 0
    for _ in range(30):
        h, idx = by_id(sim)
        sim.step(1)
        h1, idx1 = by_id(sim)
        dying = [k for k in range(len(h["id"])) if h["group"][k] == 0 and h["age"][k] + dt >= h["lifetime"][k]]
        want = 0
        for k in dying:
            pid = np.array([h["id"][k]])
            pb = E.RV_PURPOSE_STRIDE + E.RV_PR_NCHILD
            x = 20 + 8 * (2 * rng.uniform(7, pid, pb, 0, 0)[0] - 1) + rng.uniform(7, pid, pb, 0, 1)[0]
            want += int(np.floor(x))
        assert sim.last["children"] == want
        total_children += want
        # new children: ids not alive before the step (child ids derive from the parent's id)
        kids = [j for j, i in enumerate(h1["id"]) if int(i) not in idx and h1["group"][j] == 1]
        assert len(kids) == want
        # each child starts on the sparks' sphere around where its parent ended
        for k in dying:
            v1 = h["vel"][k] + np.array([0, -9.81, 0]) * dt
            p1 = h["pos"][k] + v1 * dt
            near = [j for j in kids if abs(np.linalg.norm(h1["pos"][j] - p1) - 0.1) < 1e-9]
            assert len(near) >= 1
            assert all(np.allclose(h1["color"][j], h["color"][k], atol=0.05 + 1e-9) for j in near)
        assert len(np.unique(h1["id"])) == len(h1["id"])
    assert total_children > 0


# -- determinism: CPU vs CUDA, thread counts -----------------------------------------------

def _run(backend, steps, text):
    sim = make(text, backend=backend)
    sim.step(steps)
    return sim.state.to_host(("id", "pos", "vel", "age", "lifetime", "color", "alpha", "size", "group"))


SMALL = FIREWORK.replace("rate_mean = 1.0", "rate_mean = 2.0").replace("count_mean = 20.0", "count_mean = 6.0")


def test_cpu_and_cuda_give_identical_particles(backend):
    if backend == "cpu":
        pytest.skip("compares cpu against cuda")
    a = _run("cpu", 14, SMALL)
    b = _run("cuda", 14, SMALL)
    assert len(a["id"]) > 10
    np.testing.assert_array_equal(a["id"], b["id"])
    np.testing.assert_array_equal(a["group"], b["group"])
    for k in ("pos", "vel", "age", "lifetime", "color", "alpha", "size"):
        np.testing.assert_allclose(a[k], b[k], rtol=1e-12, atol=1e-12, err_msg=k)


THREADS_TEXT = EMIT.replace("rate_mean = 30.0", "rate_mean = 300.0") + FIREWORK.replace('"shell"', '"shell2"') \
    .replace('"spark"', '"spark2"')


def _threads_case():
    return _run("cpu", 25, THREADS_TEXT)


def test_one_and_two_threads_give_identical_particles(tmp_path):
    """1 and 2 threads of parallel launchers, and this process's launchers: the same particles."""
    from devices import in_threads
    runs = in_threads(tmp_path, "test_reeves", "_threads_case")
    here = _threads_case()
    assert len(here["id"]) > 1000
    for k in here:
        np.testing.assert_array_equal(runs[1][k], runs[2][k], err_msg=k)
        np.testing.assert_array_equal(runs[1][k], here[k], err_msg=k)


# -- dynamics --------------------------------------------------------------------------------

def test_ramps_rates_and_distance_colour():
    sc = scene_from_text(BASE.replace("gravity = [0.0, -9.81, 0.0]", "gravity = [0.0, 0.0, 0.0]") + """
[[emitters]]
name = "r"
rate_mean = 10.0
stop = 0.005
speed_mean = 0.0
lifetime_mean = 1.0
alpha_ramp = [[0.0, 1.0], [0.5, 0.2], [1.0, 0.0]]
size_rate = 0.5
size_mean = 0.1
color_ramp = [[0.0, 1.0, 1.0, 1.0], [1.0, 0.0, 0.5, 1.0]]
[[emitters]]
name = "d"
rate_mean = 10.0
stop = 0.005
speed_mean = 2.0
direction = [1.0, 0.0, 0.0]
lifetime_mean = 1.0
distance_center = [0.0, 0.0, 0.0]
distance_radius = 1.0
color_near = [1.0, 1.0, 1.0]
color_far = [0.0, 0.0, 0.0]
[death]
lifetime = false
""", "<test>")
    sim = ReevesSimulation(sc, precision=PREC)
    sim.step(25)
    h, _ = by_id(sim)
    r, d = h["group"] == 0, h["group"] == 1
    a = 25 * sim.dt  # normalised age (lifetime 1)
    np.testing.assert_allclose(h["alpha"][r], 1.0 - 1.6 * a, atol=1e-9)
    np.testing.assert_allclose(h["size"][r], 0.1 + 0.5 * a, atol=1e-9)
    np.testing.assert_allclose(h["color"][r], np.tile([1 - a, 1 - 0.5 * a, 1.0], (r.sum(), 1)), atol=1e-9)
    dist = np.linalg.norm(h["pos"][d], axis=1)
    np.testing.assert_allclose(h["color"][d], np.repeat((1 - np.minimum(dist, 1))[:, None], 3, 1), atol=1e-9)


def test_forces_match_their_formulas():
    sc = scene_from_text(BASE.replace("gravity = [0.0, -9.81, 0.0]", "gravity = [0.0, 0.0, 0.0]") + """
[[emitters]]
rate_mean = 20.0
stop = 0.005
shape = "box"
extent = [2.0, 2.0, 2.0]
speed_mean = 1.0
lifetime_mean = 9.0
[[forces]]
type = "wind"
velocity = [1.0, 0.0, 0.0]
coefficient = 0.5
[[forces]]
type = "repeller"
center = [0.0, 0.0, 0.0]
strength = 2.0
softening = 0.3
[[forces]]
type = "vortex"
center = [0.0, 0.0, 0.0]
axis = [0.0, 0.0, 1.0]
strength = 1.5
core = 0.2
""", "<test>")
    sim = ReevesSimulation(sc, precision=PREC)
    sim.step(1)
    h0, _ = by_id(sim)
    sim.step(1)
    h1, _ = by_id(sim)
    x, v = h0["pos"], h0["vel"]
    a = 0.5 * (np.array([1.0, 0, 0]) - v)
    d = -x
    r2 = (d * d).sum(1) + 0.09
    a += -2.0 * d / (r2 * np.sqrt(r2))[:, None]
    perp = x * [1, 1, 0]
    a += 1.5 * np.cross([0, 0, 1.0], x) / ((perp * perp).sum(1) + 0.04)[:, None]
    np.testing.assert_allclose(h1["vel"], v + a * sim.dt, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(h1["pos"], x + (v + a * sim.dt) * sim.dt, rtol=1e-10, atol=1e-12)


# -- model composition, scenes and errors ------------------------------------------------------

def test_only_the_used_attributes_are_allocated_and_no_grid():
    sim = make(_pulse().replace("color_mean = [0.5, 0.5, 0.5]\ncolor_spread = 0.5\n", "")
               .replace("alpha_mean = 0.5\nalpha_spread = 0.5\n", ""), extra="")
    assert sim.grid is None and not sim.collisions
    sc = scene_from_text(BASE.replace('use = ["color", "alpha", "size", "shape"]', 'use = ["alpha"]')
                         + _pulse(), "<test>")
    sim = ReevesSimulation(sc, precision=PREC)
    assert set(sim.state.names) == {"pos", "vel", "id", "age", "lifetime", "group", "alpha"}
    sim.step(3)
    assert sim.n > 0


@pytest.mark.parametrize("name", ["fountain", "fireworks", "explosion", "fire"])
def test_builtin_scenes_run(name):
    sim = make_simulation(name, precision=PREC)
    assert isinstance(sim, ReevesSimulation)
    sim.step(30)
    assert sim.n > 0 or name == "fireworks"
    sim.check_finite()


@pytest.mark.parametrize("text,where", [
    ("[[emitters]]\nrate_meen = 1.0\n", "[emitters #0] rate_meen: unknown key (did you mean 'rate_mean'?)"),
    ("[[emitters]]\nname='a'\n[[emitters]]\nshape = 'cube'\n", "[emitters #1] shape: must be one of"),
    ("[[emitters]]\nname='a'\n[[division]]\nparent='a'\nchildren='b'\n", "[division #0] children: no emitter"),
    ("[[emitters]]\nshape='line'\n", "[emitters #0] end: is required"),
    ("[[emitters]]\nkeyframes=[{time=1.0, shape='box'}]\n", "[emitters #0 keyframes #0] shape: cannot be"),
    ("[[emitters]]\n[[forces]]\ntype='vortex'\n", "[forces #0] strength: is required"),
    ("[emitters]\nname='a'\n", "[emitters]: must be an array of tables"),
    ("", "[emitters]: a reeves scene needs at least one"),
])
def test_scene_errors_name_file_section_index_and_key(text, where):
    with pytest.raises(SceneError) as e:
        scene_from_text(BASE + text, "t.toml")
    assert str(e.value).startswith("t.toml: ") and where in str(e.value)


def test_keyframes_interpolate_emitter_parameters():
    sim = make("""
[[emitters]]
rate_mean = 0.0
keyframes = [{time = 0.0, rate_mean = 0.0, center = [0.0, 0.0, 0.0]}, {time = 1.0, rate_mean = 100.0, center = [2.0, 0.0, 0.0]}]
""")
    ep, _, rates = sim._emitter_rows(0.25)
    assert rates[0] == (25.0, 0.0)
    np.testing.assert_allclose(ep[0, E.RV_EP_CX:E.RV_EP_CX + 3], [0.5, 0, 0])
    assert sim._emitter_rows(3.0)[2][0] == (100.0, 0.0)


# -- output --------------------------------------------------------------------------------

def test_trajectory_with_varying_count_reads_back_and_in_mdanalysis(tmp_path):
    from particlesim.io import Trajectory
    sim = make(EMIT)
    path = tmp_path / "reeves.h5"
    counts, states = [], []
    with sim.open_writer(path) as w:
        for _ in range(5):
            sim.step(4)
            sim.write_frame(w)
            counts.append(sim.n)
            states.append(sim.frame_fields())
    assert len(set(counts)) > 1
    with Trajectory(path) as traj:
        assert traj.n_frames == 5
        for k in range(5):
            f = traj.frame(k, ("position", "id", "color", "alpha", "size", "shape", "age"))
            np.testing.assert_array_equal(f["id"], states[k]["id"])
            np.testing.assert_array_equal(f["color"], states[k]["color"])
            np.testing.assert_array_equal(f["alpha"], states[k]["alpha"])
            np.testing.assert_array_equal(f["shape"], states[k]["shape"])
            assert f["color"].shape == (counts[k], 3)
    mda = pytest.importorskip("MDAnalysis")
    import h5py
    with h5py.File(path, "r") as f:
        ncap = f["particles/all/position/value"].shape[1]
    u = mda.Universe.empty(ncap, trajectory=True)
    u.load_new(str(path), format="H5MD", convert_units=False)
    assert len(u.trajectory) == 5
    for ts in u.trajectory:
        k = ts.frame
        n = counts[k]
        np.testing.assert_allclose(ts.positions[:n], states[k]["pos"].astype(np.float32))
        assert np.isnan(ts.positions[n:]).all()
        assert ts.data["particle_count"] == n
