"""Scenes: TOML files, validated against a schema, with errors that name file, section and key.

A scene file has the sections below; a section that is absent takes its defaults, except
``[collisions]``: a scene without it has no contact model at all (the compiled step then
holds no grid and no collision kernel). See ``docs/user-guide.md`` for every key.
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
        # error control: dt = target_dt_over_tc * t_c (overrides dt; needs [collisions]); see accuracy.py
        "target_dt_over_tc": (positive, None),
        "substeps": (substeps, 1),
        "energy_growth_limit": (positive, 10.0),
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
        # Verlet list skin (length units); 0: the 27-cell loop at every force pass
        "skin": (nonneg, 0.0),
    },
    # [boids]: the Reynolds / Vicsek model (scene.model = "boids"); see particlesim/models/boids.py
    "boids": {
        "rules": (choice("reynolds", "vicsek"), "reynolds"),
        "dims": (integer(2), 3),
        "separation_radius": (positive, 1.0),
        "separation_weight": (nonneg, 1.0),
        "alignment_radius": (positive, 2.0),
        "alignment_weight": (nonneg, 1.0),
        "cohesion_radius": (positive, 3.0),
        "cohesion_weight": (nonneg, 1.0),
        "fov": (positive, 270.0),
        "max_speed": (positive, 2.0),
        "min_speed": (nonneg, 0.5),
        "max_force": (positive, 4.0),
        "initial_speed": (nonneg, None),
        "headings": (choice("random", "given"), "random"),
        "min_distance": (positive, None),
        "obstacle_weight": (nonneg, 1.0),
        "lookahead": (nonneg, 1.0),
        "spheres": (vec4_list, None),
        "planes": (vec4_list, None),
        "goal": (vec3, None),
        "path": (vec3_list, None),
        "path_radius": (positive, 1.0),
        "goal_weight": (nonneg, 1.0),
        "bank_gravity": (positive, 9.81),
        "bank_smoothing": (unit_interval, 0.5),
        "world_up": (vec3, [0.0, 0.0, 1.0]),
        "v0": (positive, 0.03),
        "eta": (nonneg, 0.1),
        "vicsek_radius": (positive, 1.0),
        "grid": (choice("sort", "atomic"), "sort"),
        "hash": (choice("linear", "morton"), "linear"),
        "max_per_cell": (integer(1), 16),
        # Verlet list skin (length units); 0: the 27-cell loop at every step; not set: 0.2 x the
        # neighbour radius for Reynolds, 0 for Vicsek (see particlesim/neighbour_list.py)
        "skin": (nonneg, None),
        # grid cells per (cutoff + skin) along x: thin x cells make each row's run end within
        # reach of the boid (2.5 cutoffs of candidates per row instead of 3)
        "x_split": (integer(1), 2),
    },
    "output": {
        "path": (string, None),
        "every": (integer(1), 100),
    },
}

# -- Reeves particle systems (particlesim/models/reeves.py; docs/reeves.md) -----------------

def reeves_direction(v):
    """A direction: a list of 3 numbers (normalised) or "normal" (the shape's normal)."""
    if v == "normal":
        return "normal"
    d = vec3(v)
    ln = float(np.linalg.norm(d))
    if ln == 0:
        raise ValueError("must not be the zero vector")
    return d / ln


def unit_vec3(v):
    d = vec3(v)
    ln = float(np.linalg.norm(d))
    if ln == 0:
        raise ValueError("must not be the zero vector")
    return d / ln


def color_spread(v):
    """A number (the same spread for r, g, b) or a list of 3."""
    if isinstance(v, list):
        d = vec3(v)
        if np.any(d < 0):
            raise ValueError(f"must be >= 0, got {d.tolist()}")
        return d
    return np.full(3, nonneg(v))


def angle_deg(v):
    v = _num(v)
    if not 0 <= v <= 180:
        raise ValueError(f"must be in [0, 180] degrees, got {v:g}")
    return v


def ramp(width):
    """A ramp over normalised age: a list of [age, value...] rows (``width`` numbers each),
    ages in [0, 1] and non-decreasing, at most 8 rows."""
    def check(v):
        if not isinstance(v, list) or not 1 <= len(v) <= 8:
            raise ValueError(f"expected a list of 1 to 8 [age{', value' * (width - 1)}] rows, got {v!r}")
        out = np.empty((len(v), width))
        for i, row in enumerate(v):
            if not isinstance(row, list) or len(row) != width:
                raise ValueError(f"entry {i}: expected {width} numbers, got {row!r}")
            try:
                out[i] = [_num(x) for x in row]
            except ValueError as e:
                raise ValueError(f"entry {i}: {e}") from None
        if np.any(out[:, 0] < 0) or np.any(out[:, 0] > 1) or np.any(np.diff(out[:, 0]) < 0):
            raise ValueError("ages (first column) must be in [0, 1] and non-decreasing")
        return out
    check.__name__ = f"ramp{width}"
    return check


def number_table(v):
    """An inline table name -> number (user-defined attributes)."""
    if not isinstance(v, dict):
        raise ValueError(f"expected a table of name = number, got {v!r}")
    out = {}
    for k, x in v.items():
        try:
            out[k] = _num(x)
        except ValueError as e:
            raise ValueError(f"{k}: {e}") from None
    return out


def table_list(v):
    """A list of tables (keyframes); entries are checked by the model."""
    if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
        raise ValueError("expected an array of tables ([[emitters.keyframes]] or [{time = ...}, ...])")
    return [dict(x) for x in v]


_DISTS = ("uniform", "normal")
_REEVES_EMITTER = {
    "name": (string, None),
    "shape": (choice("point", "sphere", "box", "disc", "cone", "line"), "point"),
    "center": (vec3, [0.0, 0.0, 0.0]),
    "normal": (unit_vec3, [0.0, 1.0, 0.0]),
    "radius": (nonneg, 1.0),
    "height": (nonneg, 1.0),
    "extent": (vec3, [1.0, 1.0, 1.0]),
    "end": (vec3, None),
    "surface": (boolean, False),
    "rate_mean": (nonneg, 0.0),
    "rate_variance": (nonneg, 0.0),
    "per_area": (boolean, False),
    "start": (nonneg, 0.0),
    "stop": (nonneg, None),
    "direction": (reeves_direction, [0.0, 1.0, 0.0]),
    "cone_angle": (angle_deg, 0.0),
    "speed_mean": (nonneg, 1.0),
    "speed_spread": (nonneg, 0.0),
    "speed_dist": (choice(*_DISTS), "uniform"),
    "speed_min": (nonneg, 0.0),
    "speed_max": (nonneg, None),
    "lifetime_mean": (positive, 1.0),
    "lifetime_spread": (nonneg, 0.0),
    "lifetime_dist": (choice(*_DISTS), "uniform"),
    "lifetime_min": (nonneg, 0.0),
    "lifetime_max": (positive, None),
    "color_mean": (vec3, [1.0, 1.0, 1.0]),
    "color_spread": (color_spread, 0.0),
    "color_dist": (choice(*_DISTS), "uniform"),
    "color_min": (unit_interval, 0.0),
    "color_max": (unit_interval, 1.0),
    "alpha_mean": (unit_interval, 1.0),
    "alpha_spread": (nonneg, 0.0),
    "alpha_dist": (choice(*_DISTS), "uniform"),
    "alpha_min": (unit_interval, 0.0),
    "alpha_max": (unit_interval, 1.0),
    "size_mean": (nonneg, 0.01),
    "size_spread": (nonneg, 0.0),
    "size_dist": (choice(*_DISTS), "uniform"),
    "size_min": (nonneg, 0.0),
    "size_max": (nonneg, None),
    "particle_shape": (choice("point", "blob", "streak"), "blob"),
    "velocity": (vec3, [0.0, 0.0, 0.0]),
    "inherit_velocity": (number, 1.0),
    "inherit_color": (boolean, False),
    "inherit_alpha": (boolean, False),
    "inherit_size": (boolean, False),
    "inherit_user": (boolean, False),
    "color_rate": (vec3, None),
    "alpha_rate": (number, None),
    "size_rate": (number, None),
    "color_ramp": (ramp(4), None),
    "alpha_ramp": (ramp(2), None),
    "size_ramp": (ramp(2), None),
    "distance_center": (vec3, None),
    "distance_radius": (positive, None),
    "color_near": (vec3, None),
    "color_far": (vec3, [0.0, 0.0, 0.0]),
    "user_mean": (number_table, None),
    "user_spread": (number_table, None),
    "user_rate": (number_table, None),
    "keyframes": (table_list, None),
}

#: array-of-tables sections (``[[name]]``): name -> key -> (checker, default); each entry is
#: validated like a plain section and errors name the entry as ``[name #index]``
ARRAY_SCHEMA = {
    "emitters": _REEVES_EMITTER,
    "forces": {
        "type": (choice("gravity", "drag", "wind", "attractor", "repeller", "vortex"), None),
        "acceleration": (vec3, None),
        "velocity": (vec3, [0.0, 0.0, 0.0]),
        "coefficient": (nonneg, None),
        "center": (vec3, [0.0, 0.0, 0.0]),
        "axis": (unit_vec3, [0.0, 1.0, 0.0]),
        "strength": (number, None),
        "softening": (nonneg, 0.1),
        "core": (nonneg, 0.1),
    },
    "division": {
        "parent": (string, None),
        "children": (string, None),
        "event": (choice("death", "age", "alpha", "brightness"), "death"),
        "threshold": (number, None),
        "count_mean": (nonneg, 10.0),
        "count_variance": (nonneg, 0.0),
    },
}
# plain sections of the Reeves model (every scene gets their defaults; only model "reeves" reads them)
SCHEMA["death"] = {
    "lifetime": (boolean, True),
    "region_lo": (vec3, None),
    "region_hi": (vec3, None),
    "ground": (choice("none", "die", "bounce"), "none"),
    "ground_point": (vec3, [0.0, 0.0, 0.0]),
    "ground_normal": (unit_vec3, [0.0, 1.0, 0.0]),
    "restitution": (unit_interval, 0.5),
    "friction": (unit_interval, 0.0),
    "alpha_below": (number, None),
    "brightness_below": (number, None),
}
SCHEMA["attributes"] = {
    "use": (string_list, ["color", "alpha", "size", "shape"]),
    "user": (string_list, []),
    "capacity": (integer(1), 4096),
}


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
    overrides: tuple = ()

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


def validate(raw, source="<scene>", text=""):
    """Check a parsed TOML dict against :data:`SCHEMA`; returns a :class:`Scene`.

    ``text``: the TOML the dict was parsed from; a dict built in Python (no ``text``) is
    written out as TOML (:func:`to_toml`), so every Scene can be rebuilt from its text."""
    if not text and isinstance(raw, dict):
        try:
            text = to_toml(raw)
        except TypeError:
            text = ""  # a value TOML cannot hold: validation below names it
    sections = {}
    for sec in raw:
        if sec in ARRAY_SCHEMA:
            if not isinstance(raw[sec], list) or not all(isinstance(x, dict) for x in raw[sec]):
                raise SceneError(source, sec, None, f"must be an array of tables ([[{sec}]])")
            continue
        if sec not in SCHEMA:
            near = difflib.get_close_matches(sec, list(SCHEMA) + list(ARRAY_SCHEMA), n=1)
            hint = f" (did you mean [{near[0]}]?)" if near else ""
            raise SceneError(source, sec, None, f"unknown section{hint}")
        if not isinstance(raw[sec], dict):
            raise SceneError(source, sec, None, "must be a table")
    for sec, keys in SCHEMA.items():
        sections[sec] = _validate_entry(source, sec, keys, raw.get(sec, {}))
    for sec, keys in ARRAY_SCHEMA.items():
        sections[sec] = [_validate_entry(source, f"{sec} #{k}", keys, entry)
                         for k, entry in enumerate(raw.get(sec, []))]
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
    model = MODELS[sc["scene"]["model"]]
    if hasattr(model, "check_scene"):
        model.check_scene(sc)  # the model's own cross-checks (raise SceneError)
    if not getattr(model, "uses_particles_section", True):
        return  # e.g. Reeves particle systems: particles come from emitters, not [particles]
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
