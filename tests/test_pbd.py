"""Position-based dynamics (issue 16, cloth and ropes): one projection satisfies a distance
constraint; the XPBD sag of a hanging rope does not depend on dt or the iteration count; a
rope pinned at both ends settles to the catenary; bonds found by id survive a permutation of
the state; CPU = CUDA; no cloth particle passes through the sphere; bad scenes are refused."""
import math

import numpy as np
import pytest

import particlesim as ps
from particlesim.engine import SimulationError
from particlesim.models.pbd import topology
from particlesim.scene import SceneError, validate

G = 9.81


def rope_scene(count=12, start=(0.0, 0.0, 0.0), end=(0.0, -1.0, 0.0), dt=2e-3, iterations=20, pins=None,
               compliance=0.0, damping=0.0, gravity=(0.0, -G, 0.0), length=None, precision="float64", **pbd):
    p = {"body": "rope", "count": count, "start": list(start), "end": list(end), "iterations": iterations,
         "compliance": compliance, "particle_mass": 0.01, "self_collision": False, **pbd}
    if pins is not None:
        p["pins"] = pins
    if length is not None:
        p["length"] = length
    return validate({"scene": {"model": "pbd", "dt": dt, "precision": precision, "gravity": list(gravity),
                               "global_damping": damping},
                     "box": {"lo": [-2.0, -2.0, -1.0], "hi": [2.0, 1.0, 1.0]},
                     "pbd": p}, "<pbd test>")


def cloth_scene(nu=8, dt=4e-3, iterations=10, precision="float64", **pbd):
    p = {"body": "cloth", "origin": [-0.35, 0.15, -0.35], "u": [0.7, 0.0, 0.0], "v": [0.0, 0.0, 0.7], "nu": nu,
         "nv": nu, "pins": [0, nu - 1], "particle_mass": 0.002, "compliance": 1e-6, "bend_compliance": 0.05,
         "iterations": iterations, "self_collision": True, "spheres": [[0.0, -0.2, 0.05, 0.2]], "friction": 0.5,
         **pbd}
    return validate({"scene": {"model": "pbd", "dt": dt, "precision": precision, "gravity": [0.0, -G, 0.0],
                               "global_damping": 0.5},
                     "box": {"lo": [-1.0, -1.2, -1.0], "hi": [1.0, 0.5, 1.0], "wall_restitution": 0.0},
                     "pbd": p}, "<pbd cloth test>")


# -- one projection ----------------------------------------------------------------------------

@pytest.mark.parametrize("pins", [[], [0]])
def test_one_projection_satisfies_a_distance_constraint(pins):
    # two particles 0.3 apart, rest length 0.5: one Jacobi iteration (omega 1) puts them at 0.5,
    # each moving by its mass share (a pinned end not at all)
    sc = rope_scene(count=2, start=(0.0, 0.0, 0.0), end=(0.3, 0.0, 0.0), length=0.5, iterations=1, pins=pins,
                    omega=1.0, gravity=(0.0, 0.0, 0.0))
    sim = ps.Simulation(sc)
    sim.step(1)
    h = sim.host_state(("pos", "vel"))
    d = np.linalg.norm(h["pos"][1] - h["pos"][0])
    assert d == pytest.approx(0.5, abs=1e-14)
    if pins:
        assert np.array_equal(h["pos"][0], [0.0, 0.0, 0.0])
        assert h["pos"][1][0] == pytest.approx(0.5, abs=1e-14)
    else:
        assert h["pos"][:, 0] == pytest.approx([-0.1, 0.4], abs=1e-14)
    # v = (p - x) / dt
    assert h["vel"][1][0] == pytest.approx((h["pos"][1][0] - 0.3) / sc["scene"]["dt"], rel=1e-12)
    assert np.abs(sim.strain()).max() < 1e-13


# -- XPBD: the static sag does not depend on dt or the iteration count -----------------------------

N_SAG, ALPHA = 12, 2e-3


def _settled_stretch(dt, iterations, seconds=1.2):
    """The elongation of a vertical rope pinned at its top, after ``seconds`` of damped motion."""
    sim = ps.Simulation(rope_scene(N_SAG, dt=dt, iterations=iterations, pins=[0], compliance=ALPHA,
                                   damping=8.0))
    sim.step(int(round(seconds / dt)))
    y = sim.host_state(("pos",))["pos"][:, 1]
    return -y[-1] - 1.0


def test_xpbd_sag_independent_of_dt_and_iterations():
    # the link k from the top carries the N - 1 - k particles below it: elongation
    # alpha m g N (N - 1) / 2 in all
    exact = ALPHA * 0.01 * G * N_SAG * (N_SAG - 1) / 2
    runs = {(dt, it): _settled_stretch(dt, it) for dt, it in [(2e-3, 10), (2e-3, 40), (4e-3, 20), (1e-3, 20)]}
    s = np.array(list(runs.values()))
    assert s.max() / s.min() - 1 < 0.01, runs
    assert s == pytest.approx(exact, rel=0.01), runs


# -- the catenary ---------------------------------------------------------------------------------

def catenary_parameter(span, length):
    """a of y = a cosh(x / a): 2 a sinh(span / (2 a)) = length (bisection on log a)."""
    lo, hi = math.log(1e-3 * span), math.log(1e3 * span)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        a = math.exp(mid)
        if 2 * a * math.sinh(span / (2 * a)) > length:
            lo = mid
        else:
            hi = mid
    return math.exp(0.5 * (lo + hi))


def test_rope_pinned_at_both_ends_settles_to_the_catenary():
    span, length = 1.0, 1.25
    sc = rope_scene(21, start=(-0.5, 0.0, 0.0), end=(0.5, 0.0, 0.0), length=length, dt=4e-3, iterations=30,
                    damping=4.0)
    sim = ps.Simulation(sc)
    sim.step(500)
    p = sim.host_state(("pos",))["pos"]
    a = catenary_parameter(span, length)
    y = a * np.cosh(p[:, 0] / a) - a * np.cosh(span / (2 * a))
    assert np.abs(p[:, 1] - y).max() < 0.02 * span
    assert np.abs(p[:, 2]).max() == 0.0
    assert np.abs(sim.strain()).max() < 0.01  # nearly inextensible (alpha = 0)


# -- bonds by id: the topology survives a permutation ---------------------------------------------

def test_bonds_survive_a_permutation_of_the_state():
    sc = cloth_scene(nu=6)
    a, b = ps.Simulation(sc), ps.Simulation(sc)
    a.step(20)
    b.step(20)
    # shuffle b's particles (as compaction and migration do): each bond is found again by id
    perm = np.random.default_rng(4).permutation(b.state.n).astype(np.int64)
    b.state.permute(perm, b.state.n)
    assert not np.array_equal(b.state.to_host(("id",))["id"], np.arange(b.state.n))
    a.step(30)
    b.step(30)
    ha, hb = a.host_state(("pos", "vel", "id")), b.host_state(("pos", "vel", "id"))
    order = np.argsort(hb["id"])
    assert np.allclose(hb["pos"][order], ha["pos"], rtol=0, atol=1e-9)
    assert np.allclose(hb["vel"][order], ha["vel"], rtol=0, atol=1e-7)


def test_a_bond_longer_than_the_halo_stops_the_run():
    sc = rope_scene(4, end=(0.0, -0.3, 0.0), pins=[0], compliance=10.0, dt=0.02, iterations=1, halo=0.15)
    sim = ps.Simulation(sc)
    with pytest.raises(SimulationError, match=r"particle id \d+ has a bond longer than the halo width"):
        sim.step(200)


# -- CPU = CUDA ----------------------------------------------------------------------------------------

def test_cpu_equals_cuda(backend):
    sc = cloth_scene(nu=4, iterations=3)
    ref = ps.Simulation(sc, backend="cpu")
    sim = ps.Simulation(sc, backend=backend)
    for s in (ref, sim):
        s.step(4)
    h, r = sim.host_state(("pos", "vel", "id")), ref.host_state(("pos", "vel", "id"))
    assert np.array_equal(h["id"], r["id"])
    assert np.allclose(h["pos"], r["pos"], rtol=0, atol=1e-12)
    assert np.allclose(h["vel"], r["vel"], rtol=0, atol=1e-9)


# -- the cloth and the sphere ------------------------------------------------------------------------

def test_no_cloth_particle_passes_through_the_sphere():
    sc = cloth_scene(nu=10)
    sim = ps.Simulation(sc)
    cx, cy, cz, R = sc["pbd"]["spheres"][0]
    r = sim.radius
    worst = math.inf
    for _ in range(15):
        sim.step(10)
        worst = min(worst, sim.sphere_clearance())
        h = sim.host_state(("pos",))["pos"]
        # the sheet starts above the ball: a particle below its centre and within its
        # silhouette went through it
        inside = np.hypot(h[:, 0] - cx, h[:, 2] - cz) < 0.5 * R
        assert not np.any(h[inside, 1] < cy), "a cloth particle passed through the sphere"
    assert worst >= -1e-12
    # and the cloth does rest on it
    assert sim.sphere_clearance() < 1e-6
    assert np.abs(sim.strain()).max() < 0.5


# -- the built-in scenes and bad input -----------------------------------------------------------------

@pytest.mark.parametrize("name", ["cloth", "rope"])
def test_builtin_scenes_run(name):
    sc = ps.load_scene(name, ["scene.precision=\"float64\""])
    sim = ps.Simulation(sc)
    sim.step(3)
    obs = sim.observables()
    assert obs["particle_count"] == topology.body_count(sc["pbd"])
    assert np.isfinite(obs["kinetic_energy"]) and obs["kinetic_energy"] > 0


@pytest.mark.parametrize("pbd,box,msg", [
    ({}, {}, r"<bad>: \[pbd\] body: is required"),
    ({"body": "rope", "count": 5, "end": [0.0, -1.0, 0.0]}, {}, r"\[pbd\] start: is required for a rope"),
    ({"body": "cloth", "origin": [0.0, 0.0, 0.0], "u": [1.0, 0.0, 0.0], "v": [2.0, 0.0, 0.0], "nu": 3, "nv": 3},
     {}, r"\[pbd\] v: is parallel to u"),
    ({"body": "rope", "count": 5, "start": [0.0, 0.0, 0.0], "end": [0.0, -1.0, 0.0], "halo": 0.2}, {},
     r"\[pbd\] halo: 0.2 is not longer than the longest bond \(0.25\): bonds must be shorter than the halo width"),
    ({"body": "rope", "count": 5, "start": [0.0, 0.0, 0.0], "end": [0.0, -1.0, 0.0], "pins": [7]}, {},
     r"\[pbd\] pins: index 7 is outside the body's 5 particles"),
    ({"body": "rope", "count": 5, "start": [0.0, 0.0, 0.0], "end": [0.0, -1.0, 0.0]}, {"boundary": "periodic"},
     r"\[box\] boundary: periodic axes are not supported"),
    ({"body": "rope", "count": 5, "start": [0.0, 0.0, 0.0], "end": [0.0, -3.0, 0.0]}, {},
     r"\[pbd\] start: particle 3 at .* lies outside the box"),
    ({"body": "rope", "count": 5, "start": [0.0, 0.0, 0.0], "end": [0.0, -1.0, 0.0], "omega": 2.0}, {},
     r"\[pbd\] omega: must be below 2"),
    ({"body": "rope", "count": 5, "start": [0.0, 0.0, 0.0], "end": [0.0, -1.0, 0.0], "spheres": [[0, 0, 0, -1]]},
     {}, r"\[pbd\] spheres: entry 0: the radius must be > 0"),
])
def test_bad_scenes_are_refused(pbd, box, msg):
    raw = {"scene": {"model": "pbd"}, "box": {"lo": [-2.0, -2.0, -2.0], "hi": [2.0, 2.0, 2.0], **box}, "pbd": pbd}
    with pytest.raises(SceneError, match=msg) as e:
        validate(raw, "<bad>")
    assert "\n" not in str(e.value)
