"""The scene sections of Reeves particle systems: ``[[emitters]]``, ``[[forces]]``,
``[[division]]``, ``[death]`` and ``[attributes]`` (docs/reeves.md has every key)."""
import numpy as np

from ...scene import (_num, boolean, choice, integer, nonneg, number, positive, string, string_list, unit_interval,
                      vec3)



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

#: the array-of-tables sections (``[[name]]``) of a Reeves scene
ARRAY_SECTIONS = {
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
#: the plain sections of a Reeves scene
SECTIONS = {}
SECTIONS["death"] = {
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
SECTIONS["attributes"] = {
    "use": (string_list, ["color", "alpha", "size", "shape"]),
    "user": (string_list, []),
    "capacity": (integer(1), 4096),
}
