"""The ``[particles]`` section: spheres placed at the start (DEM, boids).

``initial_particles(scene)`` gives the host arrays of the first state; ``check_particles``
is the section's cross-check, called by the models that declare it.
"""
import math

import numpy as np

from .. import rng
from ..scene import INITS, SceneError, available_memory, choice, integer, nonneg, positive, vec3, vec3_list

#: the starts: INITS, and "fcc" (face-centred cubic sites in the region, the densest packing)
PARTICLE_INITS = tuple(INITS) + tuple(i for i in ("fcc",) if i not in INITS)

SECTION = {
    "count": (integer(0), None),
    "radius": (positive, None),
    "density": (positive, None),
    "mass": (positive, None),
    "init": (choice(*PARTICLE_INITS), "lattice"),
    "positions": (vec3_list, None),
    "velocities": (vec3_list, None),
    "velocity": (vec3, [0.0, 0.0, 0.0]),
    "spacing": (positive, None),
    "jitter": (nonneg, None),
    "region_lo": (vec3, None),
    "region_hi": (vec3, None),
    "overlap": (choice("reject", "allow"), "reject"),
}

#: one line per key (units: the scene's); the key tables of the docs are made from these
HELP = {
    "count": "number of particles (0 only with a DEM [[pour]], which brings them)",
    "radius": "sphere radius (required)",
    "density": "mass density: mass = density 4/3 pi r^3 (give density or mass; default density 1)",
    "mass": "mass of each particle (give mass or density)",
    "init": "the start: 'lattice' (a cube of sites, x fastest), 'random' (uniform in the region; for DEM "
            "spheres without overlap, up to 25 % of the region's volume), 'fcc' (face-centred cubic sites, "
            "a random subset when count is below the site count; up to 74 %), 'explicit' (positions)",
    "positions": "centres, one [x, y, z] per particle (init = 'explicit')",
    "velocities": "initial velocities, one [vx, vy, vz] per particle (default: velocity)",
    "velocity": "initial velocity of every particle",
    "spacing": "lattice / fcc nearest-neighbour spacing (default 2 radius)",
    "jitter": "random displacement, at most this per axis, of lattice and fcc sites (default 0.01 radius "
              "for lattice; for fcc the most that cannot make an overlap)",
    "region_lo": "lower corner of the centres' start region (default: box lo + radius)",
    "region_hi": "upper corner of the centres' start region (default: box hi - radius)",
    "overlap": "DEM init = 'random': 'reject' places no sphere on another (the default), 'allow' keeps "
               "the plain uniform draw (overlaps are then warned about)",
}

#: bytes per particle the largest particle layout needs, for the memory check
BYTES_PER_PARTICLE_MAX = 8 * (3 * 3 + 2) + 8 + 8 * 4 * 3


def check_particles(sc, spheres=False, allow_empty=False):
    """Cross-checks of ``[particles]`` against the box (raise SceneError).

    ``spheres``: the particles are solid spheres (DEM), so a random start must be placed
    without overlap and its count must fit; ``allow_empty``: ``count = 0`` is allowed (the
    model brings particles later, a DEM ``[[pour]]``)."""
    src = sc.source
    box, p = sc["box"], sc["particles"]
    if p["count"] == 0 and not allow_empty:
        raise SceneError(src, "particles", "count", "must be >= 1 (0 only with a DEM [[pour]])")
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
    if p["init"] != "explicit" and p["count"]:
        _check_start_region(sc)
    if p["count"] and p["init"] == "fcc":
        from .dem.insertion import fcc_sites
        lo, hi = _start_region(p, box)
        if np.all(hi >= lo):
            sites = len(fcc_sites(lo, hi, _spacing(p)))
            if p["count"] > sites:
                from .dem.insertion import fcc_start
                fcc_start(src, p["count"], p["radius"], lo, hi, _spacing(p), 0.0, 0, [])  # raises, naming count
    if spheres and p["count"] and p["init"] == "random" and p["overlap"] == "reject":
        from .dem.insertion import RANDOM_LIMIT, _too_dense, region_fraction
        lo, hi = _start_region(p, box)
        frac, dims = region_fraction(p["count"], p["radius"], lo, hi)
        if np.all(hi >= lo) and frac > RANDOM_LIMIT.get(dims, 0.0):
            raise SceneError(src, "particles", "count",
                             _too_dense(p["count"], p["radius"], frac, dims, RANDOM_LIMIT.get(dims, 0.0)))


def _spacing(p):
    return p["spacing"] if p["spacing"] is not None else 2 * p["radius"]


def _start_region(p, box):
    r = p["radius"]
    lo = p["region_lo"] if p["region_lo"] is not None else box["lo"] + r
    hi = p["region_hi"] if p["region_hi"] is not None else box["hi"] - r
    return np.asarray(lo, float), np.asarray(hi, float)


def lattice_extent(n):
    """Sites along x, y, z that ``initial_particles``' lattice of ``n`` occupies (a cube of side
    ceil(n^(1/3)), x fastest, the last layer partly filled)."""
    side = int(math.ceil(round(n ** (1 / 3), 9)))
    return np.array([min(n, side), min(side, -(-n // side)), (n - 1) // (side * side) + 1])


def _check_start_region(sc):
    """Lattice and random starts must lie inside the box: a sphere placed outside a reflecting
    wall is clamped onto it, on top of its neighbours, and the first contact step explodes."""
    src, p, box = sc.source, sc["particles"], sc["box"]
    closed = np.array([b != "open" for b in box["boundary"]])
    lo, hi = _start_region(p, box)
    eps = 1e-9 * (box["hi"] - box["lo"])
    for key, v, bad in (("region_lo", p["region_lo"], lambda v: v < box["lo"] - eps),
                        ("region_hi", p["region_hi"], lambda v: v > box["hi"] + eps)):
        if v is not None and np.any(bad(v) & closed):
            raise SceneError(src, "particles", key, f"{v.tolist()} lies outside the box "
                                                    f"(lo={box['lo'].tolist()}, hi={box['hi'].tolist()})")
    if np.any(hi < lo):
        key = "region_hi" if p["region_hi"] is not None else "region_lo"
        if p["region_lo"] is None and p["region_hi"] is None:
            return  # the radius does not fit the box: check_radius_fits names it
        raise SceneError(src, "particles", key, f"the start region is inverted (region_lo={lo.tolist()}, "
                                                f"region_hi={hi.tolist()}): region_hi must be >= region_lo")
    if p["init"] != "lattice":
        return
    n = p["count"]
    spacing = p["spacing"] if p["spacing"] is not None else 2 * p["radius"]
    need = lattice_extent(n)
    if p["region_hi"] is None:
        # a periodic axis has no wall to keep r from: the lattice may run up to the period
        periodic = np.array([b == "periodic" for b in box["boundary"]])
        hi = np.where(periodic, box["hi"], hi)
    # sites at lo + spacing * i <= hi; the tolerance keeps a lattice that fills the region exactly
    fit = np.floor(np.minimum((hi - lo) / spacing, 2.0 ** 40) * (1 + 1e-9) + 1e-9).astype(np.int64) + 1
    if np.any((need > fit) & closed):
        have = "x".join(str(int(x)) for x in fit)
        raise SceneError(src, "particles", "count",
                         f"{n} lattice sites ({need[0]}x{need[1]}x{need[2]} at spacing {spacing:g}) do not fit "
                         f"the start region {lo.tolist()}..{hi.tolist()}, which holds {have} = "
                         f"{int(np.prod(fit))} sites; lower count or spacing, or enlarge the box")


def check_particle_precision(sc, precision):
    """The mass (given or from the density) and the contact distance must be normal numbers of
    the run's float type: one that underflows makes 1/m or d^2 infinite and the run NaN."""
    from ..scene import _float_problem
    p = sc["particles"]
    r = p["radius"]
    if p.get("mass") is None:
        density = p.get("density") if p.get("density") is not None else 1.0
        problem = _float_problem(density * 4.0 / 3.0 * math.pi * r ** 3, precision)
        if problem:
            raise SceneError(sc.source, "particles", "density" if p.get("density") is not None else "radius",
                             f"the mass density * 4/3 pi r^3 = {problem}")
    problem = _float_problem((2 * r) ** 2, precision)
    if problem:
        raise SceneError(sc.source, "particles", "radius", f"the squared contact distance (2r)^2 = {problem}")


def check_radius_fits(sc):
    p, box = sc["particles"], sc["box"]
    ext = box["hi"] - box["lo"]
    if p["radius"] * 2 > ext.min():
        raise SceneError(sc.source, "particles", "radius", f"{p['radius']:g} does not fit the box")


def initial_particles(scene, spheres=False):
    """Host arrays ``(pos (n,3), vel (n,3), radius (n,), mass (n,), ids (n,))`` for a scene.

    ``spheres``: solid spheres (DEM): ``init = "random"`` places them without overlap
    (unless ``overlap = "allow"``)
    (random sequential addition, :func:`particlesim.models.dem.insertion.random_start`; a
    sphere whose plain random place is free keeps it)."""
    p, box, seed = scene["particles"], scene["box"], scene["scene"]["seed"]
    n, r = p["count"], p["radius"]
    ids = np.arange(n, dtype=np.int64)
    lo = p["region_lo"] if p["region_lo"] is not None else box["lo"] + r
    hi = p["region_hi"] if p["region_hi"] is not None else box["hi"] - r
    if n == 0:
        pos = np.zeros((0, 3))
    elif p["init"] == "explicit":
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
    elif p["init"] == "fcc":
        from .dem.insertion import fcc_start
        spacing = _spacing(p)
        # the largest jitter that cannot close a gap: two sites move 2 sqrt(3) jitter closer at most
        safe = max(0.0, (spacing - 2 * r) / (2 * math.sqrt(3.0)))
        jitter = p["jitter"] if p["jitter"] is not None else min(0.01 * r, safe)
        pos = fcc_start(scene.source, n, r, lo, hi, spacing, jitter, seed, ids)
    elif spheres and p.get("overlap", "reject") == "reject":  # random, uniform, no two spheres overlapping
        from .dem.insertion import random_start
        pos = random_start(scene.source, n, r, lo, hi, box, seed, ids)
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


def check_periodic_reach(sc, reach, what, axes=3):
    """A periodic axis must be at least twice the neighbour reach (``reach``: cutoff + skin,
    length units), or a particle would meet its own image; ``axes``: 2 for a 2-D model (z
    is not a neighbour axis). Raises a SceneError naming ``[box]`` and ``what`` set the reach."""
    box = sc["box"]
    ext = box["hi"] - box["lo"]
    for a in range(axes):
        if box["boundary"][a] == "periodic" and ext[a] < 2 * reach * (1 - 1e-12):
            raise SceneError(sc.source, "box", "hi", f"the periodic {'xyz'[a]} axis is {ext[a]:g} long, shorter "
                                                     f"than twice the neighbour reach {reach:g} ({what}); "
                                                     "enlarge the box or shorten the reach")
