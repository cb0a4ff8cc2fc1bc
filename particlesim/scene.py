"""Scenes: TOML files, validated against a schema, with errors that name file, section and key.

A scene file has the core sections below (``[scene]``, ``[box]``, ``[output]``, ``[mpi]``,
``[render]``) and the sections of the model ``[scene] model`` names, which the model class
declares (:attr:`particlesim.engine.Engine.sections`); a section that is absent takes its
defaults (a model may read absence as "off": DEM without ``[collisions]`` has no contacts).
See ``docs/user-guide.md`` for every key.
"""
import difflib
import json
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

PRECISIONS = ("float32", "float64")
INTEGRATORS = ("euler", "symplectic-euler", "velocity-verlet")
BOUNDARIES = ("reflect", "periodic", "open")
INITS = ("lattice", "random", "explicit")


class SceneError(ValueError):
    """A scene-file or override mistake; ``str()`` is one line naming file, section, key and problem."""

    def __init__(self, file, section, key, problem):
        self.file, self.section, self.key, self.problem = file, section, key, problem
        where = f"[{section}]" + (f" {key}" if key else "") if section else ""
        super().__init__(f"{file}: {where}: {problem}" if where else f"{file}: {problem}")


# -- value checkers: each returns the normalised value or raises ValueError(problem) -------

def _num(v):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"expected a number, got {type(v).__name__} {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"must be finite, got {v}")
    return v


def positive(v):
    v = _num(v)
    if v <= 0:
        raise ValueError(f"must be > 0, got {v:g}")
    return v


def nonneg(v):
    v = _num(v)
    if v < 0:
        raise ValueError(f"must be >= 0, got {v:g}")
    return v


def unit_interval(v):
    v = _num(v)
    if not 0 <= v <= 1:
        raise ValueError(f"must be in [0, 1], got {v:g}")
    return v


def restitution(v):
    v = _num(v)
    if not 0 < v <= 1:
        raise ValueError(f"must be in (0, 1], got {v:g}")
    return v


def number(v):
    return _num(v)


def integer(lo=None):
    def check(v):
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"expected an integer, got {type(v).__name__} {v!r}")
        if lo is not None and v < lo:
            raise ValueError(f"must be >= {lo}, got {v}")
        return v
    check.__name__ = f"integer>={lo}"
    return check


def boolean(v):
    if not isinstance(v, bool):
        raise ValueError(f"expected true or false, got {v!r}")
    return v


def string(v):
    if not isinstance(v, str):
        raise ValueError(f"expected a string, got {type(v).__name__} {v!r}")
    return v


def choice(*options):
    def check(v):
        if v not in options:
            near = difflib.get_close_matches(str(v), options, n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise ValueError(f"must be one of {', '.join(map(repr, options))}, got {v!r}{hint}")
        return v
    return check


def vec3(v):
    if not isinstance(v, list) or len(v) != 3:
        raise ValueError(f"expected a list of 3 numbers, got {v!r}")
    try:
        return np.array([_num(x) for x in v])
    except ValueError as e:
        raise ValueError(f"expected a list of 3 finite numbers: {e}") from None


def vec3_list(v):
    if not isinstance(v, list) or not v:
        raise ValueError("expected a non-empty list of [x, y, z] triples")
    out = np.empty((len(v), 3))
    for i, row in enumerate(v):
        try:
            out[i] = vec3(row)
        except ValueError as e:
            raise ValueError(f"entry {i}: {e}") from None
    return out


def vec4_list(v):
    """A non-empty list of [a, b, c, d] quadruples (sphere obstacles, planes)."""
    if not isinstance(v, list) or not v:
        raise ValueError("expected a non-empty list of [a, b, c, d] quadruples")
    out = np.empty((len(v), 4))
    for i, row in enumerate(v):
        if not isinstance(row, list) or len(row) != 4:
            raise ValueError(f"entry {i}: expected a list of 4 numbers, got {row!r}")
        try:
            out[i] = [_num(x) for x in row]
        except ValueError as e:
            raise ValueError(f"entry {i}: {e}") from None
    return out


def boundary(v):
    if isinstance(v, str):
        return (choice(*BOUNDARIES)(v),) * 3
    if isinstance(v, list) and len(v) == 3:
        return tuple(choice(*BOUNDARIES)(x) for x in v)
    raise ValueError(f"expected one of {BOUNDARIES} or a list of 3 of them, got {v!r}")


def substeps(v):
    if v == "auto":
        return v
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ValueError(f"expected a whole number >= 1 or 'auto', got {v!r}")
    return v


def string_list(v):
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise ValueError(f"expected a list of strings, got {v!r}")
    return list(v)


#: the core sections, of every scene: section -> key -> (checker, default); default None means "not set"
SCHEMA = {
    "scene": {
        "name": (string, "unnamed"),
        "model": (string, "dem"),
        "description": (string, ""),
        "dt": (positive, 1e-3),
        "steps": (integer(0), 1000),
        "precision": (choice(*PRECISIONS), "float32"),
        "integrator": (choice(*INTEGRATORS), "velocity-verlet"),
        "gravity": (vec3, [0.0, 0.0, 0.0]),
        "global_damping": (nonneg, 0.0),
        "seed": (integer(0), 0),
        "max_dt_fraction": (positive, 0.05),
        "check_every": (integer(1), 100),
        # error control: dt = target_dt_over_tc * t_c (overrides dt; needs [collisions]); see accuracy.py
        "target_dt_over_tc": (positive, None),
        "substeps": (substeps, 1),
        "energy_growth_limit": (positive, 10.0),
        # what an energy blow-up (growth past energy_growth_limit in a scene with no energy
        # source) does: stop the run (SimulationError; the CLI exits 1), warn and go on, or nothing
        "energy_check": (choice("stop", "warn", "off"), "stop"),
    },
    "box": {
        "lo": (vec3, [-1.0, -1.0, -1.0]),
        "hi": (vec3, [1.0, 1.0, 1.0]),
        "boundary": (boundary, "reflect"),
        "wall_restitution": (unit_interval, 1.0),
    },
    "output": {
        "path": (string, None),
        "every": (integer(1), 100),
        # how an MPI run writes frames and checkpoints (particlesim/io/perrank.py, docs/mpi.md)
        "layout": (lambda v: _output_layout(v), "gathered"),
    },
}


def _output_layout(v):
    """``[output] layout``: "gathered", "per-rank", "auto" or "mpio" (which needs an h5py built
    with MPI: asked for without it, the scene is refused here, in one line)."""
    v = choice("gathered", "per-rank", "auto", "mpio")(v)
    if v == "mpio":
        import h5py
        if not h5py.get_config().mpi:
            raise ValueError(f"'mpio' needs h5py built against a parallel HDF5 (h5py {h5py.__version__} "
                             f"here has get_config().mpi = False); use 'per-rank'")
    return v

def _above_one(v):
    v = _num(v)
    if v <= 1:
        raise ValueError(f"must be > 1 (max/average of the per-rank counts), got {v:g}")
    return v


# MPI slab decomposition (particlesim.mpi; read only under mpirun with more than one rank)
SCHEMA["mpi"] = {
    "axis": (choice("longest", "x", "y", "z"), "longest"),
    "skin": (nonneg, 0.0),
    "balance": (boolean, True),
    "balance_every": (integer(0), 100),
    "balance_threshold": (_above_one, 1.05),
    "balance_iterations": (integer(1), 20),
    "threads": (integer(0), 0),
}


def _exposure(v):
    """A positive exposure factor or "auto"."""
    if v == "auto":
        return v
    v = _num(v)
    if v <= 0:
        raise ValueError(f"must be a positive number or 'auto', got {v:g}")
    return v


# pictures (particlesim.render): frames drawn during a run every `every` steps into the
# directory `frames` (and a `movie` of them), and the camera that `particlesim render` of this
# scene's trajectories uses; picture keys left out take the renderer's defaults (docs/rendering.md)
SCHEMA["render"] = {
    "every": (integer(1), None),
    "frames": (string, None),
    "movie": (string, None),
    "fps": (positive, None),
    "width": (integer(1), None),
    "height": (integer(1), None),
    "camera": (choice("perspective", "orthographic"), None),
    "eye": (vec3, None),
    "look_at": (vec3, None),
    "up": (vec3, None),
    "fov": (positive, None),
    "view_height": (positive, None),
    "footprint": (choice("gaussian", "disc", "sphere"), None),
    "exposure": (_exposure, None),
    "gain": (nonneg, None),
}


def _validate_entry(source, where, keys, given):
    for key in given:
        if key not in keys:
            near = difflib.get_close_matches(key, keys, n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise SceneError(source, where, key, f"unknown key{hint}")
    vals = {}
    for key, (check, default) in keys.items():
        if key in given:
            try:
                vals[key] = check(given[key])
            except ValueError as e:
                raise SceneError(source, where, key, str(e)) from None
        else:
            vals[key] = check(default) if default is not None else None
    return vals


@dataclass
class Scene:
    """A validated scene: ``sections[name][key]`` holds every key with its default filled in.

    ``has_collisions`` is False when the file had no ``[collisions]`` section.
    """

    source: str
    sections: dict
    text: str = ""
    has_collisions: bool = True
    given: dict = field(default_factory=dict)
    overrides: tuple = ()

    def __getitem__(self, section):
        return self.sections[section]

    @property
    def name(self):
        return self.sections["scene"]["name"]

    @classmethod
    def from_dict(cls, raw, source="<dict>", overrides=()):
        """A scene built in Python, validated exactly as a file is.

        ``raw``: section -> key -> value, an array-of-tables section (``[[emitters]]``) as a list
        of dicts; NumPy arrays and scalars and tuples are taken as the lists and numbers they
        hold. It is written as TOML and read back through :func:`scene_from_text`, so defaults,
        ``overrides`` (``section.key=value``, as ``--set``) and every error (one line naming
        ``source``, section and key) are those of a scene file, and the Scene's ``text``
        rebuilds it (checkpoints, trajectories). A key set to None is refused (TOML has no
        null: leave the key out for its default).
        """
        return scene_from_text(_dict_text(raw, source), source, overrides)


def builtin_scenes():
    """Names of the scenes shipped in ``particlesim/scenes``."""
    root = resources.files("particlesim") / "scenes"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def _builtin_path(name):
    return resources.files("particlesim") / "scenes" / f"{name}.toml"


def load_scene(spec, overrides=()):
    """Load a scene from a built-in name or a TOML path, apply ``section.key=value`` overrides, validate.

    Raises
    ------
    SceneError
        with one line naming the file, section, key and the problem.
    """
    spec = str(spec)
    if spec.endswith(".toml") or "/" in spec or Path(spec).exists():
        path = Path(spec)
        if not path.is_file():
            raise SceneError(spec, None, None, "no such scene file")
        source = str(path)
        data = path.read_bytes()
        try:
            # strict: a replaced byte would turn into a key or value nobody wrote
            text = data.decode("utf-8")
        except UnicodeDecodeError as e:
            raise SceneError(source, None, None, f"not valid UTF-8 at byte offset {e.start} "
                                                 f"(byte 0x{data[e.start]:02x}); TOML files are UTF-8") from None
    else:
        p = _builtin_path(spec)
        if not p.is_file():
            near = difflib.get_close_matches(spec, builtin_scenes(), n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise SceneError(spec, None, None,
                             f"not a built-in scene{hint}; built-in: {', '.join(builtin_scenes())}")
        source = f"<built-in {spec}>"
        text = p.read_text()
    return scene_from_text(text, source, overrides)


def scene_from_text(text, source="<scene>", overrides=()):
    """Parse and validate scene TOML ``text`` (what checkpoints and trajectories store)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(source, None, None, f"TOML syntax error: {e}") from None
    for ov in overrides:
        _apply_override(raw, ov)
    scene = validate(raw, source, text)
    scene.overrides = tuple(overrides)
    return scene


def _apply_override(raw, ov):
    if "=" not in ov or "." not in ov.split("=", 1)[0]:
        raise SceneError("--set", None, None, f"expected section.key=value, got {ov!r}")
    lhs, value = ov.split("=", 1)
    section, key = lhs.strip().split(".", 1)
    try:
        v = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        v = value.strip()  # a bare word is a string: --set collisions.grid=atomic
    raw.setdefault(section, {})
    if not isinstance(raw[section], dict):
        raise SceneError("--set", section, None, "is not a section")
    raw[section][key] = v


def _toml_value(v):
    if isinstance(v, np.ndarray):
        v = v.tolist()
    elif isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string (same escapes)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} as TOML")


def to_toml(raw):
    """TOML text for a scene dict (tables and arrays of tables of plain values): the text a
    scene built in Python keeps, so that checkpoints and trajectories can rebuild it."""
    lines = []
    for sec, body in raw.items():
        entries = body if isinstance(body, list) else [body]
        for entry in entries:
            lines.append(f"[[{sec}]]" if isinstance(body, list) else f"[{sec}]")
            for k, v in entry.items():
                lines.append(f"{json.dumps(str(k))} = {_toml_value(v)}")
            lines.append("")
    return "\n".join(lines)


def _dict_text(raw, source):
    """The TOML text of a scene dict (for :meth:`Scene.from_dict`); SceneError for what a file
    could not hold."""
    if not isinstance(raw, dict):
        raise SceneError(source, None, None, f"a scene is a dict of sections, got {type(raw).__name__}")
    for sec, body in raw.items():
        entries = body if isinstance(body, list) else [body]
        if not all(isinstance(e, dict) for e in entries):
            raise SceneError(source, sec, None, "must be a dict (a table) or a list of dicts (an array of tables)")
        for k, entry in enumerate(entries):
            where = f"{sec} #{k}" if isinstance(body, list) else sec
            for key, v in entry.items():
                if v is None:
                    raise SceneError(source, where, key, "is None, which a scene cannot hold (leave the key "
                                                         "out for its default)")
                try:
                    _toml_value(v)
                except TypeError as e:
                    raise SceneError(source, where, key, str(e)) from None
    return to_toml({sec: [dict(e) for e in body] if isinstance(body, list) else body
                    for sec, body in raw.items()})


def _model_of(raw, source):
    """The model class ``[scene] model`` names (its sections are validated with the core ones)."""
    from .model_registry import get_model, model_names
    scene = raw.get("scene", {})
    name = scene.get("model", SCHEMA["scene"]["model"][1]) if isinstance(scene, dict) else "dem"
    try:
        name = string(name)
        choice(*model_names())(name)
    except ValueError as e:
        raise SceneError(source, "scene", "model", str(e)) from None
    return get_model(name)


def validate(raw, source="<scene>", text=""):
    """Check a parsed TOML dict against the core :data:`SCHEMA` and the sections of the model
    that ``[scene] model`` names; returns a :class:`Scene`.

    ``text``: the TOML the dict was parsed from; a dict built in Python (no ``text``) is
    written out as TOML (:func:`to_toml`), so every Scene can be rebuilt from its text."""
    if not text and isinstance(raw, dict):
        try:
            text = to_toml(raw)
        except TypeError:
            text = ""  # a value TOML cannot hold: validation below names it
    model = _model_of(raw, source)
    plain = {**SCHEMA, **model.sections}
    arrays = dict(model.array_sections)
    sections = {}
    for sec in raw:
        if sec in arrays:
            if not isinstance(raw[sec], list) or not all(isinstance(x, dict) for x in raw[sec]):
                raise SceneError(source, sec, None, f"must be an array of tables ([[{sec}]])")
            continue
        if sec not in plain:
            near = difflib.get_close_matches(sec, list(plain) + list(arrays), n=1)
            hint = f" (did you mean [{near[0]}]?)" if near else ""
            raise SceneError(source, sec, None, f"unknown section for model {model.model_name!r}{hint}")
        if not isinstance(raw[sec], dict):
            raise SceneError(source, sec, None, "must be a table")
    for sec, keys in plain.items():
        sections[sec] = _validate_entry(source, sec, keys, raw.get(sec, {}))
    for sec, keys in arrays.items():
        sections[sec] = [_validate_entry(source, f"{sec} #{k}", keys, entry)
                         for k, entry in enumerate(raw.get(sec, []))]
    scene = Scene(source, sections, text, has_collisions="collisions" in raw,
                  given={s: set(raw.get(s, {})) for s in plain})
    box = scene["box"]
    if np.any(box["hi"] <= box["lo"]):
        raise SceneError(source, "box", "hi", f"must exceed lo on every axis (lo={box['lo'].tolist()}, "
                                              f"hi={box['hi'].tolist()})")
    # before the model's checks: they compute with these values, and an overflowed one would
    # show up there as a confusing downstream problem
    _check_float_range(scene, scene["scene"]["precision"])
    model.check_scene(scene)  # the model's own cross-checks (raise SceneError)
    _check_derived(scene, scene["scene"]["precision"])
    return scene


def check_precision(scene, precision):
    """Raise SceneError when a value of ``scene`` cannot be held by ``precision``: the scene was
    validated with its own ``[scene] precision``, and ``--precision`` may choose another."""
    _check_float_range(scene, precision)
    _check_derived(scene, precision)


def _float_problem(a, precision):
    """Why the float values ``a`` do not survive the cast to ``precision``, or None."""
    fi = np.finfo(np.dtype(precision))
    a = np.abs(np.asarray(a, dtype=np.float64))
    if np.any(a > fi.max):
        return f"{a.max():g} overflows {precision} (largest {float(fi.max):.4g})"
    tiny = (a != 0) & (a < fi.tiny)
    if np.any(tiny):
        # subnormal or flushed to zero: 1/m, r*r and the like turn into inf and NaN
        return (f"{a[tiny].min():g} underflows {precision} (smallest normal {float(fi.tiny):.4g}); "
                f"rescale the units")
    return None


def _check_float_range(scene, precision):
    for sec, body in scene.sections.items():
        entries = body if isinstance(body, list) else [body]
        for k, entry in enumerate(entries):
            where = f"{sec} #{k}" if isinstance(body, list) else sec
            for key, v in entry.items():
                if isinstance(v, float) or (isinstance(v, np.ndarray) and v.dtype.kind == "f"):
                    problem = _float_problem(v, precision)
                    if problem:
                        raise SceneError(scene.source, where, key, problem)
    box = scene["box"]
    problem = _float_problem(box["hi"] - box["lo"], precision)
    if problem:
        raise SceneError(scene.source, "box", "hi", f"the box size (hi - lo) {problem}")


def _check_derived(scene, precision):
    if "particles" in scene.sections and scene["particles"].get("radius") is not None:
        from .models.particles import check_particle_precision
        check_particle_precision(scene, precision)


def available_memory():
    """Bytes of memory available now (None where /proc/meminfo cannot be read)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None
