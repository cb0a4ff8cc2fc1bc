"""Live-tunable parameters: a value set between steps acts as a fresh run with that value would.

Each check: run A a few steps, checkpoint it, set the tunable, step on; run B is built fresh
from the scene holding the new value, takes A's checkpointed state and steps as far. Their
states agree to round-off, and differ from a run that kept the old value.
"""
import math

import numpy as np
import pytest

from particlesim import checkpoint, make_simulation
from particlesim.scene import scene_from_text, validate

# the DEM gas starts with spheres inside the collider on purpose (contacts from the first step)
pytestmark = pytest.mark.filterwarnings("ignore:.*overlap the \\[collider\\]")


def fresh_from(path, scene):
    """A run built from ``scene`` holding the state of the checkpoint at ``path``."""
    c = checkpoint.read(path)
    sim = make_simulation(scene, precision=c["precision"])
    sim.state.set(c["n"], **{k: c["state"][k] for k in sim.state.persistent_names})
    sim.step_count, sim.time = c["step"], c["time"]
    sim.restore_extra(c["extra"])
    return sim


def states(sim, names):
    h = sim.state.to_host(("id",) + tuple(names))
    order = np.argsort(h["id"])
    return np.concatenate([h[k][order].reshape(len(order), -1) for k in names], axis=1)


def check_tunable(tmp_path, scene, name, value, changed_scene, names=("pos", "vel"), steps=(4, 4), prepare=None):
    a = make_simulation(scene)
    if prepare is not None:
        prepare(a)
    a.step(steps[0])
    path = tmp_path / f"{name}.h5"
    a.save_checkpoint(path)
    before = a.tunables()[name]["value"]
    a.set_tunable(name, value)
    assert a.tunables()[name]["value"] == pytest.approx(value, rel=1e-15)
    a.step(steps[1])
    b = fresh_from(path, changed_scene)
    assert b.tunables()[name]["value"] == pytest.approx(value, rel=1e-15)
    b.step(steps[1])
    kept = fresh_from(path, scene)
    assert kept.tunables()[name]["value"] == pytest.approx(before, rel=1e-15)
    kept.step(steps[1])
    sa, sb, sk = states(a, names), states(b, names), states(kept, names)
    scale = np.abs(sb).max()
    assert sa.shape == sb.shape and np.abs(sa - sb).max() <= 1e-12 * scale, name
    assert sa.shape != sk.shape or np.abs(sa - sk).max() > 1e-9 * scale, f"{name} changed nothing"


# -- DEM -----------------------------------------------------------------------------------------

def dem_raw(**collisions):
    return {
        "scene": {"dt": 2e-3, "precision": "float64", "integrator": "velocity-verlet", "seed": 4,
                  "max_dt_fraction": 1.0, "gravity": [0.0, 0.0, -3.0], "global_damping": 0.1},
        "box": {"lo": [0, 0, 0], "hi": [1, 1, 1], "boundary": "periodic"},
        "particles": {"count": 600, "init": "random", "radius": 0.04, "mass": 1.0},
        "collisions": {"stiffness": 500.0, "shear": 0.3, "attraction": 0.1, "skin": 0.0, **collisions},
        "collider": {"center": [0.5, 0.5, 0.5], "radius": 0.15},
    }


def with_keys(raw, changes):
    out = {s: dict(v) for s, v in raw.items()}
    for (s, k), v in changes.items():
        out[s][k] = v
    return validate(out, "<tuned>")


@pytest.mark.parametrize("collisions, cases", [
    ({"damping": 0.5}, [("stiffness", 800.0, {("collisions", "stiffness"): 800.0}),
                        ("damping", 2.0, {("collisions", "damping"): 2.0}),
                        ("shear", 1.0, {("collisions", "shear"): 1.0}),
                        ("attraction", 5.0, {("collisions", "attraction"): 5.0}),
                        ("collider_radius", 0.2, {("collider", "radius"): 0.2}),
                        ("gravity", 6.0, {("scene", "gravity"): [0.0, 0.0, -6.0]}),
                        ("global_damping", 2.0, {("scene", "global_damping"): 2.0})]),
    ({"restitution": 0.8}, [("restitution", 0.3, {("collisions", "restitution"): 0.3})]),
])
def test_dem_tunables_act_as_a_fresh_run(tmp_path, collisions, cases):
    raw = dem_raw(**collisions)
    scene = validate(raw, "<dem>")
    for name, value, changes in cases:
        check_tunable(tmp_path, scene, name, value, with_keys(raw, changes), steps=(4, 10), prepare=stir)


def stir(sim):
    """Random velocities (the start has none): relative motion, so that contacts form in a few
    steps and every contact term (dashpot, shear) acts."""
    v = np.random.default_rng(1).normal(0.0, 2.0, (sim.n, 3))
    sim.state.set(sim.n, **{**sim.state.to_host(sim.state.persistent_names), "vel": v})


def test_dem_tunables_rederive_the_contact_time_and_substeps():
    raw = dem_raw(damping=0.5)
    raw["scene"]["substeps"] = "auto"
    raw["scene"]["max_dt_fraction"] = 0.05
    sim = make_simulation(validate(raw, "<dem>"))
    n0, tc0 = sim.substeps, sim.contact_time
    sim.set_tunable("stiffness", 500.0 * 16)
    assert sim.contact_time == pytest.approx(tc0 / 4, rel=0.01)
    assert sim.substeps == math.ceil(sim.dt / (0.05 * sim.contact_time) - 1e-9) > n0
    # the tuned value travels with the scene, and so with its checkpoints
    assert "collisions.stiffness=8000.0" in sim.scene.overrides
    assert sim.scene["collisions"]["stiffness"] == 8000.0


def test_bad_names_and_values_raise():
    sim = make_simulation(validate(dem_raw(damping=0.5), "<dem>"))
    t = sim.tunables()
    assert set(t) == {"stiffness", "damping", "shear", "attraction", "collider_radius", "gravity", "global_damping"}
    for v in t.values():
        assert v["min"] <= v["value"] <= v["max"] and v["label"]
    with pytest.raises(KeyError, match="unknown tunable 'spring'.*stiffness"):
        sim.set_tunable("spring", 1.0)
    with pytest.raises(ValueError, match="outside"):
        sim.set_tunable("stiffness", t["stiffness"]["max"] * 2)
    with pytest.raises(ValueError, match="outside"):
        sim.set_tunable("damping", -1.0)
    with pytest.raises(ValueError, match="outside"):
        sim.set_tunable("gravity", math.nan)
    with pytest.raises(ValueError, match="expected a number"):
        sim.set_tunable("shear", "lots")
    assert sim.tunables() == t  # nothing was applied
    sim.set_tunable("stiffness", t["stiffness"]["max"])
    sim.set_tunable("gravity", 0.0)
    sim.set_tunable("gravity", 1.5)
    now = sim.tunables()
    assert now["stiffness"]["value"] == t["stiffness"]["max"]
    assert {k: (v["min"], v["max"]) for k, v in now.items()} == {k: (v["min"], v["max"]) for k, v in t.items()}
    assert np.allclose(sim.scene["scene"]["gravity"], [0.0, 0.0, -1.5])  # the direction survived 0


# -- boids ---------------------------------------------------------------------------------------

def test_boids_weights_act_as_a_fresh_run(tmp_path):
    import particlesim as ps
    ov = ["particles.count=24", "box.lo=[-4.0, -4.0, -3.0]", "box.hi=[4.0, 4.0, 3.0]",
          "boids.spheres=[[0.0, 0.0, 0.0, 1.0]]", "scene.precision='float64'", "boids.goal=[1.0, 2.0, 0.5]"]
    scene = ps.load_scene("flock", ov)
    names = ("pos", "vel", "heading")
    assert {"separation_weight", "alignment_weight", "cohesion_weight", "obstacle_weight",
            "goal_weight"} <= set(make_simulation(scene).tunables())
    for key, value in (("alignment_weight", 1.0), ("cohesion_weight", 2.5), ("goal_weight", 0.2)):
        check_tunable(tmp_path, scene, key, value, ps.load_scene("flock", ov + [f"boids.{key}={value}"]), names)


# -- Reeves --------------------------------------------------------------------------------------

REEVES = """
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
capacity = 64
[[emitters]]
name = "jet"
shape = "sphere"
radius = 0.5
rate_mean = {rate}
rate_variance = 2.0
lifetime_mean = 0.3
speed_mean = 1.0
"""


def test_reeves_emitter_rates_act_as_a_fresh_run(tmp_path):
    scene = scene_from_text(REEVES.format(rate=5.0), "<reeves>")
    sim = make_simulation(scene)
    assert sim.tunables()["jet.rate"]["value"] == 5.0
    check_tunable(tmp_path, scene, "jet.rate", 20.0, scene_from_text(REEVES.format(rate=20.0), "<reeves>"),
                  ("pos", "vel", "age"), steps=(3, 5))
    assert scene["emitters"][0]["rate_mean"] == 5.0  # the Scene keeps the file's value
    with pytest.raises(KeyError, match="jet.rate"):
        sim.set_tunable("jet.rates", 1.0)
