"""SPH fluids (issue 20): the kernels, the density sum, conservation, walls, CPU = CUDA, bad input,
and the two physical checks (a hydrostatic tank, the dam-break front of Martin & Moyce)."""
import math

import numpy as np
import pytest

import particlesim as ps
from particlesim.kernels.sph import kernel_sigma
from particlesim.models.sph import validation
from particlesim.scene import SceneError, validate

#: the columns of k_sph_kernel_table: (family, value or dw), and the column of each family's value
COLUMNS = ["poly6", "poly6", "poly6", "spiky", "spiky", "viscosity", "viscosity_laplacian", "cubic", "cubic",
           "wendland", "wendland"]
SUPPORT = {"poly6": 1.0, "spiky": 1.0, "viscosity": 1.0, "viscosity_laplacian": 1.0, "cubic": 2.0, "wendland": 2.0}


def _table(backend, dims, r, h=0.7):
    """Every kernel at distances r (float64, compiled for ``backend``)."""
    from particlesim.backend import get_backend
    b = get_backend(backend)
    ks = b.kernel_set("float64", {})
    hs = np.full(len(COLUMNS), h)
    ss = np.array([kernel_sigma(c, dims, h) for c in COLUMNS])
    out = b.zeros((len(r), len(COLUMNS)), np.float64)
    ks.launch("k_sph_kernel_table", len(r), b.asarray(r * r, np.float64), b.asarray(hs, np.float64),
              b.asarray(ss, np.float64), float(dims), out)
    return b.to_host(out)


def _radial(f, r, dims):
    """integral of f(|x|) over R^dims from samples on the midpoints r."""
    dr = r[1] - r[0]
    shell = 4 * math.pi * r ** 2 if dims == 3 else 2 * math.pi * r
    return float(np.sum(f * shell) * dr)


@pytest.mark.parametrize("dims", [2, 3])
def test_kernels_integrate_to_one(backend, dims):
    h = 0.7
    n = 4000 if backend == "cpu" else 400
    edges = np.linspace(0, 2 * h, n + 1)
    r = 0.5 * (edges[1:] + edges[:-1])
    t = _table(backend, dims, r, h)
    tol = 1e-5 if backend == "cpu" else 2e-3
    for col, name in [(0, "poly6"), (3, "spiky"), (5, "viscosity"), (7, "cubic"), (9, "wendland")]:
        inside = r < SUPPORT[name] * h
        assert _radial(np.where(inside, t[:, col], 0.0), r, dims) == pytest.approx(1.0, abs=tol), name
    # the viscosity Laplacian: exact for a quadratic field, int x^2 lap W = 2 (the second moment)
    inside = r < h
    second = _radial(np.where(inside, t[:, 6], 0.0) * r ** 2 / dims, r, dims)
    assert second == pytest.approx(2.0, rel=10 * tol)
    # the typo of a public sketch (65 for 64) is 1.5 % off
    assert kernel_sigma("poly6", 3, 1.0) == pytest.approx(315 / (64 * math.pi))


@pytest.mark.parametrize("dims", [2, 3])
def test_kernel_gradients_match_and_are_antisymmetric(dims):
    h = 0.7
    r = np.linspace(0.05, 1.95 * h, 300)
    t = _table("cpu", dims, r, h)
    for w, dw, name in [(0, 1, "poly6"), (3, 4, "spiky"), (7, 8, "cubic"), (9, 10, "wendland")]:
        inside = r < SUPPORT[name] * h * 0.999
        num = np.gradient(t[:, w], r)[inside][2:-2]  # W'(r)
        assert np.allclose(t[:, dw][inside][2:-2] * r[inside][2:-2], num, rtol=2e-3,
                           atol=2e-3 * np.abs(num).max()), name
    # grad_i W(x_i - x_j) = dw (x_i - x_j): the pair's two gradients are exact negatives
    rs = np.random.default_rng(1)
    xi, xj = rs.uniform(-0.3, 0.3, (50, 3)), rs.uniform(-0.3, 0.3, (50, 3))
    d = np.linalg.norm(xi - xj, axis=1)
    t = _table("cpu", dims, d, h)
    for col in (1, 4, 8, 10):
        gij = t[:, col, None] * (xi - xj)
        gji = t[:, col, None] * (xj - xi)
        assert np.array_equal(gij, -gji)


def _box_scene(solver, dims, n_side=10, dx=0.1, boundary="periodic", **sph):
    L = n_side * dx
    raw = {"scene": {"model": "sph", "dt": 1e-3, "precision": "float64", "check_every": 10},
           "box": {"lo": [0.0, 0.0, 0.0], "hi": [L, L, L if dims == 3 else 0.1], "boundary": boundary},
           "sph": {"solver": solver, "dims": dims, "spacing": dx, "density": "summation", **sph},
           "fluid": [{"lo": [0.0, 0.0, 0.0], "hi": [L, L, L]}]}
    return validate(raw)


@pytest.mark.parametrize("solver,kernel", [("mueller", "cubic"), ("wcsph", "cubic"), ("wcsph", "wendland")])
@pytest.mark.parametrize("dims", [2, 3])
def test_lattice_density_is_rest_density(solver, kernel, dims):
    """In the interior of a lattice (a periodic box full of fluid) the summed density is rho0
    within 1 %, for each solver's density kernel at its default length."""
    sim = ps.Simulation(_box_scene(solver, dims, 10 if dims == 3 else 16, kernel=kernel))
    sim.compute_forces()
    rho = sim.fluid_host(("sph_rho",))["sph_rho"]
    assert len(rho) == (1000 if dims == 3 else 256)
    assert np.all(np.abs(rho / 1000.0 - 1) < 0.01), (rho.min(), rho.max())


def _moving_box(solver, dims=3, n_side=8):
    sc = _box_scene(solver, dims, n_side, 0.1, adaptive_dt=True, sound_speed=10.0, max_velocity=0.5)
    return sc


@pytest.mark.parametrize("solver", ["mueller", "wcsph"])
def test_momentum_conserved_in_periodic_box(solver):
    """No gravity, no walls: the pair forces cancel pair by pair, so the total momentum of a
    fluid stirred with random velocities stays where it was to round-off."""
    sim = ps.Simulation(_moving_box(solver))
    n = sim.state.n
    rs = np.random.default_rng(7)
    h = sim.state.to_host()
    h["vel"] = rs.uniform(-0.5, 0.5, (n, 3))
    sim.state.set(n, **h)
    p0 = sim.momentum()
    scale = float(np.sum(np.abs(h["vel"])) * sim.mass)
    sim.step(20)
    p1 = sim.momentum()
    assert np.max(np.abs(p1 - p0)) < 1e-12 * scale, (p0, p1)
    assert sim.kinetic_energy() > 0


def _dam_break(dims, res, precision="float64", **sph):
    a = 0.05715
    dx = a / res
    hi = [5 * a, 2.5 * a, a if dims == 3 else 0.01]
    raw = {"scene": {"model": "sph", "dt": 0.002, "precision": precision, "gravity": [0.0, -9.81, 0.0],
                     "check_every": 10},
           "box": {"lo": [0.0, 0.0, 0.0 if dims == 3 else -0.01], "hi": hi, "boundary": "reflect",
                   "wall_restitution": 0.0},
           "sph": {"dims": dims, "spacing": dx, **sph},
           "fluid": [{"lo": [0.0, 0.0, 0.0], "hi": [a, 2 * a, a]}]}
    return validate(raw)


def test_dam_break_mass_constant_and_no_leaks():
    """3-D dam break (8 particles across): every fluid particle stays in the tank (none past a
    wall surface) and the fluid's mass is the same at every frame."""
    sim = ps.Simulation(_dam_break(3, 8, "float32"))
    nf = sim.fluid_count()
    masses = []
    for _ in range(10):
        sim.step(5)
        o = sim.observables()
        masses.append(o["fluid_mass"])
        assert o["leaks"] == 0
        assert sim.leaks() == 0
    assert sim.fluid_count() == nf
    assert len(set(masses)) == 1 and masses[0] == nf * sim.mass
    # the water did move: the front is past 2a at T = t sqrt(2 g / a) ~ 2.6
    assert sim.observables()["front_x"] > 2 * 0.05715


def _cpu_vs_cuda_scene(solver):
    return validate({"scene": {"model": "sph", "dt": 0.002, "precision": "float64", "gravity": [0.0, -9.81, 0.0]},
                     "box": {"lo": [0.0, 0.0, -0.01], "hi": [0.06, 0.05, 0.01], "boundary": "reflect"},
                     "sph": {"dims": 2, "spacing": 0.005, "solver": solver, "skin": 0.0},
                     "fluid": [{"lo": [0.0, 0.0, 0.0], "hi": [0.03, 0.04, 0.0]}]})


@pytest.mark.parametrize("solver", ["mueller", "wcsph"])
def test_cpu_equals_cuda(solver):
    from devices import cuda_available
    if not cuda_available():
        pytest.skip("no CUDA GPU and NUMBA_ENABLE_CUDASIM is not set")
    sc = _cpu_vs_cuda_scene(solver)
    cpu = ps.Simulation(sc, backend="cpu")
    gpu = ps.Simulation(sc, backend="cuda")
    assert cpu.state.n < 200
    # one step is six adaptive substeps: every pass (grid, density, forces, walls) runs six
    # times on the simulator, which costs ~0.2 ms per simulated thread and launch
    cpu.step(1)
    gpu.step(1)
    assert cpu.last_substeps == gpu.last_substeps
    a, b = cpu.host_state(("pos", "vel", "sph_rho", "id")), gpu.host_state(("pos", "vel", "sph_rho", "id"))
    assert np.array_equal(a["id"], b["id"])
    np.testing.assert_allclose(b["pos"], a["pos"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(b["vel"], a["vel"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(b["sph_rho"], a["sph_rho"], rtol=1e-12)
    assert np.abs(a["vel"]).max() > 0


@pytest.mark.parametrize("key,value,match", [
    ("rest_density", -1000.0, r"\[sph\] rest_density: must be > 0"),
    ("h", 0.001, r"\[sph\] h: 0.001 is smaller than the particle spacing"),
    ("sound_speed", 2.0, r"\[sph\] sound_speed: 2 is too low for this scene"),
])
def test_bad_input_names_the_key(key, value, match):
    raw = {"scene": {"model": "sph", "gravity": [0.0, -9.81, 0.0]},
           "box": {"lo": [0.0, 0.0, 0.0], "hi": [0.4, 0.3, 0.1]},
           "sph": {"spacing": 0.01, key: value},
           "fluid": [{"lo": [0.0, 0.0, 0.0], "hi": [0.1, 0.2, 0.1]}]}
    with pytest.raises(SceneError, match=match) as e:
        validate(raw)
    assert "\n" not in str(e.value)


def test_builtin_scenes_load():
    for name in ("dam_break", "dam_break_2d", "hydrostatic", "pour"):
        sc = ps.load_scene(name)
        assert sc["scene"]["model"] == "sph"


def test_pour_emits_lattice_layers_into_the_glass():
    sc = ps.load_scene("pour", ["scene.precision='float64'"])
    sim = ps.Simulation(sc)
    assert sim.fluid_count() == 0
    sim.step(3)
    per_layer = len(sim._offsets[0])
    # a layer every spacing / speed = 4 ms from t = 0: the layers of t = 0, 4, 8 ms by the 3rd step's start
    assert sim.fluid_count() == per_layer * 3
    ids = sim.host_state(("id",))["id"]
    assert len(np.unique(ids)) == len(ids)
    assert sim.leaks() == 0


def test_hydrostatic_pressure_profile():
    """A settled tank: the pressure against depth is rho0 |g| (H - y) within 5 % of the bottom
    pressure over the column (Adami et al. 2012)."""
    sc = ps.load_scene("hydrostatic", ["sph.spacing=0.01", "box.hi=[0.1, 0.25, 0.01]",
                                       "scene.dt=0.05"])
    sim = ps.Simulation(sc)
    sim.step(6)   # 0.3 s: a dozen sound crossings of the column
    err, prof = validation.hydrostatic_error(sim)
    assert err < 0.05, prof


def test_dam_break_front_against_martin_moyce():
    """2-D dam break, 16 particles across: the surge front against Martin & Moyce for T in
    [0.8, 3] within 10 % once the gate-opening shift of 0.175 is applied (it leads without)."""
    r = validation.dam_break_front(ps.Simulation(_dam_break(2, 16)), t_end=3.05)
    assert r["max_error_shifted"] < 0.10, r
    assert r["max_error"] < 0.25, r


def test_checkpoint_resume_is_bitwise(tmp_path):
    """A resumed dam break (adaptive substeps) continues exactly as the run that wrote it."""
    sc = _dam_break(2, 8)
    a = ps.Simulation(sc)
    a.step(5)
    a.save_checkpoint(tmp_path / "c.h5")
    a.step(5)
    b = ps.Simulation.from_checkpoint(tmp_path / "c.h5")
    b.step(5)
    ha, hb = a.host_state(("pos", "vel", "sph_rho", "id")), b.host_state(("pos", "vel", "sph_rho", "id"))
    for k in ha:
        assert np.array_equal(ha[k], hb[k]), k


def test_akinci_boundary_weights():
    """``boundary_volume = "akinci"``: one layer of wall particles weighted by rho0 / sum W_bb'
    (heavier than a lattice site, since a single layer has fewer neighbours)."""
    sim = ps.Simulation(_dam_break(2, 8, boundary_volume="akinci"))
    assert sim.layers == 1
    h = sim.state.to_host(("sph_mass", "sph_kind"))
    psi = h["sph_mass"][h["sph_kind"] == 1] / sim.mass
    assert psi.min() > 1.0 and psi.max() < 4.0
    sim.step(5)
    assert sim.leaks() == 0
