"""The ``[cellular]`` section (``[scene] model = "cellular"``): rules, division and the start;
the ``[nutrient]`` section: the optional nutrient rule (Lomas).

Lengths are in the scene's units, times in its time unit; weights are speeds (length/time):
a cell at distance 0 from a neighbour is pushed away at ``repel_weight``. Nutrient is in
its own unit (a cell's amount); rates are per unit time.
"""
from ...scene import boolean, choice, integer, nonneg, positive, vec3, vec3_list


def dims(v):
    """2 or 3 (an integer)."""
    if isinstance(v, bool) or v not in (2, 3):
        raise ValueError(f"must be 2 or 3, got {v!r}")
    return int(v)


CELLULAR = {
    # the intended distance between neighbouring cells (the cell diameter)
    "distance": (positive, 1.0),
    "repel_weight": (nonneg, 1.0),
    "attract_weight": (nonneg, 0.5),
    # neighbours farther than `distance` but closer than this are attracted (None: 1.5 distance)
    "attract_radius": (positive, None),
    # neighbours closer than this count for division and the centroid (None: attract_radius)
    "neighbour_radius": (positive, None),
    "planarity_weight": (nonneg, 0.5),
    # the pull along the normal of the 3 nearest neighbours' plane: toward that plane (Klemmt),
    # or toward the centroid of all the neighbours (the 3 nearest alone extrapolate their plane
    # to a cell outside their triangle, which does not damp every out-of-plane mode)
    "planarity_target": (choice("plane", "centroid"), "plane"),
    # 2: motion in the xy plane (z velocity zero), for lines; 3: surfaces
    "dims": (dims, 3),
    # division of boundary cells: min_neighbours <= count <= max_neighbours
    "min_neighbours": (integer(0), 2),
    "max_neighbours": (integer(0), 3),
    # divisions per unit time of a ready boundary cell (per-step probability 1 - exp(-rate dt))
    "division_rate": (nonneg, 1.0),
    # time from a cell's birth or division to its next division
    "cooldown": (nonneg, 1.0),
    # no division takes the total count past this
    "max_cells": (integer(1), 10000),
    "direction": (choice("outward", "random"), "outward"),
    # the first cells: a hexagonal disc (radius), a closed ring (count) or given positions
    "init": (choice("disc", "ring", "explicit"), "disc"),
    "init_radius": (positive, 5.0),
    "init_count": (integer(3), 32),
    "center": (vec3, [0.0, 0.0, 0.0]),
    "positions": (vec3_list, None),
    # random displacement of the first cells: in-plane (disc: x, y; ring: radial) and normal
    # (disc: z) parts, as fractions of `distance`
    "jitter": (nonneg, 0.0),
    "normal_jitter": (nonneg, 0.0),
    # initial capacity (cells); the state doubles when births need more
    "capacity": (integer(1), None),
}


NUTRIENT = {
    # the rule at all: off, no nutrient is stored, passed or compiled into the step
    "enabled": (boolean, False),
    # each first cell's nutrient
    "initial": (nonneg, 0.0),
    # what each cell makes per unit time: "constant" (source_rate), or "light" (source_rate times
    # the component along light_direction of the cell's offset from its neighbours' centroid, its
    # open side, over distance / 2, clamped to 0 .. 1: nothing facing away or on the centroid)
    "source": (choice("constant", "light"), "constant"),
    # amount per unit time: every cell's (constant), or a fully lit cell's (light)
    "source_rate": (nonneg, 0.1),
    # toward the light: any length, normalised
    "light_direction": (vec3, [0.0, 0.0, 1.0]),
    # rate D (1/time) of the exchange with each neighbour within neighbour_radius: a cell gains
    # D (c_j - c_k) dt from neighbour j, which loses the same amount; D dt at most 0.05
    "diffusion": (nonneg, 0.0),
    # rate (1/time) of first-order consumption: c -= consumption c dt
    "consumption": (nonneg, 0.0),
    # a cell divides only with at least this much nutrient; parent and daughter take half each
    "threshold": (nonneg, 1.0),
}
