"""DEM contacts and integrators: restitution, momentum, backend agreement, the time-step check."""
import math
import warnings

import numpy as np
import pytest

from devices import simulated
from particlesim import TimeStepWarning, contact, load_scene
from particlesim.models.dem import DEMModel as Simulation
from particlesim.scene import validate


def two_spheres(e, dt_frac, integrator="velocity-verlet", v=0.5, r=0.1, k=1e4, m=1.0):
    m_eff = m / 2
    zeta = contact.zeta_from_restitution(e)
    tc = contact.contact_time(k, m_eff, 2 * zeta * math.sqrt(m_eff * k))
    dt = tc * dt_frac
    steps = int(math.ceil((0.6 / v + 3 * tc) / dt))
    raw = {
        "scene": {"dt": dt, "steps": steps, "precision": "float64", "integrator": integrator,
                  "max_dt_fraction": 1.0, "check_every": 1000},
        "box": {"lo": [-1, -1, -1], "hi": [1, 1, 1], "boundary": "open"},
        "particles": {"init": "explicit", "radius": r, "mass": m,
                      "positions": [[-0.3, 0, 0], [0.3, 0, 0]], "velocities": [[v, 0, 0], [-v, 0, 0]]},
        "collisions": {"stiffness": k, "restitution": e},
    }
    return validate(raw, "<two spheres>"), steps


@pytest.mark.parametrize("e", [0.1, 0.5, 0.9, 0.99])
def test_head_on_restitution_within_1_percent(e):
    scene, steps = two_spheres(e, 1 / 50)
    sim = Simulation(scene)
    sim.step(steps)
    v = sim.host_state()["vel"]
    e_meas = (v[1, 0] - v[0, 0]) / (2 * 0.5)
    assert abs(e_meas - e) / e < 0.01, e_meas


def test_restitution_converges_with_dt():
    errs = []
    for frac in (1 / 10, 1 / 20, 1 / 40):
        scene, steps = two_spheres(0.5, frac)
        sim = Simulation(scene)
        sim.step(steps)
        v = sim.host_state()["vel"]
        errs.append(abs((v[1, 0] - v[0, 0]) / 1.0 - 0.5))
    assert errs[2] < errs[0]


def periodic_gas(n=300, precision="float64", grid="sort"):
    raw = {
        "scene": {"dt": 2e-3, "precision": precision, "integrator": "velocity-verlet", "seed": 4,
                  "max_dt_fraction": 1.0},
        "box": {"lo": [0, 0, 0], "hi": [1, 1, 1], "boundary": "periodic"},
        "particles": {"count": n, "init": "random", "radius": 0.04, "mass": 1.0},
        "collisions": {"stiffness": 500.0, "damping": 0.5, "shear": 0.3, "attraction": 0.1, "grid": grid},
    }
    scene = validate(raw, "<gas>")
    return scene


def test_momentum_conserved_in_periodic_box():
    sim = Simulation(periodic_gas())
    rng = np.random.default_rng(0)
    v = rng.normal(0, 1, (sim.n, 3))
    sim.state.set(sim.n, **{**sim.state.to_host(["pos", "radius", "inv_mass", "id"]),
                            "vel": v, "force": np.zeros((sim.n, 3))})
    sim.compute_forces()
    p0 = sim.momentum()
    sim.step(200)
    p1 = sim.momentum()
    scale = np.abs(v).sum()
    assert np.all(np.abs(p1 - p0) < 1e-12 * scale), (p0, p1)
    assert sim.kinetic_energy() < 0.5 * (v ** 2).sum()   # the dashpot dissipated energy


def test_atomic_and_sort_builds_give_identical_trajectories():
    """Both builds visit neighbours in the same order (cells in order, index order inside a
    cell), so the force sums - and the trajectories - agree bit for bit."""
    out = []
    for grid in ("sort", "atomic"):
        sim = Simulation(periodic_gas(grid=grid))
        sim.step(50)
        out.append(sim.host_state()["pos"])
    np.testing.assert_array_equal(out[0], out[1])


def small_cube(n, radius=None):
    ov = [f"particles.count={n}", "scene.precision='float64'"]
    if radius is not None:   # a coarser grid (fewer cells) keeps the CUDA simulator quick
        ov += [f"particles.radius={radius}", f"particles.jitter={radius / 100}"]
    return load_scene("cube", ov)


def test_cpu_and_cuda_trajectories_agree(backend):
    if backend == "cpu":
        pytest.skip("compares cuda against cpu")
    n, radius = (27, 0.1) if simulated() else (4096, None)
    steps = 100
    res = {}
    for be in ("cpu", "cuda"):
        sim = Simulation(small_cube(n, radius), backend=be)
        # start in motion so that contacts, walls and shear all act within 100 steps
        h = sim.state.to_host()
        h["vel"] = np.tile([0.004, -0.01, 0.003], (n, 1)) * (1 + np.arange(n)[:, None] % 5)
        sim.state.set(n, **h)
        sim.dt = 0.5
        sim.ip = sim.be.asarray(np.r_[0.5, sim.be.to_host(sim.ip)[1:]], np.float64)
        sim.step(steps)
        res[be] = sim.host_state()
    for k in ("pos", "vel"):
        np.testing.assert_allclose(res["cuda"][k], res["cpu"][k], rtol=1e-10, atol=1e-12)
    assert not np.allclose(res["cpu"]["vel"], 0)


def test_time_step_warning():
    scene, _ = two_spheres(0.5, 1 / 5)
    scene["scene"]["max_dt_fraction"] = 0.05
    with pytest.warns(TimeStepWarning, match="t_c"):
        Simulation(scene)
    scene, _ = two_spheres(0.5, 1 / 50)
    scene["scene"]["max_dt_fraction"] = 0.05
    with warnings.catch_warnings():
        warnings.simplefilter("error", TimeStepWarning)
        Simulation(scene)


def test_contact_formulas_match_reference_table():
    for e, z in [(0.1, 0.591155), (0.5, 0.215454), (0.7, 0.112808), (0.8, 0.070850), (0.9, 0.033518),
                 (0.95, 0.016325), (0.99, 0.003199)]:
        assert abs(contact.zeta_from_restitution(e) - z) < 2e-6
        assert abs(contact.restitution_from_zeta(z) - e) < 1e-5


@pytest.mark.parametrize("integrator", ["euler", "symplectic-euler", "velocity-verlet"])
def test_integrators_fall_under_gravity(integrator):
    """Free fall: x(t) = x0 + g t^2 / 2 exactly for symplectic Euler's and Verlet's known offsets."""
    raw = {"scene": {"dt": 0.01, "precision": "float64", "integrator": integrator, "gravity": [0, -9.81, 0]},
           "box": {"lo": [-100, -100, -100], "hi": [100, 100, 100], "boundary": "open"},
           "particles": {"init": "explicit", "radius": 0.1, "mass": 1.0, "positions": [[0, 0, 0]]}}
    sim = Simulation(validate(raw, "<fall>"))
    sim.step(100)
    y = sim.host_state()["pos"][0, 1]
    t, g, dt = 1.0, -9.81, 0.01
    expected = {"velocity-verlet": 0.5 * g * t * t, "symplectic-euler": 0.5 * g * t * (t + dt),
                "euler": 0.5 * g * t * (t - dt)}[integrator]
    assert abs(y - expected) < 1e-9


def _gas_after_40_steps():
    sim = Simulation(periodic_gas())
    sim.step(40)
    return {"pos": sim.host_state()["pos"]}


def test_thread_count_does_not_change_the_bits(tmp_path):
    """1 and 2 threads of parallel launchers, and this process's launchers (one-thread loops
    where NUMBA_NUM_THREADS=1): the same bits."""
    from devices import in_threads
    runs = in_threads(tmp_path, "test_dem", "_gas_after_40_steps")
    here = _gas_after_40_steps()["pos"]
    np.testing.assert_array_equal(runs[1]["pos"], runs[2]["pos"])
    np.testing.assert_array_equal(runs[1]["pos"], here)


def test_per_particle_radius_and_mass_path_matches_uniform():
    class Polydisperse(Simulation):
        polydisperse = True

    a = Simulation(periodic_gas())
    b = Polydisperse(periodic_gas())
    assert "radius" in b._grid_arrays() and "radius" not in a._grid_arrays()
    a.step(30)
    b.step(30)
    np.testing.assert_allclose(b.host_state()["pos"], a.host_state()["pos"], rtol=0, atol=1e-12)
