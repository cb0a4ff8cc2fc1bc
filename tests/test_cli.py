"""The command line: runs, summaries, and one clear error (exit 2) for bad input."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from particlesim.cli import main
from particlesim.io import Trajectory


def test_run_writes_trajectory_and_refuses_overwrite(tmp_path, capsys):
    out = tmp_path / "t.h5"
    rc = main(["run", "cube", "--steps", "20", "--every", "10", "--out", str(out),
               "--set", "particles.count=64", "--precision", "float64"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "particles  64" in text and "M particle-steps/s" in text
    with Trajectory(str(out)) as t:
        assert t.n_frames == 3
        assert list(t.steps) == [0, 10, 20]
        f = t.frame(-1)
        assert f["position"].shape == (64, 3) and np.isfinite(f["position"]).all()
        assert "kinetic_energy" in t.observable_names
    before = out.read_bytes()
    rc = main(["run", "cube", "--steps", "5", "--out", str(out), "--set", "particles.count=64"])
    assert rc == 2
    assert "exists" in capsys.readouterr().err
    assert out.read_bytes() == before
    assert main(["info", str(out)]) == 0
    assert "frames: 3" in capsys.readouterr().out


def test_bad_inputs_exit_2_with_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[particles]\ncount = 10\nradius = -1\n")
    assert main(["run", str(bad), "--out", str(tmp_path / "x.h5")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "bad.toml" in err and "[particles] radius" in err
    assert not (tmp_path / "x.h5").exists()
    junk = tmp_path / "junk.h5"
    junk.write_text("not hdf5")
    assert main(["info", str(junk)]) == 2
    assert "junk.h5" in capsys.readouterr().err
    assert main(["run", "cube", "--set", "particles.cout=5"]) == 2
    assert "did you mean 'count'" in capsys.readouterr().err


def test_bench_json_fields(capsys):
    assert main(["bench", "dem", "--n", "512", "--steps", "5", "--repeats", "1", "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    for k in ("particle_steps_per_s", "n", "steps", "backend", "grid", "precision"):
        assert k in rec
    assert set(rec["phase_s"]) >= {"integrate", "hash", "sort", "reorder", "collide"}
    assert rec["n"] == 512 and rec["particle_steps_per_s"] > 0


def test_console_script_entry_point(tmp_path):
    """`python -m particlesim scenes` works as a subprocess (what mpirun and users call)."""
    r = subprocess.run([sys.executable, "-m", "particlesim", "scenes"], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert r.returncode == 0 and "cube" in r.stdout


def test_mdanalysis_reads_simulation_output(tmp_path):
    mda = pytest.importorskip("MDAnalysis")
    out = tmp_path / "m.h5"
    assert main(["run", "cube", "--steps", "10", "--every", "5", "--out", str(out),
                 "--set", "particles.count=30"]) == 0
    u = mda.Universe.empty(30, trajectory=True)
    u.load_new(str(out), format="H5MD", convert_units=False)
    assert len(u.trajectory) == 3
    with Trajectory(str(out)) as t:
        for ts in u.trajectory:
            np.testing.assert_allclose(u.atoms.positions, t.frame(ts.frame)["position"], rtol=1e-6)
