"""docs/architecture.md's 60-line model runs as the page says (the docs match the code)."""
import importlib
import re
from pathlib import Path

import numpy as np
import pytest

import particlesim as ps

DOC = Path(__file__).resolve().parent.parent / "docs" / "architecture.md"


def _blocks():
    return re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)


def test_the_documented_model_runs_and_is_checked(tmp_path, monkeypatch):
    model_src, run_src = _blocks()[:2]
    assert len(model_src.strip().splitlines()) <= 62
    # a module of its own, as a user's would be (the compiler reads the kernels' source)
    (tmp_path / "soft_gas_doc.py").write_text(model_src)
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.import_module("soft_gas_doc")
    run = {}
    exec(compile(run_src, str(DOC), "exec"), run)
    sim = run["sim"]
    assert type(sim).__name__ == "SoftGas" and sim.step_count == 50
    h = sim.host_state(("pos", "vel"))
    # the repulsion set the gas in motion, and every particle stayed in the walled box
    assert sim.kinetic_energy() > 0 and np.all(np.abs(h["pos"]) <= 1.0)
    base = {"scene": {"model": "soft_gas", "dt": 0.01},
            "particles": {"count": 10, "radius": 0.01, "mass": 1.0, "init": "random"}}
    with pytest.raises(ps.SceneError, match=r"\[soft\] h: must be > 0"):
        ps.scene.validate({**base, "soft": {"h": -1.0}})
    with pytest.raises(ps.SceneError, match=r"unknown section for model 'soft_gas' \(did you mean \[soft\]\?\)"):
        ps.scene.validate({**base, "sooft": {}})
