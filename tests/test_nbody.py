"""The brute-force n-body model: forces against a float64 direct sum, conservation, the
integrators' orders on the Kepler orbit, CPU against CUDA, initial conditions, scenes and
scene errors."""
import math

import numpy as np
import pytest

import particlesim as ps
from particlesim.scene import SceneError, load_scene, validate
from particlesim.simulation import make_simulation


def _scene(nbody, precision="float64", dt=0.01, **scene):
    return validate({"scene": {"model": "nbody", "dt": dt, "precision": precision, "seed": 3,
                               "check_every": 10 ** 6, **scene},
                     "box": {"lo": [-4.0] * 3, "hi": [4.0] * 3, "boundary": "open"}, "nbody": nbody},
                    "<nbody test>")


def direct_sum(pos, mass, eps2):
    """float64 acceleration (n, 3) and potential (n,) by NumPy, every pair."""
    x, m = pos.astype(np.float64), mass.astype(np.float64)
    d = x[None, :, :] - x[:, None, :]
    r2 = (d ** 2).sum(-1) + eps2
    np.fill_diagonal(r2, 1.0)
    inv = 1.0 / np.sqrt(r2)
    np.fill_diagonal(inv, 0.0)
    return (m[None, :, None] * d * inv[..., None] ** 3).sum(1), -(m[None, :] * inv).sum(1)


@pytest.mark.parametrize("precision,accumulate,tol", [("float32", "native", 1e-5), ("float32", "float64", 1e-5),
                                                      ("float64", "native", 1e-12)])
def test_field_equals_float64_direct_sum(backend, small_n, precision, accumulate, tol):
    """Every body's acceleration to ``tol`` relative (|a - a_ref| / |a_ref|, the worst body) and
    its potential to ``tol`` relative to the largest |phi|, against NumPy in float64 on the
    same (stored) positions, softening 0.05."""
    sim = make_simulation(_scene({"init": "plummer", "count": small_n, "softening": 0.05,
                                  "accumulate": accumulate}, precision), backend=backend)
    n = sim.state.n
    w = sim.be.to_host(sim.field("test"))[:, :n].astype(np.float64)
    h = sim.state.to_host(["pos", "nbody_mass", "nbody_acc"])
    a, phi = direct_sum(h["pos"], h["nbody_mass"], sim.eps2)
    rel = np.linalg.norm(w[:3].T - a, axis=1) / np.linalg.norm(a, axis=1)
    assert rel.max() < tol, rel.max()
    assert np.abs(w[3] - phi).max() < tol * np.abs(phi).max()
    # the stored acceleration of the first pass is the same field
    assert np.allclose(h["nbody_acc"], a, rtol=0, atol=tol * np.abs(a).max())
    # the potential energy by the same pass is the pair sum counted once
    pe = 0.5 * float(np.sum(h["nbody_mass"].astype(np.float64) * phi))
    assert sim.interaction_energy() == pytest.approx(pe, rel=tol)


def test_unsoftened_field_has_no_self_term():
    """eps = 0: the body itself adds nothing (the masked term of the r^2 floor) and the field is
    Newton's; a lone body feels no force."""
    sim = make_simulation(_scene({"init": "plummer", "count": 40, "softening": 0.0}))
    w = sim.be.to_host(sim.field("test"))[:, :40]
    h = sim.state.to_host(["pos", "nbody_mass"])
    a, phi = direct_sum(h["pos"], h["nbody_mass"], 0.0)
    assert np.all(np.isfinite(w))
    assert np.allclose(w[:3].T, a, rtol=1e-12, atol=0)
    assert np.allclose(w[3], phi, rtol=1e-12, atol=0)


@pytest.mark.parametrize("integrator", ["leapfrog", "yoshida4"])
def test_momentum_conserved_to_round_off(integrator):
    """A Plummer sphere from rest frame: total momentum stays at round-off of sum m |v|."""
    sim = make_simulation(_scene({"init": "plummer", "count": 200, "softening": 0.02, "integrator": integrator},
                                 dt=0.01))
    h = sim.host_state(("vel",))
    scale = float(np.abs(h["vel"]).sum(axis=1).mean())  # sum m |v| with m = 1/n
    p0 = np.abs(sim.momentum()).max()
    sim.step(40)
    p = np.abs(sim.momentum()).max()
    assert p0 < 1e-15 * scale * 10 and p < 1e-14 * scale, (p0, p, scale)
    obs = sim.observables()
    assert abs(obs["momentum_x"]) < 1e-14 * scale


def _kepler_error(integrator, steps_per_orbit, orbits=1):
    sim = make_simulation(_scene({"init": "kepler", "softening": 0.0, "integrator": integrator},
                                 dt=2 * math.pi / steps_per_orbit))
    e0 = sim.total_energy()
    worst = 0.0
    for _ in range(steps_per_orbit * orbits):
        sim.step(1)
        worst = max(worst, abs(sim.total_energy() - e0))
    return worst, e0, sim


@pytest.mark.parametrize("integrator,factor,spread", [("leapfrog", 4.0, 0.5), ("yoshida4", 16.0, 3.0)])
def test_kepler_energy_error_order(integrator, factor, spread):
    """e = 0.6, one orbit (period 2 pi): halving dt from T/200 to T/400 divides the largest
    energy error by 4 (second order) or 16 (fourth order)."""
    e1, e0, _ = _kepler_error(integrator, 200)
    e2, _, sim = _kepler_error(integrator, 400)
    assert e0 == pytest.approx(-0.125, rel=1e-14)
    assert abs(e1 / e2 - factor) < spread, (e1, e2, e1 / e2)
    # after one period the bodies are back where they started (to the scheme's phase error)
    q = sim.host_state(("pos",))["pos"]
    assert np.allclose(q[1] - q[0], [0.4, 0.0, 0.0], atol=0.05 if integrator == "leapfrog" else 1e-3)


def test_kepler_no_secular_energy_drift():
    """Leapfrog over 20 orbits at T/100: the energy error oscillates without growing (symplectic)."""
    sim = make_simulation(_scene({"init": "kepler", "softening": 0.0}, dt=2 * math.pi / 100))
    e0 = sim.total_energy()
    per_orbit = []
    for _ in range(20):
        worst = 0.0
        for _ in range(100):
            sim.step(1)
            worst = max(worst, abs(sim.total_energy() - e0))
        per_orbit.append(worst)
    assert max(per_orbit[-5:]) < 1.05 * max(per_orbit[:5]), per_orbit


def test_cpu_equals_cuda(backend):
    """10 leapfrog and 3 Yoshida steps of 24 bodies: the CUDA kernels (simulator) give the CPU's
    trajectory (float64, to 1e-12: only the summation order of the blocked pass differs)."""
    if backend == "cpu":
        pytest.skip("the comparison runs in the cuda case")
    for integ, steps in (("leapfrog", 10), ("yoshida4", 3)):
        sc = _scene({"init": "plummer", "count": 24, "softening": 0.05, "integrator": integ})
        a, b = make_simulation(sc, backend="cpu"), make_simulation(sc, backend="cuda")
        a.step(steps)
        b.step(steps)
        ha, hb = a.host_state(("pos", "vel", "id")), b.host_state(("pos", "vel", "id"))
        assert np.array_equal(ha["id"], hb["id"])
        assert np.allclose(ha["pos"], hb["pos"], rtol=0, atol=1e-12)
        assert np.allclose(ha["vel"], hb["vel"], rtol=0, atol=1e-12)
        assert a.total_energy() == pytest.approx(b.total_energy(), rel=1e-12)


def test_plummer_initial_conditions():
    """N-body units: total mass 1, the centre of mass at rest at the origin, E close to -1/4
    and 2K/|W| close to 1 (sampling noise at N = 2048), half-mass radius 0.769 (Plummer:
    1.305 a with a = 3 pi / 16); the same seed gives the same bodies."""
    from particlesim.models.nbody.initial import plummer
    pos, vel, mass, ids = plummer(2048, seed=11)
    assert mass.sum() == pytest.approx(1.0)
    assert np.abs(mass @ pos).max() < 1e-14 and np.abs(mass @ vel).max() < 1e-14
    _, phi = direct_sum(pos, mass, 0.0)
    w = 0.5 * float(mass @ phi)
    k = 0.5 * float(mass @ (vel ** 2).sum(1))
    assert k + w == pytest.approx(-0.25, abs=0.02)
    assert 2 * k / abs(w) == pytest.approx(1.0, abs=0.08)
    r = np.sort(np.linalg.norm(pos, axis=1))
    assert r[len(r) // 2] == pytest.approx(1.305 * 3 * math.pi / 16, rel=0.06)
    assert np.array_equal(plummer(2048, seed=11)[0], pos)
    assert not np.array_equal(plummer(2048, seed=12)[0], pos)


def test_uniform_sphere_and_galaxies():
    from particlesim.models.nbody.initial import galaxies, uniform_sphere
    pos, vel, mass, _ = uniform_sphere(3000, seed=2, radius=2.0)
    r = np.linalg.norm(pos, axis=1)
    # the centre-of-mass shift (about R / sqrt(N)) moves the edge a little
    assert 1.95 < r.max() < 2.05 and np.all(vel == 0)
    # uniform density: the mass within R/2 is 1/8
    assert np.mean(r < 1.0) == pytest.approx(0.125, abs=0.02)
    pos, vel, mass, ids = galaxies(1000, seed=4, separation=6.0, speed=0.5, impact=1.0)
    assert mass.sum() == pytest.approx(1.0) and len(np.unique(ids)) == 1000
    assert np.abs(mass @ pos).max() < 1e-14 and np.abs(mass @ vel).max() < 1e-14
    left = ids < 500
    c1, c2 = pos[left].mean(0), pos[~left].mean(0)
    assert c2 - c1 == pytest.approx([6.0, 1.0, 0.0], abs=0.15)
    assert vel[~left].mean(0)[0] - vel[left].mean(0)[0] == pytest.approx(-0.5, abs=0.05)


@pytest.mark.parametrize("name", ["plummer", "kepler", "collapse", "galaxies"])
def test_builtin_scenes_run(name, tmp_path):
    """Each scene runs a few steps (small N) and writes frames with its energy observables."""
    over = [] if name == "kepler" else ["nbody.count=64"]
    sc = load_scene(name, over + ["scene.steps=4", f"output.path='{tmp_path / 'x.h5'}'"])
    sim = ps.Simulation(sc)
    e0 = sim.total_energy()
    w = sim.open_writer(str(tmp_path / "x.h5"))
    sim.run(4, w, every=2)
    w.close()
    assert w.n_frames == 3
    e = sim.observables()["total_energy"]
    assert e < 0 and e == pytest.approx(e0, rel=0.05)


@pytest.mark.parametrize("raw,section,key,words", [
    ({"nbody": {"init": "kepler", "count": 3}}, "nbody", "count", "2 bodies"),
    ({"nbody": {"init": "kepler", "eccentricity": 1.2}}, "nbody", "eccentricity", "below 1"),
    ({"nbody": {"softening": -1.0}}, "nbody", "softening", ""),
    ({"nbody": {"integrator": "rk4"}}, "nbody", "integrator", ""),
    ({"nbody": {"init": "plumer"}}, "nbody", "init", ""),
    ({"nbody": {"sofening": 0.1}}, "nbody", "sofening", "softening"),
    ({"nbody": {}, "box": {"boundary": "reflect"}}, "box", "boundary", "open"),
    ({"nbody": {}, "scene": {"gravity": [0.0, -1.0, 0.0]}}, "scene", "gravity", "zero"),
])
def test_bad_scene_input(raw, section, key, words):
    full = {"scene": {"model": "nbody", **raw.get("scene", {})},
            "box": {"boundary": "open", **raw.get("box", {})}, "nbody": raw["nbody"]}
    with pytest.raises(SceneError) as e:
        validate(full, "bad.toml")
    msg = str(e.value)
    assert "bad.toml" in msg and section in msg and key in msg and words in msg, msg


def test_energy_check_stops_a_blow_up():
    """A far too large step through an unsoftened close encounter: the total energy leaves its
    bound value and the energy check stops the run (it compares magnitudes: E < 0 here)."""
    from particlesim.engine import EnergyBlowUp
    sim = make_simulation(_scene({"init": "kepler", "softening": 0.0, "eccentricity": 0.99}, dt=0.5,
                                 check_every=1, energy_growth_limit=2.0))
    with pytest.raises(EnergyBlowUp, match="total energy went from"):
        sim.step(200)


def test_checkpoint_resume_is_bitwise(tmp_path):
    """The stored acceleration is checkpointed: a resumed Yoshida run continues bit for bit."""
    from particlesim.engine import Engine
    sc = _scene({"init": "plummer", "count": 60, "integrator": "yoshida4"})
    a = make_simulation(sc)
    a.step(3)
    a.save_checkpoint(str(tmp_path / "nb.ck"))
    a.step(4)
    b = Engine.from_checkpoint(str(tmp_path / "nb.ck"))
    assert b.step_count == 3
    b.step(4)
    ha, hb = a.host_state(("pos", "vel", "id")), b.host_state(("pos", "vel", "id"))
    assert all(np.array_equal(ha[k], hb[k]) for k in ha)


def test_plummer_stays_in_virial_equilibrium():
    """1024 bodies (float32 state, float64 sums), eps = 0.02, dt = 0.01, 5 crossing times
    (2 sqrt(2) each): 2K/|W| within 0.05 of 1 at every crossing time and the energy kept to
    1e-3 relative. (The Lagrangian radii of 1024 bodies fluctuate by 5-10 %: measured at
    4096 bodies over 10 crossing times instead, docs/nbody.md.)"""
    sim = make_simulation(_scene({"init": "plummer", "count": 1024, "softening": 0.02, "accumulate": "float64"},
                                 "float32", dt=0.01))
    e0 = sim.total_energy()
    for _ in range(5):
        sim.step(283)
        obs = sim.observables()
        assert abs(obs["virial_ratio"] - 1.0) < 0.05, obs
    assert abs(obs["total_energy"] - e0) < 1e-3 * abs(e0), (obs["total_energy"], e0)
