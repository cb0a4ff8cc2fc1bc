"""The ``[particles]`` section: spheres placed at the start (DEM, boids).

``initial_particles(scene)`` gives the host arrays of the first state; ``check_particles``
is the section's cross-check, called by the models that declare it.
"""
import math

import numpy as np

from .. import rng
from ..scene import INITS, SceneError, available_memory, choice, integer, nonneg, positive, vec3, vec3_list

SECTION = {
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
}

#: bytes per particle the largest particle layout needs, for the memory check
BYTES_PER_PARTICLE_MAX = 8 * (3 * 3 + 2) + 8 + 8 * 4 * 3


def check_particles(sc):
    """Cross-checks of ``[particles]`` against the box (raise SceneError)."""
    src = sc.source
    box, p = sc["box"], sc["particles"]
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
    avail = available_memory()
    need = p["count"] * BYTES_PER_PARTICLE_MAX
    if avail and need > avail:
        raise SceneError(src, "particles", "count", f"{p['count']} particles need about "
                                                    f"{need / 2**30:.1f} GiB, more than the "
                                                    f"{avail / 2**30:.1f} GiB available")


def check_radius_fits(sc):
    p, box = sc["particles"], sc["box"]
    ext = box["hi"] - box["lo"]
    if p["radius"] * 2 > ext.min():
        raise SceneError(sc.source, "particles", "radius", f"{p['radius']:g} does not fit the box")


def initial_particles(scene):
    """Host arrays ``(pos (n,3), vel (n,3), radius (n,), mass (n,), ids (n,))`` for a scene."""
    p, box, seed = scene["particles"], scene["box"], scene["scene"]["seed"]
    n, r = p["count"], p["radius"]
    ids = np.arange(n, dtype=np.int64)
    lo = p["region_lo"] if p["region_lo"] is not None else box["lo"] + r
    hi = p["region_hi"] if p["region_hi"] is not None else box["hi"] - r
    if p["init"] == "explicit":
        pos = np.array(p["positions"], np.float64)
    elif p["init"] == "lattice":
        # the CUDA sample's initGrid: a cube of side ceil(n^(1/3)) sites, x fastest
        spacing = p["spacing"] if p["spacing"] is not None else 2 * r
        side = int(math.ceil(round(n ** (1 / 3), 9)))
        k = np.arange(n)
        idx = np.stack([k % side, (k // side) % side, k // (side * side)], axis=1)
        pos = lo + spacing * idx
        jitter = p["jitter"] if p["jitter"] is not None else 0.01 * r
        u = np.stack([rng.uniform(seed, ids, rng.JITTER, lane=a) for a in range(3)], axis=1)
        pos = pos + (2 * u - 1) * jitter
    else:  # random, uniform in the region
        u = np.stack([rng.uniform(seed, ids, rng.POSITION, lane=a) for a in range(3)], axis=1)
        pos = lo + u * (hi - lo)
    if p["velocities"] is not None:
        vel = np.array(p["velocities"], np.float64)
    else:
        vel = np.tile(p["velocity"], (n, 1))
    if p["mass"] is not None:
        m = p["mass"]
    else:
        m = (p["density"] if p["density"] is not None else 1.0) * 4.0 / 3.0 * math.pi * r ** 3
    return pos, vel, np.full(n, r), np.full(n, m), ids
