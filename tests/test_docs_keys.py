"""Docs that match the code: the user guide's key tables are generated from the schemas and
cover every key; a new model's sections appear without an edit; scenes built in Python are
validated as files are."""
import re

import numpy as np
import pytest

from particlesim import docs_keys as D
from particlesim.engine import Engine
from particlesim.scene import Scene, SceneError, integer, load_scene, positive, scene_from_text, to_toml

GUIDE = D.guide_path()


def test_user_guide_tables_are_current_and_cover_every_key():
    text = GUIDE.read_text()
    assert D.problems(text) == []
    for s in D.doc_sections():
        block = D.table(s)
        for key in s.keys:
            assert f"| `{key}` |" in block and f"| `{key}` |" in text, (s.id, key)


def test_every_key_of_the_core_and_the_documented_models_has_a_meaning():
    missing = []
    for s in D.doc_sections():
        if s.models and not set(s.models) & {"dem", "boids", "reeves", "nbody", "cellular", "sph"}:
            continue   # a model added since: its page is named instead, until it documents its keys
        missing += [f"{s.id}.{k}" for k in s.keys if not D.meaning(s, k)]
    assert missing == []
    ids = {s.id for s in D.doc_sections()} | {s.name for s in D.doc_sections()}
    stale = [k for k in D.HELP if k.rsplit(".", 1)[0] not in ids
             or k.rsplit(".", 1)[1] not in next(s.keys for s in D.doc_sections()
                                                if k.rsplit(".", 1)[0] in (s.id, s.name))]
    assert stale == []              # no help for a key that no longer exists


def test_a_new_model_is_picked_up_and_a_stale_guide_fails(tmp_path):
    class Foam(Engine):
        """not run: only its declared sections are read"""
        sections = {"foam": {
            # bubble radius (length)
            "bubble": (positive, 0.5),
            "layers": (integer(1), 3),   # stacked layers
        }}

    models = {**D.builtin_models(), "foam": Foam}
    text = GUIDE.read_text()
    assert any("foam" in p for p in D.problems(text, models))  # the guide misses it: out of date
    fresh = D.render(text, models)
    assert D.problems(fresh, models) == []
    m = re.search(r"#### `\[foam\]` \(`foam`\)\n\n\| key .*?\n\n", fresh, re.S)
    assert m, "the catch-all block lists the new model's section"
    assert "| `bubble` | number > 0 | 0.5 | bubble radius (length) |" in m.group(0)
    assert "| `layers` | integer >= 1 | 3 | stacked layers |" in m.group(0)
    # the command line writes the file and then finds nothing to report
    p = tmp_path / "guide.md"
    p.write_text(text.replace("| `eta` |", "| `eta_old` |"))
    assert D.main([str(p), "--check"]) == 1
    assert D.main([str(p)]) == 0 and D.main([str(p), "--check"]) == 0
    assert p.read_text() == text


def test_command_summary_lists_every_subcommand():
    from particlesim.cli import build_parser
    text = GUIDE.read_text()
    summary = text[text.index("```sh"):text.index("```", text.index("```sh") + 5)]
    sub = next(a for a in build_parser()._actions if a.dest == "cmd")
    for name in sub.choices:
        assert f"particlesim {name}" in summary, name
    for cmd in ("run", "info", "plot", "export", "bench"):
        for action in sub.choices[cmd]._actions:
            for opt in action.option_strings:
                if opt.startswith("--") and opt != "--help" and action.container.title != "picture":
                    assert opt in summary, (cmd, opt)


def _python_snippet():
    text = GUIDE.read_text()
    start = text.index("### Scenes built in Python")
    return re.search(r"```python\n(.*?)```", text[start:], re.S).group(1)


def test_documented_python_scene_validates_like_its_file(tmp_path):
    code = _python_snippet().split("sim = ")[0]          # up to the run (that is the models' tests)
    ns = {}
    exec(code, ns)
    scene, raw = ns["scene"], ns["raw"]
    assert scene["scene"]["steps"] == 1000 and scene["collisions"]["stiffness"] == 1e4
    np.testing.assert_array_equal(scene["particles"]["positions"], raw["particles"]["positions"])
    # the same dict written as a file loads to the same sections
    f = tmp_path / "two.toml"
    raw_plain = {**raw, "particles": {**raw["particles"], "positions": raw["particles"]["positions"].tolist()}}
    f.write_text(to_toml(raw_plain))
    from_file = load_scene(str(f), ["scene.steps=1000"])
    np.testing.assert_equal(from_file.sections, scene.sections)     # every section, every key
    # its text rebuilds it (what checkpoints and trajectories store)
    again = scene_from_text(scene.text, "again", ["scene.steps=1000"])
    np.testing.assert_equal(again["particles"]["positions"], scene["particles"]["positions"])


@pytest.mark.parametrize("raw, where, problem", [
    ({"scene": {"dtt": 0.1}}, "[scene] dtt", "unknown key (did you mean 'dt'?)"),
    ({"particles": {"count": 4, "radius": -0.1}}, "[particles] radius", "must be > 0"),
    ({"particles": {"count": 4, "radius": None}}, "[particles] radius", "is None"),
    ({"colisions": {}}, "[colisions]", "did you mean [collisions]?"),
    ({"scene": [1, 2]}, "[scene]", "must be a dict"),
])
def test_python_scene_errors_are_the_files(raw, where, problem, tmp_path):
    with pytest.raises(SceneError) as e:
        Scene.from_dict(raw, source="mine")
    msg = str(e.value)
    assert msg.startswith(f"mine: {where}") and problem in msg and "\n" not in msg
    if None not in [v for sec in raw.values() if isinstance(sec, dict) for v in sec.values()] \
            and all(isinstance(v, dict) for v in raw.values()):
        f = tmp_path / "s.toml"
        f.write_text(to_toml(raw))
        with pytest.raises(SceneError) as e2:
            load_scene(str(f))
        assert str(e2.value).replace(str(f), "mine") == msg
