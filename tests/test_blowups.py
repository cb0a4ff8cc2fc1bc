"""Blow-ups stop the run and never reach the trajectory (issue: nothing lost, ever)."""
import numpy as np
import pytest

from particlesim.io import Trajectory
from particlesim.scene import validate
from particlesim.simulation import EnergyBlowUp, SimulationError, Simulation


def _crystal(**scene):
    """A compressed periodic crystal at dt = 1.35 t_c: velocity Verlet is unstable."""
    return validate({"scene": {"dt": 0.03, "precision": "float64", "check_every": 10, "seed": 2, **scene},
                     "box": {"lo": [0, 0, 0], "hi": [0.45, 0.45, 0.45], "boundary": "periodic"},
                     "particles": {"count": 125, "init": "lattice", "spacing": 0.09, "jitter": 0.002,
                                   "radius": 0.05, "mass": 1.0},
                     "collisions": {"stiffness": 1e4, "damping": 0.0}}, "<crystal>")


@pytest.mark.filterwarnings("ignore::particlesim.simulation.TimeStepWarning")
@pytest.mark.parametrize("every", [1, 100])
def test_energy_blow_up_is_caught_at_the_same_step_whatever_the_output_interval(tmp_path, every):
    sim = Simulation(_crystal())
    with sim.open_writer(tmp_path / "c.h5") as w:
        with pytest.raises(EnergyBlowUp) as e:
            sim.run(200, writer=w, every=every)
    # the reference is the energy before the first step, not the one at the last output
    assert "between steps 0 and 10" in str(e.value) or "between steps 10 and 20" in str(e.value)
    assert sim.step_count in (10, 20)
    with Trajectory(tmp_path / "c.h5") as t:
        for k in range(t.n_frames):
            f = t.frame(k)
            assert np.all(np.isfinite(f["position"]))


def test_no_non_finite_frame_is_ever_written(tmp_path):
    # a NaN that appears between checks (check_every = 1000): the check before each frame stops
    # the run at the first frame that would hold it, naming the particle
    sc = validate({"scene": {"dt": 0.001, "precision": "float64", "check_every": 1000},
                   "particles": {"count": 64, "radius": 0.02, "mass": 1.0},
                   "collisions": {"stiffness": 1e4, "damping": 0.0}}, "<nan>")
    sim = Simulation(sc)
    with sim.open_writer(tmp_path / "s.h5") as w:
        sim.run(10, writer=w, every=5)
        h = sim.state.to_host()
        h["vel"][17, 1] = np.nan
        sim.state.set(sim.state.n, **h)
        with pytest.raises(SimulationError, match=r"step 15 .*particle id 17"):
            sim.run(10, writer=w, every=5)
    with Trajectory(tmp_path / "s.h5") as t:
        assert list(t.steps) == [0, 5, 10]
        for k in range(t.n_frames):
            assert np.all(np.isfinite(t.frame(k)["position"]))


def test_energy_check_off_and_warn_run_on():
    for policy in ("off", "warn"):
        sim = Simulation(_crystal(energy_check=policy, dt=0.001))
        sim.step(30)
        assert sim.step_count == 30
