"""Known answers behind docs/accuracy.md: integrator orders, restitution, float32 against float64,
the brute-force reference, composition, and the target_dt_over_tc error control.

These are small versions of the cases in particlesim.benchmarks (CPU, float64 unless stated,
one numba thread: a handful of particles). Nothing here is timed.
"""
import math

import numpy as np
import pytest

from particlesim import Simulation, SceneError
from particlesim.accuracy import contact_time_of, error_estimates, time_step
from particlesim.benchmarks import cases as C
from particlesim.benchmarks.common import loglog_slope, threads
from particlesim.benchmarks.suite import grid_nbytes
from particlesim.scene import validate


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    with threads(1):
        yield


# -- integrator order on the harmonic chain ------------------------------------------------------

def _ratios(integrator, spps=(64, 128, 256)):
    errs, des = [], []
    for spp in spps:
        err, de, _, _ = C.harmonic_run(integrator, spp)
        errs.append(err)
        des.append(de)
    return np.array(errs[:-1]) / np.array(errs[1:]), errs, des


def test_symplectic_euler_is_first_order():
    """Error ratio when dt halves: 2 (measured 2.12, 2.06); tolerance +-0.2."""
    ratios, errs, des = _ratios("symplectic-euler")
    assert np.all(np.abs(ratios - 2.0) < 0.2), ratios
    assert max(abs(d) for d in des) < 0.05          # energy error bounded, O(dt)


def test_velocity_verlet_is_second_order():
    """Error ratio when dt halves: 4 (measured 4.003, 4.001); tolerance +-0.2."""
    ratios, errs, des = _ratios("velocity-verlet")
    assert np.all(np.abs(ratios - 4.0) < 0.2), ratios
    assert max(abs(d) for d in des) < 2e-3


def test_explicit_euler_is_first_order_and_gains_energy():
    ratios, errs, des = _ratios("euler")
    assert np.all(np.abs(ratios - 2.0) < 0.5), ratios       # 2.38, 2.18: approaching 2 from above
    assert all(d > 0 for d in des)                           # energy always grows ...
    # ... by about (1 + (omega dt)^2)^steps - 1 (the amplification of forward Euler on an oscillator)
    for spp, d in zip((64, 128, 256), des):
        wdt = 2 * math.pi / spp
        expected = (1 + wdt * wdt) ** round(2.125 * spp) - 1
        assert abs(d - expected) / expected < 0.05, (spp, d, expected)


def test_harmonic_chain_is_exactly_harmonic():
    """At fine dt Verlet matches x0 cos(omega t) closely: the model really is -2 k x."""
    err, _, _, sim = C.harmonic_run("velocity-verlet", 512)
    assert err < 1e-4
    assert sim.grid is not None and sim.collisions


# -- two-sphere restitution --------------------------------------------------------------------------

@pytest.mark.parametrize("e", [0.5, 0.9])
def test_verlet_restitution_second_order(e):
    """Velocity Verlet: within 0.5 % at dt/t_c = 1/40 (measured 0.24 %, 0.04 %), and the error
    falls by 4 (3.5 to 4.5) from 1/40 to 1/80."""
    e40, _, _ = C.restitution_error(e, 1 / 40, "velocity-verlet")
    e80, _, _ = C.restitution_error(e, 1 / 80, "velocity-verlet")
    assert e40 < 5e-3
    assert 3.5 < e40 / e80 < 4.5, (e40, e80)


@pytest.mark.parametrize("integrator", ["euler", "symplectic-euler"])
def test_first_order_restitution(integrator):
    """The explicit Euler schemes converge at least at first order in dt/t_c: a 4x smaller
    step cuts the error by more than 2 (measured 3.2 to 5.7); Euler gains energy (e too high)."""
    for e in (0.5, 0.9):
        a, sim_a, _ = C.restitution_error(e, 1 / 40, integrator)
        b, sim_b, _ = C.restitution_error(e, 1 / 160, integrator)
        assert b < a / 2, (e, a, b)
        assert b < (0.05 if integrator == "euler" else 0.01)
        if integrator == "euler":
            assert C.measured_restitution(sim_b) > e


# -- float32 against float64 -------------------------------------------------------------------------

def test_float32_error_far_below_time_step_error_on_cube():
    """The shaken cube (64 spheres, t = 4, ~2 t_c): float32 against float64 at the same dt is
    within 1e-3 radii RMS, and at least 10x below the float64 time-step error (dt 0.08 against 0.04)."""
    n, r, t_end = 64, 1.0 / 64, 4.0
    runs = {}
    for prec, dt in (("float64", 0.04), ("float32", 0.04), ("float64", 0.08)):
        sim = C.cube_shaken(n, prec, dt)
        sim.step(int(round(t_end / dt)))
        runs[prec, dt] = sim.host_state()["pos"]
    f32 = C.rms_position_error(runs["float32", 0.04], runs["float64", 0.04], r)
    dt_err = C.rms_position_error(runs["float64", 0.08], runs["float64", 0.04], r)
    assert f32 < 1e-3, f32
    assert f32 < 0.1 * dt_err, (f32, dt_err)
    assert dt_err > 0  # the particles did collide and move


# -- references and composition ------------------------------------------------------------------------

def test_grid_pair_forces_match_brute_force():
    sim = C.cube_shaken(343, "float64", 0.04)
    sim.compute_forces()
    grid = sim.be.to_host(sim.state["force"])[:, :sim.n]
    ref = C.brute_force_pair_forces(sim)
    assert np.abs(ref).max() > 0
    np.testing.assert_allclose(grid, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    assert grid_nbytes(sim.grid) > int(np.prod(sim.grid.dims)) * 4


def test_scene_without_collisions_has_no_grid_or_collision_kernels(monkeypatch):
    from particlesim.backend.compiler import KernelSet
    # the kernels this scene launches (the process's kernel sets are shared with other tests,
    # so what they hold says nothing of this scene)
    launched = set()
    launch = KernelSet.launch

    def recording(self, name, n, *args):
        launched.add(name)
        return launch(self, name, n, *args)

    monkeypatch.setattr(KernelSet, "launch", recording)
    scene = C.scene_without_collisions("cube", ["particles.count=27", "scene.precision='float64'"])
    sim = Simulation(scene)
    sim.step(3)
    assert sim.grid is None and not sim.collisions
    assert "pair_term" not in sim.ks.bindings
    assert launched and not any("pair" in k or "radix" in k or "hash" in k for k in launched), launched
    assert "force" in sim.state.names and "vel_pred" not in sim.state.names


# -- error control ------------------------------------------------------------------------------------------

def test_target_dt_over_tc_sets_dt():
    scene, _, tc = C.two_spheres(0.5, 1 / 50)
    assert time_step(scene) == scene["scene"]["dt"]   # no target: [scene] dt
    raw = {"scene": {"dt": 1.0, "precision": "float64", "target_dt_over_tc": 0.02},
           "box": {"lo": [-1, -1, -1], "hi": [1, 1, 1], "boundary": "open"},
           "particles": {"init": "explicit", "radius": 0.1, "mass": 1.0, "positions": [[-0.3, 0, 0], [0.3, 0, 0]]},
           "collisions": {"stiffness": 1e4, "restitution": 0.5}}
    sc = validate(raw, "<target>")
    assert contact_time_of(sc) == pytest.approx(tc, rel=1e-12)
    sim = Simulation(sc)
    assert sim.dt == pytest.approx(0.02 * tc, rel=1e-12)       # overrides dt = 1.0
    assert sim.dt_over_tc() == pytest.approx(0.02, rel=1e-12)
    est = error_estimates(sim)
    assert est["dt_over_tc"] == pytest.approx(0.02, rel=1e-12) and est["max_step_over_radius"] == 0.0


def test_target_dt_over_tc_needs_collisions():
    raw = {"scene": {"target_dt_over_tc": 0.02, "precision": "float64"},
           "particles": {"init": "explicit", "radius": 0.1, "mass": 1.0, "positions": [[0, 0, 0]]}}
    with pytest.raises(SceneError, match="target_dt_over_tc.*collisions"):
        Simulation(validate(raw, "<no contacts>"))
    raw["scene"]["target_dt_over_tc"] = -1.0
    with pytest.raises(SceneError, match="target_dt_over_tc"):
        validate(raw, "<negative>")


def test_error_estimates_report_displacement_per_step():
    scene, _, tc = C.two_spheres(0.5, 1 / 50)
    sim = Simulation(scene)
    est = error_estimates(sim)
    assert est["max_step_over_radius"] == pytest.approx(0.5 * sim.dt / 0.1, rel=1e-12)
    assert est["dt_over_tc"] == pytest.approx(1 / 50, rel=1e-12)


def test_loglog_slope():
    x = np.array([1.0, 2.0, 4.0])
    assert loglog_slope(x, 3 * x ** 2) == pytest.approx(2.0)
