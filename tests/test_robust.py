"""Robust runs: exact restarts, crash-safe output, bad input, and numerical hard cases."""
import os
import signal
import subprocess
import sys
import time
import warnings

import h5py
import numpy as np
import pytest

from particlesim import Simulation, SimulationError, TimeStepWarning, load_scene
from particlesim.cli import main
from particlesim.grid import GridOverflow
from particlesim.io import Trajectory
from particlesim.scene import validate
from particlesim.simulation import EnergyBlowUp, EnergyWarning

from test_dem import two_spheres


def cube(n=200, *extra):
    return load_scene("cube", [f"particles.count={n}", "scene.precision='float64'", *extra])


def test_checkpoint_resume_is_bitwise_identical(tmp_path):
    ref = Simulation(cube())
    ref.step(60)
    a = Simulation(cube())
    a.step(25)
    a.save_checkpoint(tmp_path / "c.h5")
    assert not [p for p in os.listdir(tmp_path) if ".tmp-" in p]   # written atomically
    b = Simulation.from_checkpoint(tmp_path / "c.h5")
    assert b.step_count == 25 and b.time == a.time
    b.step(35)
    r0, r1 = ref.state.to_host(), b.state.to_host()
    for k in r0:
        np.testing.assert_array_equal(r0[k], r1[k], err_msg=k)


def _run_cli(args, **kw):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    return subprocess.Popen([sys.executable, "-m", "particlesim", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


def test_sigkill_then_resume_equals_uninterrupted(tmp_path):
    common = ["--set", "particles.count=150", "--precision", "float64", "--every", "10"]
    out, ck = tmp_path / "killed.h5", tmp_path / "killed.ckpt"
    p = _run_cli(["run", "cube", "--steps", "100000", "--out", str(out), "--checkpoint", str(ck),
                  "--checkpoint-every", "50", *common])
    t0 = time.time()
    while not ck.exists() and time.time() - t0 < 300:
        time.sleep(0.2)
    time.sleep(1.0)            # let it write more frames past the checkpoint
    p.send_signal(signal.SIGKILL)
    p.wait()
    with Trajectory(str(out)) as t:       # the killed file opens, with complete frames only
        assert t.n_frames >= 1
        assert np.all(np.diff(t.steps) > 0)
    with h5py.File(ck, "r") as f:
        ck_step = int(f.attrs["step"])
    # the run's speed decides how far it got (compiled kernels may come from the cache):
    # resume to a fixed distance past the checkpoint and compare with an uninterrupted run
    target = ck_step + 200
    full = tmp_path / "full.h5"
    assert main(["run", "cube", "--steps", str(target), "--out", str(full), *common]) == 0
    r = _run_cli(["run", "--resume", str(ck), "--steps", str(target), "--out", str(out), "--every", "10"])
    assert r.wait() == 0, r.stderr.read().decode()
    with Trajectory(str(out)) as t, Trajectory(str(full)) as f:
        assert list(t.steps) == list(f.steps)            # no duplicated or missing frames
        for k in (len(f.steps) // 2, -1):
            np.testing.assert_array_equal(t.frame(k)["position"], f.frame(k)["position"])


def test_resume_rejects_corrupt_or_foreign_files(tmp_path, capsys):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"\x00garbage" * 10)
    assert main(["run", "--resume", str(junk)]) == 2
    assert "junk.h5" in capsys.readouterr().err
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = 1
    assert main(["run", "--resume", str(foreign)]) == 2
    assert "not a particlesim checkpoint" in capsys.readouterr().err
    assert main(["run", "--resume", str(tmp_path / "none.h5")]) == 2


def test_stiff_contact_auto_substeps_keep_restitution():
    scene, steps = two_spheres(0.5, 1 / 3)          # dt = t_c / 3: far past the limit
    scene["scene"]["max_dt_fraction"] = 0.02
    with pytest.warns(TimeStepWarning):
        Simulation(scene)
    with warnings.catch_warnings():
        warnings.simplefilter("error", TimeStepWarning)
        sim = Simulation(scene, substeps="auto")
    assert sim.substeps >= 17 and sim.dt_over_tc() <= 0.02
    sim.step(steps)
    v = sim.host_state()["vel"]
    assert abs((v[1, 0] - v[0, 0]) - 0.5) < 0.005


def test_unstable_step_warns_about_energy():
    """A compressed periodic crystal with dt = 1.35 t_c: the Verlet step is unstable, energy grows."""
    raw = {"scene": {"dt": 0.03, "precision": "float64", "check_every": 5, "seed": 2},
           "box": {"lo": [0, 0, 0], "hi": [0.45, 0.45, 0.45], "boundary": "periodic"},
           "particles": {"count": 125, "init": "lattice", "spacing": 0.09, "jitter": 0.002,
                         "radius": 0.05, "mass": 1.0},
           "collisions": {"stiffness": 1e4, "damping": 0.0}}
    with pytest.warns(TimeStepWarning, match="t_c"):
        sim = Simulation(validate(raw, "<crystal>"))
    # by default the blow-up stops the run, naming the steps and the fastest particle
    with pytest.raises(EnergyBlowUp, match=r"no energy source.*fastest particle is id \d+ at speed"):
        sim.step(40)
    # opted out: a warning, and the run goes on
    raw["scene"]["energy_check"] = "warn"
    with pytest.warns(TimeStepWarning, match="t_c"):
        sim = Simulation(validate(raw, "<crystal>"))
    with pytest.warns(EnergyWarning, match="no energy source"):
        sim.step(40)
    del raw["scene"]["energy_check"]
    # the same crystal at a stable step does not warn
    raw["scene"]["dt"] = 0.001
    sim = Simulation(validate(raw, "<crystal>"))
    with warnings.catch_warnings():
        warnings.simplefilter("error", EnergyWarning)
        sim.step(100)


def test_fast_impact_does_not_tunnel():
    raw = {"scene": {"dt": 0.01, "precision": "float64", "max_dt_fraction": 1.0},
           "box": {"lo": [-1, -1, -1], "hi": [1, 1, 1], "boundary": "reflect", "wall_restitution": 0.9},
           "particles": {"init": "explicit", "radius": 0.02, "mass": 1.0,
                         "positions": [[0, 0, 0], [0.5, 0, 0]], "velocities": [[2000.0, 0, 0], [-20.0, 0, 0]]},
           "collisions": {"stiffness": 1e4, "restitution": 0.9}}
    scene = validate(raw, "<fast>")
    with pytest.warns(TimeStepWarning, match="radii per step"):
        sim = Simulation(scene)
        sim.step(100)
    p = sim.host_state()["pos"]
    assert np.all(np.abs(p) <= 1 - 0.02 + 1e-12)         # walls clamp: nothing leaves the box
    auto = Simulation(scene, substeps="auto")
    assert auto.substeps >= 2000 * 0.01 / (0.25 * 0.02)   # fast pair: substepped


def test_coincident_particles_separate_deterministically():
    raw = {"scene": {"dt": 1e-3, "precision": "float64", "max_dt_fraction": 1.0},
           "box": {"boundary": "reflect"},
           "particles": {"init": "explicit", "radius": 0.05, "mass": 1.0,
                         "positions": [[0.1, 0.2, 0.3], [0.1, 0.2, 0.3], [0.1, 0.2, 0.3]]},
           "collisions": {"stiffness": 1e3, "restitution": 0.5}}
    runs = []
    for _ in range(2):
        sim = Simulation(validate(raw, "<coincident>"))
        sim.step(300)
        runs.append(sim.host_state()["pos"])
    assert np.isfinite(runs[0]).all()
    np.testing.assert_array_equal(runs[0], runs[1])
    d = np.linalg.norm(runs[0][:, None] - runs[0][None], axis=-1)
    assert d[0, 1] > 0.05 and d[1, 2] > 0.05


def test_dense_packing_overflows_atomic_cells_without_loss():
    ov = ["particles.init='random'", "particles.region_lo=[-0.1, -0.1, -0.1]",
          "particles.region_hi=[0.1, 0.1, 0.1]", "collisions.max_per_cell=1",
          "particles.overlap='allow'",  # overlapping on purpose: cells over-full
          "collisions.skin=0"]  # the grid's own pass, at every step
    res = {}
    for grid in ("atomic", "sort"):
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            sim = Simulation(cube(300, f"collisions.grid='{grid}'", *ov))
            sim.step(20)
        if grid == "atomic":
            assert any(issubclass(x.category, GridOverflow) for x in w)
        res[grid] = sim.host_state()["pos"]
    np.testing.assert_array_equal(res["atomic"], res["sort"])


def test_nan_stops_run_naming_step_and_id_and_keeps_last_good_frame(tmp_path):
    sim = Simulation(cube(100, "scene.check_every=5"))
    w = sim.open_writer(str(tmp_path / "nan.h5"))
    sim.run(10, writer=w, every=5)
    h = sim.state.to_host()
    h["vel"][37, 1] = np.nan
    sim.state.set(sim.n, **h)
    with pytest.raises(SimulationError, match=r"step 15 .*particle id 37"):
        sim.run(10, writer=w, every=5)
    w.close()
    with Trajectory(str(tmp_path / "nan.h5")) as t:
        assert list(t.steps) == [0, 5, 10]
        assert np.isfinite(t.frame(-1)["position"]).all()


def test_resume_keeps_auto_substeps_adapting(tmp_path):
    # a sphere falling under strong gravity: its speed, and so the substeps "auto" asks for,
    # grows after the checkpoint; the resumed run must keep adapting as the uninterrupted one
    raw = {"scene": {"dt": 0.01, "precision": "float64", "gravity": [0.0, 0.0, -10.0], "check_every": 5,
                     "max_dt_fraction": 1.0,
                     "substeps": "auto"},
           "box": {"lo": [-1, -1, -1], "hi": [1, 1, 1], "boundary": "reflect", "wall_restitution": 0.9},
           "particles": {"init": "explicit", "radius": 0.02, "mass": 1.0,
                         "positions": [[0, 0, 0.9], [0.5, 0, 0.9]], "velocities": [[0, 0, 0], [0, 0, 0]]},
           "collisions": {"stiffness": 1e4, "restitution": 0.9}}
    scene = validate(raw, "<falling>")
    ref = Simulation(scene)
    ref.step(10)
    at_checkpoint = ref.substeps
    ref.step(30)
    assert ref.substeps > at_checkpoint             # the case exercises the adaptation
    a = Simulation(scene)
    a.step(10)
    a.save_checkpoint(tmp_path / "auto.h5")
    b = Simulation.from_checkpoint(tmp_path / "auto.h5")
    assert b.substeps == at_checkpoint
    b.step(30)
    assert b.substeps == ref.substeps
    r0, r1 = ref.state.to_host(), b.state.to_host()
    for k in r0:
        np.testing.assert_array_equal(r0[k], r1[k], err_msg=k)
