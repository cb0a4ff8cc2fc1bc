"""Scene files: validation errors name the file, the section, the key and the problem."""
import numpy as np
import pytest

from particlesim import SceneError, builtin_scenes, load_scene


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


BASE = """
[scene]
dt = 0.01
[particles]
count = 10
radius = 0.05
"""


@pytest.mark.parametrize("text,section,key,words", [
    ("[scene\ndt = 1", None, None, "TOML syntax"),
    (BASE + "[colisions]\nstiffness = 1\n", "colisions", None, "did you mean [collisions]"),
    (BASE.replace("dt = 0.01", "dtt = 0.01"), "scene", "dtt", "did you mean 'dt'"),
    (BASE.replace("dt = 0.01", "dt = 0"), "scene", "dt", "must be > 0"),
    (BASE.replace("dt = 0.01", "dt = -1.5"), "scene", "dt", "must be > 0"),
    (BASE.replace("radius = 0.05", "radius = 'big'"), "particles", "radius", "expected a number"),
    (BASE.replace("count = 10", "count = 0"), "particles", "count", "must be >= 1"),
    (BASE.replace("count = 10", "count = 100000000000"), "particles", "count", "GiB"),
    (BASE + "[box]\nlo = [0, 0]\n", "box", "lo", "list of 3"),
    (BASE + "[box]\nboundary = 'periodik'\n", "box", "boundary", "did you mean 'periodic'"),
    ("[particles]\ninit = 'explicit'\nradius = 0.1\npositions = [[0, 0, 0], [5, 0, 0]]\n",
     "particles", "positions", "outside the box"),
    ("[particles]\ninit = 'explicit'\nradius = 0.1\npositions = [[0, 0, nan]]\n",
     "particles", "positions", "finite"),
    (BASE + "[collisions]\nshear = 0.1\n", "collisions", "stiffness", "required"),
    (BASE + "[collisions]\nstiffness = 1\nrestitution = 1.5\n", "collisions", "restitution", "(0, 1]"),
    (BASE + "[collisions]\nstiffness = 1\nrestitution = 0.5\ndamping = 0.1\n", "collisions", "restitution",
     "not both"),
    (BASE.replace("[scene]", "[scene]\nprecision = 'float16'"), "scene", "precision", "float32"),
])
def test_bad_scene_names_file_section_key(tmp_path, text, section, key, words):
    path = write(tmp_path, text)
    with pytest.raises(SceneError) as ei:
        load_scene(path)
    e = ei.value
    msg = str(e)
    assert path in msg and words in msg
    assert "\n" not in msg
    if section:
        assert e.section == section and f"[{section}]" in msg
    if key:
        assert e.key == key and key in msg


def test_overrides_and_defaults():
    sc = load_scene("cube", ["particles.count=100", "collisions.grid=atomic", "scene.gravity=[0, 0, -1]"])
    assert sc["particles"]["count"] == 100
    assert sc["collisions"]["grid"] == "atomic"
    np.testing.assert_array_equal(sc["scene"]["gravity"], [0, 0, -1])
    with pytest.raises(SceneError, match=r"\[collisions\] grid"):
        load_scene("cube", ["collisions.grid=hashmap"])
    with pytest.raises(SceneError, match="section.key=value"):
        load_scene("cube", ["count=5"])


def test_unknown_builtin_and_missing_file(tmp_path):
    with pytest.raises(SceneError, match="did you mean 'cube'"):
        load_scene("cubes")
    with pytest.raises(SceneError, match="no such scene file"):
        load_scene(str(tmp_path / "nope.toml"))


def test_builtin_scenes_all_validate():
    names = builtin_scenes()
    assert "cube" in names
    for name in names:
        assert load_scene(name).name


def test_scene_built_from_a_dict_keeps_a_text_that_rebuilds_it():
    # a scene made in Python (no file) must still round-trip through its text: checkpoints
    # and trajectories store the text and rebuild the scene from it
    import tomllib

    import numpy as np

    from particlesim.scene import _builtin_path, builtin_scenes, scene_from_text, validate

    for name in builtin_scenes():
        raw = tomllib.loads(_builtin_path(name).read_text())
        made = validate(raw, f"<{name} as dict>")
        assert made.text
        again = scene_from_text(made.text, made.source, [])
        for sec, body in made.sections.items():
            if isinstance(body, list):
                assert len(body) == len(again[sec]), (name, sec)
                pairs = zip(body, again[sec])
            else:
                pairs = [(body, again[sec])]
            for a, b in pairs:
                for k in a:
                    np.testing.assert_equal(a[k], b[k], err_msg=f"{name} [{sec}] {k}")
