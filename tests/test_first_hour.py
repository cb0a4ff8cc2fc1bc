"""What a new user meets in the first hour: 2-D periodic flocks, a summary that fits the model,
a run length in time, dt against target_dt_over_tc, compile time reported apart."""
import pytest

from particlesim.cli import main
from particlesim.scene import SceneError, validate

VICSEK_2D = """
[scene]
model = "boids"
dt = 1.0
steps = 5
[box]
lo = [0.0, 0.0, 0.0]
hi = [{x}, 10.0, 1.0]
boundary = "periodic"
[particles]
count = 200
radius = 0.05
init = "random"
[boids]
rules = "vicsek"
dims = 2
vicsek_radius = 1.0
"""


def test_2d_periodic_vicsek_runs_in_a_thin_box_and_a_short_axis_is_one_line(tmp_path, capsys):
    ok = tmp_path / "v.toml"
    ok.write_text(VICSEK_2D.format(x=10.0))
    assert main(["run", str(ok), "--out", str(tmp_path / "v.h5")]) == 0
    out = capsys.readouterr().out
    # the summary is the model's: its observables, no contact time
    assert "order_parameter" in out and "dt/t_c" not in out and "model boids" in out
    bad = tmp_path / "short.toml"
    bad.write_text(VICSEK_2D.format(x=1.5))
    assert main(["run", str(bad), "--out", str(tmp_path / "s.h5")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "[box] hi: the periodic x axis is 1.5 long" in err[0] and "vicsek_radius" in err[0]
    assert not (tmp_path / "s.h5").exists()


def test_dem_periodic_box_shorter_than_two_contacts_is_a_scene_error():
    with pytest.raises(SceneError, match=r"\[box\] hi: the periodic y axis .* contact distance"):
        validate({"box": {"lo": [0, 0, 0], "hi": [1.0, 0.15, 1.0], "boundary": ["reflect", "periodic", "reflect"]},
                  "particles": {"count": 4, "radius": 0.05, "init": "random"},
                  "collisions": {"stiffness": 1.0}})


def test_run_length_in_simulated_time(tmp_path, capsys):
    out = tmp_path / "c.h5"
    assert main(["run", "cube", "--time", "0.5", "--set", "particles.count=64", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    # cube: dt = 0.04, so 0.5 takes ceil(12.5) = 13 steps
    assert "13 x dt 0.04" in text and "kinetic_energy" in text
    assert main(["run", "cube", "--time", "1", "--steps", "3", "--out", str(tmp_path / "x.h5")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_dt_against_target_says_which_wins():
    from particlesim.accuracy import time_step
    sc = validate({"scene": {"dt": 1.0, "precision": "float64", "target_dt_over_tc": 0.02},
                   "particles": {"count": 8, "radius": 0.05, "mass": 1.0},
                   "collisions": {"stiffness": 1e3, "damping": 0.0}})
    with pytest.warns(UserWarning, match=r"\[scene\] dt = 1 is not used: target_dt_over_tc = 0.02 sets dt"):
        dt = time_step(sc)
    assert dt < 1.0


def test_compile_time_is_counted_apart(monkeypatch):
    from particlesim.backend import compiler, get_backend
    from particlesim.backend.compiler import COMPILE
    import numpy as np
    be = get_backend("cpu")
    # a set no other test builds, and no launcher of this process to share with it
    monkeypatch.setattr(compiler, "_SHARED", {})
    ks = be.kernel_set("float64", {"pair_init": "nblist_init"})
    before = COMPILE.kernels
    out = be.zeros(4, np.float64)
    ks.launch("k_tile_max_speed2", 1, be.zeros((3, 4), np.float64), 4, 4, out)
    assert COMPILE.kernels == before + 1          # the first call: compiled (or loaded) and timed
    ks.launch("k_tile_max_speed2", 1, be.zeros((3, 4), np.float64), 4, 4, out)
    assert COMPILE.kernels == before + 1          # later calls are not


def test_thermo_log_in_the_file_then_info_table_and_plot(tmp_path, capsys):
    out = tmp_path / "c.h5"
    assert main(["run", "cube", "--steps", "40", "--every", "10", "--set", "particles.count=216",
                 "--precision", "float64", "--out", str(out)]) == 0
    from particlesim.io import Trajectory
    with Trajectory(str(out)) as t:
        names = set(t.observable_names)
        assert {"kinetic_energy", "potential_energy", "contact_energy", "total_energy", "max_overlap"} <= names
        _, _, tot = t.observable("total_energy")
        parts = sum(t.observable(n)[2] for n in ("kinetic_energy", "potential_energy", "contact_energy"))
        assert abs(tot - parts).max() < 1e-12 * abs(tot).max()
    capsys.readouterr()
    assert main(["info", str(out), "--rows", "3"]) == 0
    table = capsys.readouterr().out
    assert "total_energy" in table and "step" in table.splitlines()[-4]
    png = tmp_path / "c.png"
    assert main(["plot", str(out), "total_energy", "max_overlap", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["plot", str(out), "nope", "--out", str(tmp_path / "n.png")]) == 2
    assert "no observable 'nope'" in capsys.readouterr().err
    assert not (tmp_path / "n.png").exists()
