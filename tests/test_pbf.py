"""Position-based fluids (issue 16, the PBF half): the density constraint converges with the
iterations, the accuracy target at 4 iterations, CPU equals CUDA, walls hold, bad input."""
import numpy as np
import pytest

import particlesim as ps
from particlesim.models.pbf.model import rest_denominator
from particlesim.scene import SceneError, validate

A = 0.05


def _dam(dims=2, per_a=8, iterations=4, dt=0.002, precision="float64", **pbf):
    """A dam-break column a x 2a (x a) in a tank 5a x 2.5a (x a), ``per_a`` particles across."""
    z = (-0.01, 0.01) if dims == 2 else (0.0, A)
    raw = {"scene": {"model": "pbf", "dt": dt, "precision": precision, "gravity": [0.0, -9.81, 0.0]},
           "box": {"lo": [0.0, 0.0, z[0]], "hi": [5 * A, 2.5 * A, z[1]], "boundary": "reflect",
                   "wall_restitution": 0.0},
           "pbf": {"dims": dims, "spacing": A / per_a, "iterations": iterations, **pbf},
           "fluid": [{"lo": [0.0, 0.0, 0.0], "hi": [A, 2 * A, 0.0 if dims == 2 else A]}]}
    return validate(raw)


def _errors(sim, steps, every):
    """(mean, max) density error after each ``every`` steps, up to ``steps``."""
    out = []
    for _ in range(steps // every):
        sim.step(every)
        o = sim.observables()
        out.append((o["density_error_mean"], o["density_error_max"]))
    return np.array(out)


@pytest.fixture(scope="module")
def by_iterations():
    """The 2-D dam break run 40 steps (0.08 s, the surge under way) at 1, 2, 4 and 8 iterations."""
    return {it: _errors(ps.Simulation(_dam(iterations=it)), 40, 10) for it in (1, 2, 4, 8)}


def test_density_error_falls_with_iterations(by_iterations):
    mean = {it: e[:, 0].mean() for it, e in by_iterations.items()}
    peak = {it: e[:, 1].max() for it, e in by_iterations.items()}
    assert mean[1] > mean[2] > mean[4] > mean[8] > 0, mean
    assert peak[1] > peak[2] > peak[4] > peak[8], peak
    # eight iterations take off most of the error one leaves
    assert mean[8] < 0.3 * mean[1], mean


def test_mean_density_error_under_one_percent_at_four_iterations(by_iterations):
    e = by_iterations[4]
    assert e[:, 0].max() < 0.01, e
    assert e[:, 1].max() < 0.05, e


def test_small_3d_block_holds_density_and_walls():
    """3-D, 6 particles across (432 fluid): mean density error under 1 % at 4 iterations, no
    particle leaves the tank, the mass is exact and the water has moved."""
    sim = ps.Simulation(_dam(dims=3, per_a=6, dt=0.003))
    nf = sim.fluid_count()
    h0 = sim.host_state(("pos", "sph_kind"))
    e = _errors(sim, 20, 5)
    assert e[:, 0].max() < 0.01, e
    o = sim.observables()
    assert o["leaks"] == 0
    assert sim.fluid_count() == nf and o["fluid_mass"] == pytest.approx(nf * 1000.0 * (A / 6) ** 3, rel=1e-12)
    assert o["front_x"] > 1.3 * A
    # the boundary particles never move
    h = sim.host_state(("pos", "sph_kind"))
    assert np.array_equal(h["pos"][h["sph_kind"] == 1], h0["pos"][h0["sph_kind"] == 1])


def test_rest_lattice_scales():
    """The denominator of an interior lattice particle and its neighbour count (the units of the
    relaxation and the artificial pressure): 3-D at h = 2.4 dx has the 56 lattice sites within
    2.4 spacings (a sphere of volume 57.9), 2-D has 20 (area 18.1)."""
    d3, n3 = rest_denominator(3, 0.01, 0.024)
    d2, n2 = rest_denominator(2, 0.01, 0.024)
    assert n3 == 56 and n2 == 20
    # |grad C|^2 has units 1/length^2: halving the spacing (h with it) quadruples it
    assert rest_denominator(3, 0.005, 0.012)[0] == pytest.approx(4 * d3, rel=1e-12)
    assert d2 > 0


def test_vorticity_confinement_acts_on_velocities_only():
    """With [pbf] vorticity > 0 the confinement pass runs after the projection: the first step's
    positions are those of the run without it, its velocities are not."""
    a, b = ps.Simulation(_dam(vorticity=0.0)), ps.Simulation(_dam(vorticity=0.05))
    for _ in range(2):
        a.step(1)
        b.step(1)
    ha, hb = a.host_state(("pos", "vel")), b.host_state(("pos", "vel"))
    assert not np.array_equal(ha["pos"], hb["pos"])   # the second step moved with the new velocities
    a2, b2 = ps.Simulation(_dam(vorticity=0.0)), ps.Simulation(_dam(vorticity=0.05))
    a2.step(1)
    b2.step(1)
    ha, hb = a2.host_state(("pos", "vel")), b2.host_state(("pos", "vel"))
    assert np.array_equal(ha["pos"], hb["pos"])
    assert not np.array_equal(ha["vel"], hb["vel"])


def test_scorr_exponent_binding():
    """n = 4 (the paper's) binds the two-product power, any other n pow() (a binding, not a
    branch: pow() behind a branch in the pair loop made the pass 5x slower)."""
    assert ps.Simulation(_dam()).model_bindings["pbf_scorr_power"] == "pbf_power4"
    assert ps.Simulation(_dam(scorr_n=2)).model_bindings["pbf_scorr_power"] == "pbf_power_n"


def test_cpu_equals_cuda(backend):
    """CPU and CUDA (the simulator without a GPU) run the same passes to round-off: 2-D, 4 across,
    3 steps of 2 iterations with vorticity confinement (every kernel)."""
    if backend == "cpu":
        pytest.skip("the comparison runs once, on the cuda parameter")
    raw = {"scene": {"model": "pbf", "dt": 0.004, "precision": "float64", "gravity": [0.0, -9.81, 0.0]},
           "box": {"lo": [0.0, 0.0, -0.01], "hi": [0.05, 0.04, 0.01], "boundary": "reflect"},
           "pbf": {"dims": 2, "spacing": 0.005, "iterations": 2, "vorticity": 0.05},
           "fluid": [{"lo": [0.0, 0.0, 0.0], "hi": [0.02, 0.03, 0.0]}]}
    sc = validate(raw)
    cpu = ps.Simulation(sc, backend="cpu")
    gpu = ps.Simulation(sc, backend="cuda")
    assert cpu.state.n < 200
    cpu.step(3)
    gpu.step(3)
    names = ("pos", "vel", "sph_rho", "id")
    a, b = cpu.host_state(names), gpu.host_state(names)
    assert np.array_equal(a["id"], b["id"])
    np.testing.assert_allclose(b["pos"], a["pos"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(b["vel"], a["vel"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(b["sph_rho"], a["sph_rho"], rtol=1e-11)
    assert np.abs(a["vel"]).max() > 0


@pytest.mark.parametrize("key,value,match", [
    ("rest_density", -1000.0, r"\[pbf\] rest_density: must be > 0"),
    ("h", 0.011, r"\[pbf\] h: 0.011 is below 1.5 x the particle spacing"),
    ("scorr_dq", 1.5, r"\[pbf\] scorr_dq: must lie in \(0, 1\)"),
    ("iterations", 0, r"\[pbf\] iterations"),
    ("spacing", None, r"\[pbf\] spacing: is required"),
])
def test_bad_input_names_the_key(key, value, match):
    raw = {"scene": {"model": "pbf", "gravity": [0.0, -9.81, 0.0], "dt": 0.001},
           "box": {"lo": [0.0, 0.0, 0.0], "hi": [0.4, 0.3, 0.1]},
           "pbf": {"spacing": 0.01},
           "fluid": [{"lo": [0.0, 0.0, 0.0], "hi": [0.1, 0.2, 0.1]}]}
    if value is None:
        del raw["pbf"][key]
    else:
        raw["pbf"][key] = value
    with pytest.raises(SceneError, match=match) as e:
        validate(raw)
    assert "\n" not in str(e.value)


def test_too_large_step_is_refused():
    raw = {"scene": {"model": "pbf", "gravity": [0.0, -9.81, 0.0], "dt": 0.05},
           "box": {"lo": [0.0, 0.0, 0.0], "hi": [0.4, 0.3, 0.1]},
           "pbf": {"spacing": 0.01},
           "fluid": [{"lo": [0.0, 0.0, 0.0], "hi": [0.1, 0.2, 0.1]}]}
    with pytest.raises(SceneError, match=r"\[scene\] dt: 0.05 lets the fastest fluid particle"):
        validate(raw)


def test_builtin_scene_loads():
    sc = ps.load_scene("pbf_dam_break")
    assert sc["scene"]["model"] == "pbf" and sc["pbf"]["iterations"] == 4
    sph = ps.load_scene("dam_break")
    # the same block of water as the SPH scene, in the same tank, at the same spacing
    assert np.array_equal(sc["fluid"][0]["lo"], sph["fluid"][0]["lo"])
    assert np.array_equal(sc["fluid"][0]["hi"], sph["fluid"][0]["hi"])
    assert np.array_equal(sc["box"]["hi"], sph["box"]["hi"])
    assert sc["pbf"]["spacing"] == sph["sph"]["spacing"]
