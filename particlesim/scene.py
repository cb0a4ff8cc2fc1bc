"""Scenes: TOML files, validated against a schema, with errors that name file, section and key.

A scene file has the sections below; a section that is absent takes its defaults, except
``[collisions]``: a scene without it has no contact model at all (the compiled step then
holds no grid and no collision kernel). See ``docs/user-guide.md`` for every key.
"""
import difflib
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


def boundary(v):
    if isinstance(v, str):
        return (choice(*BOUNDARIES)(v),) * 3
    if isinstance(v, list) and len(v) == 3:
        return tuple(choice(*BOUNDARIES)(x) for x in v)
    raise ValueError(f"expected one of {BOUNDARIES} or a list of 3 of them, got {v!r}")


def string_list(v):
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise ValueError(f"expected a list of strings, got {v!r}")
    return list(v)


#: section -> key -> (checker, default); default None means "not set"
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
    },
    "box": {
        "lo": (vec3, [-1.0, -1.0, -1.0]),
        "hi": (vec3, [1.0, 1.0, 1.0]),
        "boundary": (boundary, "reflect"),
        "wall_restitution": (unit_interval, 1.0),
    },
    "particles": {
        "count": (integer(1), None),
        "radius": (positive, None),
        "density": (positive, None),
        "mass": (positive, None),
        "init": (choice(*INITS), "lattice"),
        "positions": (vec3_list, None),
        "velocities": (vec3_list, None),
        "velocity": (vec3, [0.0, 0.0, 0.0]),
        "spacing": (positive, None),
        "jitter": (nonneg, None),
        "region_lo": (vec3, None),
        "region_hi": (vec3, None),
    },
    "collisions": {
        "stiffness": (positive, None),
        "restitution": (restitution, None),
        "damping": (nonneg, None),
        "shear": (nonneg, 0.0),
        "attraction": (nonneg, 0.0),
        "grid": (choice("sort", "atomic"), "sort"),
        "hash": (choice("linear", "morton"), "linear"),
        "max_per_cell": (integer(1), 8),
    },
    "output": {
        "path": (string, None),
        "every": (integer(1), 100),
    },
}

#: bytes per particle the largest scene layout needs, for the memory check
_BYTES_PER_PARTICLE_MAX = 8 * (3 * 3 + 2) + 8 + 8 * 4 * 3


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

    def __getitem__(self, section):
        return self.sections[section]

    @property
    def name(self):
        return self.sections["scene"]["name"]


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
        text = path.read_bytes().decode("utf-8", errors="replace")
    else:
        p = _builtin_path(spec)
        if not p.is_file():
            near = difflib.get_close_matches(spec, builtin_scenes(), n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise SceneError(spec, None, None,
                             f"not a built-in scene{hint}; built-in: {', '.join(builtin_scenes())}")
        source = f"<built-in {spec}>"
        text = p.read_text()
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(source, None, None, f"TOML syntax error: {e}") from None
    for ov in overrides:
        _apply_override(raw, ov)
    return validate(raw, source, text)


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


def validate(raw, source="<scene>", text=""):
    """Check a parsed TOML dict against :data:`SCHEMA`; returns a :class:`Scene`."""
    sections = {}
    for sec in raw:
        if sec not in SCHEMA:
            near = difflib.get_close_matches(sec, SCHEMA, n=1)
            hint = f" (did you mean [{near[0]}]?)" if near else ""
            raise SceneError(source, sec, None, f"unknown section{hint}")
        if not isinstance(raw[sec], dict):
            raise SceneError(source, sec, None, "must be a table")
    for sec, keys in SCHEMA.items():
        given = raw.get(sec, {})
        for key in given:
            if key not in keys:
                near = difflib.get_close_matches(key, keys, n=1)
                hint = f" (did you mean {near[0]!r}?)" if near else ""
                raise SceneError(source, sec, key, f"unknown key{hint}")
        vals = {}
        for key, (check, default) in keys.items():
            if key in given:
                try:
                    vals[key] = check(given[key])
                except ValueError as e:
                    raise SceneError(source, sec, key, str(e)) from None
            else:
                vals[key] = check(default) if default is not None else None
        sections[sec] = vals
    scene = Scene(source, sections, text, has_collisions="collisions" in raw,
                  given={s: set(raw.get(s, {})) for s in SCHEMA})
    _cross_checks(scene)
    return scene


def _cross_checks(sc):
    src = sc.source
    from . import models  # noqa: F401  (registers the model names)
    from .simulation import MODELS
    if sc["scene"]["model"] not in MODELS:
        try:
            choice(*sorted(MODELS))(sc["scene"]["model"])
        except ValueError as e:
            raise SceneError(src, "scene", "model", str(e)) from None
    box, p, c = sc["box"], sc["particles"], sc["collisions"]
    if np.any(box["hi"] <= box["lo"]):
        raise SceneError(src, "box", "hi", f"must exceed lo on every axis (lo={box['lo'].tolist()}, "
                                           f"hi={box['hi'].tolist()})")
    if p["radius"] is None:
        raise SceneError(src, "particles", "radius", "is required")
    if p["mass"] is not None and p["density"] is not None:
        raise SceneError(src, "particles", "mass", "give mass or density, not both")
    if p["init"] == "explicit":
        if p["positions"] is None:
            raise SceneError(src, "particles", "positions", "is required when init = 'explicit'")
        n = len(p["positions"])
        if p["count"] is not None and p["count"] != n:
            raise SceneError(src, "particles", "count", f"is {p['count']} but {n} positions are given")
        p["count"] = n
        if p["velocities"] is not None and len(p["velocities"]) != n:
            raise SceneError(src, "particles", "velocities",
                             f"has {len(p['velocities'])} entries for {n} positions")
        inside = (p["positions"] >= box["lo"]) & (p["positions"] <= box["hi"])
        periodic = np.array([b == "periodic" for b in box["boundary"]])
        bad = np.nonzero(~np.all(inside | periodic, axis=1))[0]
        if len(bad) and not all(b == "open" for b in box["boundary"]):
            raise SceneError(src, "particles", "positions",
                             f"entry {bad[0]} {p['positions'][bad[0]].tolist()} lies outside the box")
    elif p["count"] is None:
        raise SceneError(src, "particles", "count", "is required")
    elif p["positions"] is not None:
        raise SceneError(src, "particles", "positions", "only used with init = 'explicit'")
    avail = _available_memory()
    need = p["count"] * _BYTES_PER_PARTICLE_MAX
    if avail and need > avail:
        raise SceneError(src, "particles", "count", f"{p['count']} particles need about "
                                                    f"{need / 2**30:.1f} GiB, more than the "
                                                    f"{avail / 2**30:.1f} GiB available")
    if sc.has_collisions:
        if c["stiffness"] is None:
            raise SceneError(src, "collisions", "stiffness", "is required")
        if c["restitution"] is not None and c["damping"] is not None:
            raise SceneError(src, "collisions", "restitution", "give restitution or damping, not both")
    ext = box["hi"] - box["lo"]
    if p["radius"] * 2 > ext.min():
        raise SceneError(src, "particles", "radius", f"{p['radius']:g} does not fit the box")


def _available_memory():
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None
