"""The engine's contract for a model registered from outside the package: a two-pass model
(density, then a force reading the neighbours' densities) against an O(N^2) reference."""
import numpy as np
import pytest

import particlesim as ps
from two_pass_model import TwoPassModel, two_pass_scene


def _reference(pos, h, strength):
    """Density and force of every particle by brute force (float64, no periodic axes)."""
    d = pos[None, :, :] - pos[:, None, :]            # d[k, j] = x_j - x_k
    r2 = np.sum(d * d, axis=2)
    near = r2 < h * h
    w = np.where(near, (1 - r2 / (h * h)) ** 3, 0.0)
    rho = w.sum(axis=1)                              # includes j = k: w(0) = 1
    c = np.where(near & ~np.eye(len(pos), dtype=bool), strength * (rho[:, None] + rho[None, :]) * (1 - r2 / (h * h)),
                 0.0)
    f = -np.sum(c[:, :, None] * d, axis=1)
    return rho, f


def test_two_pass_model_matches_brute_force(backend, small_n):
    n = small_n
    sim = ps.Simulation(two_pass_scene(n), backend=backend)
    assert isinstance(sim, TwoPassModel)
    sim.compute_forces()
    h = sim.state.to_host(("pos", "tp_density", "force"))
    rho, f = _reference(h["pos"], 0.3, 2e-3)
    np.testing.assert_allclose(h["tp_density"], rho, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(h["force"], f, rtol=1e-10, atol=1e-14)
    assert np.max(rho) > 1.5, "the scene must have neighbours"


def test_two_pass_model_runs_and_writes(tmp_path):
    sim = ps.make_simulation(two_pass_scene(200))
    with sim.open_writer(tmp_path / "tp.h5") as w:
        sim.run(20, writer=w, every=10)
    assert sim.passes == 2 * 20
    from particlesim.io import Trajectory
    with Trajectory(tmp_path / "tp.h5") as t:
        assert t.n_frames == 3


def test_unknown_section_names_the_model_and_nearest():
    with pytest.raises(ps.SceneError, match=r"\[two_pas\].*unknown section for model 'two_pass_test'.*two_pass"):
        ps.scene.validate({"scene": {"model": "two_pass_test"}, "two_pas": {}})
    # a section of another model is not one of this model's
    with pytest.raises(ps.SceneError, match=r"\[boids\].*unknown section for model 'dem'"):
        ps.scene.validate({"particles": {"count": 8, "radius": 0.1}, "boids": {}})
