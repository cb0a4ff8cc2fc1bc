"""Sphere insertion without overlap: random sequential addition, FCC sites, the pour emitter,
and the overlap report of a start.

Everything here runs on the host, before a step or between two steps: insertion is
sequential by nature (a sphere is accepted if it misses every sphere accepted before it), so
it is one compiled host loop over a hashed cell grid (cells at least one diameter wide, so
a sphere's possible contacts lie in its 27 cells), O(n) in time and memory however large the
box: the cells are keys of an open-addressing hash table sized with the sphere count, never
an array over the box.

Randomness is the counter-based generator of :mod:`particlesim.rng`, keyed on the sphere's
(id or birth number, attempt), so a start or a pour is the same on every backend and for
every MPI rank count.

``[[pour]]`` (LAMMPS ``fix pour``): spheres are born over time in a region, each at a random
place that overlaps no sphere there (existing ones or ones born before it); a sphere that
finds no place in ``attempts`` tries waits for the next insertion step. Under MPI every rank
gathers the spheres near the region (a small set: the region is the pour's mouth), makes
the same decisions, creates its share ``ctx.share(m)`` of the accepted births, and the next
pair pass migrates each birth to the rank that owns its position; ids come from one counter
``next_id``, the same on every rank, so the union over the ranks is the serial set.
"""
import math
import sys
import warnings

import numpy as np
from numba import njit

from ... import rng
from ...scene import SceneError, integer, nonneg, positive, vec3

#: rng purpose codes of the insertion draws (apart from rng.POSITION, which the first
#: attempt of ``init = "random"`` uses, so that a start without overlaps is the old one)
PURPOSE_RANDOM_RETRY = 41
PURPOSE_FCC_SUBSET = 42
PURPOSE_POUR = 43

#: random sequential addition of equal spheres jams at a volume fraction 0.3841 in 3-D
#: (Torquato, Uche & Stillinger 2006) and an area fraction 0.5472 in 2-D (Hinrichsen, Feder
#: & Jossang 1986); close to it each new sphere needs very many tries, so a random start is
#: refused above these fractions of the start region's volume (area for a flat region)
RANDOM_LIMIT = {3: 0.25, 2: 0.35}
RSA_JAMMING = {3: 0.3841, 2: 0.5472}
#: rounds of tries over the spheres not yet placed before ``init = "random"`` gives up
RANDOM_ROUNDS = 200
#: the densest packing, FCC: pi / sqrt(18)
FCC_PACKING = math.pi / math.sqrt(18.0)
#: overlaps below this fraction of a diameter are not reported (the lattice start's jitter
#: of 1 % of a radius overlaps neighbours by at most 1 % of a diameter)
OVERLAP_TOLERANCE = 0.01


class OverlapWarning(UserWarning):
    """A start in which spheres overlap: the contact springs release the stored energy in the
    first steps."""


# -- the hashed cell grid (host, compiled) -------------------------------------------------------
@njit(cache=True)
def _axis_cell(x, lo, inv, nc, periodic):
    k = int(math.floor((x - lo) * inv))
    if periodic:
        return k % nc
    return min(max(k, 0), nc - 1)


@njit(cache=True)
def _slot(keys, key):
    """The hash-table slot of ``key``: its own, or the empty one where it would go."""
    mask = keys.shape[0] - 1
    h = (key * 0x9E3779B97F4A7C15) & 0x7FFFFFFFFFFFFFFF
    s = h & mask
    while keys[s] != -1 and keys[s] != key:
        s = (s + 1) & mask
    return s


@njit(cache=True)
def _insert(keys, heads, nxt, pts, i, lo, inv, nc, periodic):
    cx = _axis_cell(pts[i, 0], lo[0], inv[0], nc[0], periodic[0])
    cy = _axis_cell(pts[i, 1], lo[1], inv[1], nc[1], periodic[1])
    cz = _axis_cell(pts[i, 2], lo[2], inv[2], nc[2], periodic[2])
    key = (cx * nc[1] + cy) * nc[2] + cz
    s = _slot(keys, key)
    if keys[s] == -1:
        keys[s] = key
        heads[s] = -1
    nxt[i] = heads[s]
    heads[s] = i


@njit(cache=True)
def _near_axis(c, d, nc, periodic):
    """Cell c + d along an axis, wrapped on a periodic one; -1 past a closed end."""
    k = c + d
    if periodic:
        return k % nc
    return k if 0 <= k < nc else -1


@njit(cache=True)
def _near_slots(x0, x1, x2, keys, lo, inv, nc, periodic, slots):
    """The filled hash slots of the (up to 27) cells around ``x``, each once (a periodic axis
    of one or two cells reaches the same cell twice); returns their number."""
    cx = _axis_cell(x0, lo[0], inv[0], nc[0], periodic[0])
    cy = _axis_cell(x1, lo[1], inv[1], nc[1], periodic[1])
    cz = _axis_cell(x2, lo[2], inv[2], nc[2], periodic[2])
    m = 0
    for dx in range(-1, 2):
        ax = _near_axis(cx, dx, nc[0], periodic[0])
        if ax < 0:
            continue
        for dy in range(-1, 2):
            ay = _near_axis(cy, dy, nc[1], periodic[1])
            if ay < 0:
                continue
            for dz in range(-1, 2):
                az = _near_axis(cz, dz, nc[2], periodic[2])
                if az < 0:
                    continue
                s = _slot(keys, (ax * nc[1] + ay) * nc[2] + az)
                if keys[s] == -1:
                    continue
                seen = False
                for q in range(m):
                    if slots[q] == s:
                        seen = True
                if not seen:
                    slots[m] = s
                    m += 1
    return m


@njit(cache=True)
def _dist2(x0, x1, x2, pts, j, periodic, length):
    d2 = 0.0
    for a in range(3):
        d = (x0 if a == 0 else (x1 if a == 1 else x2)) - pts[j, a]
        if periodic[a]:
            d -= length[a] * np.rint(d / length[a])
        d2 += d * d
    return d2


@njit(cache=True)
def _nearest(x0, x1, x2, pts, keys, heads, nxt, lo, inv, nc, periodic, length, skip, slots):
    """The smallest squared distance from ``x`` to a sphere in the grid (its 27 cells; 1e300
    if none), minimum image on periodic axes; sphere ``skip`` is left out."""
    m = _near_slots(x0, x1, x2, keys, lo, inv, nc, periodic, slots)
    best = 1e300
    for q in range(m):
        j = heads[slots[q]]
        while j >= 0:
            if j != skip:
                best = min(best, _dist2(x0, x1, x2, pts, j, periodic, length))
            j = nxt[j]
    return best


class CellHash:
    """The accepted spheres of an insertion, hashed into cells at least ``diameter`` wide over
    the box (``lo``, ``hi``, ``periodic`` per axis); room for ``capacity`` spheres."""

    def __init__(self, lo, hi, periodic, diameter, capacity):
        self.lo = np.asarray(lo, np.float64)
        self.length = np.asarray(hi, np.float64) - self.lo
        self.periodic = np.asarray(periodic, np.bool_)
        # cells at least one diameter wide, at most 2^20 per axis (the key stays in 63 bits)
        self.nc = np.clip(np.floor(self.length / diameter), 1, 2 ** 20).astype(np.int64)
        self.inv = self.nc / self.length
        size = 1 << max(4, int(2 * max(capacity, 1)).bit_length())
        self.keys = np.full(size, -1, np.int64)
        self.heads = np.full(size, -1, np.int64)
        self.pts = np.zeros((max(capacity, 1), 3))
        self.nxt = np.full(max(capacity, 1), -1, np.int64)
        self.n = 0

    def add(self, pts):
        """Hash the spheres ``pts`` ((m, 3)) in."""
        pts = np.asarray(pts, np.float64).reshape(-1, 3)
        _add_all(pts, self.pts, self.n, self.keys, self.heads, self.nxt, self.lo, self.inv, self.nc,
                 self.periodic)
        self.n += len(pts)

    def place(self, cand, diameter, tries):
        """Random sequential addition: candidate ``cand[k, t]`` ((m, tries, 3)) is sphere k's
        try t; sphere k takes its first try that is at least ``diameter`` from every sphere
        accepted so far (those before k included). Returns (m,) the try taken, -1 for none."""
        taken = np.full(cand.shape[0], -1, np.int64)
        _place(cand, diameter * diameter, self.pts, self.nxt, self.keys, self.heads, self.lo, self.inv,
               self.nc, self.periodic, self.length, self.n, taken)
        self.n += int(np.count_nonzero(taken >= 0))
        return taken


@njit(cache=True)
def _add_all(src, pts, n0, keys, heads, nxt, lo, inv, nc, periodic):
    for k in range(src.shape[0]):
        pts[n0 + k] = src[k]
        _insert(keys, heads, nxt, pts, n0 + k, lo, inv, nc, periodic)


@njit(cache=True)
def _place(cand, d2min, pts, nxt, keys, heads, lo, inv, nc, periodic, length, n0, taken):
    slots = np.empty(27, np.int64)
    n = n0
    for k in range(cand.shape[0]):
        for t in range(cand.shape[1]):
            x0, x1, x2 = cand[k, t, 0], cand[k, t, 1], cand[k, t, 2]
            if _nearest(x0, x1, x2, pts, keys, heads, nxt, lo, inv, nc, periodic, length, -1, slots) >= d2min:
                pts[n, 0], pts[n, 1], pts[n, 2] = x0, x1, x2
                _insert(keys, heads, nxt, pts, n, lo, inv, nc, periodic)
                n += 1
                taken[k] = t
                break


@njit(cache=True)
def _overlaps(pts, keys, heads, nxt, lo, inv, nc, periodic, length, nearest):
    slots = np.empty(27, np.int64)
    for i in range(pts.shape[0]):
        nearest[i] = _nearest(pts[i, 0], pts[i, 1], pts[i, 2], pts, keys, heads, nxt, lo, inv, nc, periodic,
                              length, i, slots)


@njit(cache=True)
def _pair_count(pts, d2lim, keys, heads, nxt, lo, inv, nc, periodic, length):
    """Pairs (i < j) closer than sqrt(d2lim)."""
    slots = np.empty(27, np.int64)
    count = 0
    for i in range(pts.shape[0]):
        m = _near_slots(pts[i, 0], pts[i, 1], pts[i, 2], keys, lo, inv, nc, periodic, slots)
        for q in range(m):
            j = heads[slots[q]]
            while j >= 0:
                if j > i and _dist2(pts[i, 0], pts[i, 1], pts[i, 2], pts, j, periodic, length) < d2lim:
                    count += 1
                j = nxt[j]
    return count


def overlap_report(pos, radius, lo, hi, periodic, tolerance=OVERLAP_TOLERANCE):
    """``(pairs, worst)`` of equal spheres at ``pos`` ((n, 3)) of radius ``radius`` in the box
    ``lo .. hi``: the number of pairs that overlap by more than ``tolerance`` diameters, and
    the deepest overlap (2r - d) / 2r of any pair (0 when none overlaps)."""
    pos = np.ascontiguousarray(pos, np.float64)
    n = len(pos)
    if n < 2:
        return 0, 0.0
    d = 2.0 * radius
    g = CellHash(lo, hi, periodic, d, n)
    g.add(pos)
    nearest = np.empty(n)
    _overlaps(pos, g.keys, g.heads, g.nxt, g.lo, g.inv, g.nc, g.periodic, g.length, nearest)
    worst = max(0.0, 1.0 - math.sqrt(float(nearest.min())) / d)
    if worst <= tolerance:
        return 0, worst
    lim = (d * (1.0 - tolerance)) ** 2
    return int(_pair_count(pos, lim, g.keys, g.heads, g.nxt, g.lo, g.inv, g.nc, g.periodic, g.length)), worst


def _is_root():
    """Rank 0 of an MPI job (or no MPI): the process that speaks for the job."""
    mpi = sys.modules.get("mpi4py.MPI")
    return mpi is None or mpi.COMM_WORLD.rank == 0


def warn_overlaps(source, pos, radius, box, how):
    """Warn (:class:`OverlapWarning`, once per job) when a start's spheres overlap; ``how``
    names the start (``"init = 'explicit'"``). Returns ``(pairs, worst)``."""
    periodic = [b == "periodic" for b in box["boundary"]]
    pairs, worst = overlap_report(pos, radius, box["lo"], box["hi"], periodic)
    if pairs and _is_root():
        warnings.warn(f"{source}: [particles] {how}: {pairs} pairs of spheres overlap at the start "
                      f"(deepest {worst:.3g} diameters, centres {1 - worst:.3g} diameters apart); "
                      "the contacts release that energy in the first steps. Use init = 'random' "
                      "with overlap = 'reject' or init = 'fcc', or spread the positions",
                      OverlapWarning, stacklevel=3)
    return pairs, worst


# -- starts ------------------------------------------------------------------------------------
def region_fraction(n, radius, lo, hi):
    """``(fraction, dims)``: the volume (area) the spheres take of the start region - the
    centres' region ``lo .. hi`` grown by a radius on every side; a flat axis (hi = lo) makes
    it a 2-D packing of discs."""
    ext = np.asarray(hi, float) - np.asarray(lo, float)
    flat = ext <= 0
    if np.count_nonzero(flat) >= 2:
        return math.inf, 1
    dims = 2 if np.any(flat) else 3
    size = np.where(flat, 1.0, ext + 2 * radius)
    each = math.pi * radius ** 2 if dims == 2 else 4.0 / 3.0 * math.pi * radius ** 3
    return n * each / float(np.prod(size)), dims


def random_start(source, n, radius, lo, hi, box, seed, ids):
    """``init = "random"`` for spheres: (n, 3) centres uniform in ``lo .. hi`` that overlap
    no other (random sequential addition). Sphere k's first try is the plain random start's
    draw (rng.POSITION, so a start without overlaps is unchanged); the spheres still unplaced
    retry in rounds, in id order. A count the region cannot hold raises a SceneError naming
    ``[particles] count``."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    frac, dims = region_fraction(n, radius, lo, hi)
    limit = RANDOM_LIMIT.get(dims, 0.0)
    if frac > limit:
        raise SceneError(source, "particles", "count", _too_dense(n, radius, frac, dims, limit))
    ids = np.asarray(ids, np.int64)
    periodic = [b == "periodic" for b in box["boundary"]]
    g = CellHash(box["lo"], box["hi"], periodic, 2 * radius, n)
    pos = np.empty((n, 3))
    pending = np.arange(n)
    for a in range(RANDOM_ROUNDS):
        if a == 0:
            u = np.stack([rng.uniform(seed, ids, rng.POSITION, lane=x) for x in range(3)], axis=1)[:, None, :]
        else:
            # the fewer spheres are left, the more tries each gets per round (at least 2^16
            # candidates a round): the last few of a dense start find their rare free places
            # in a few rounds
            tries = int(np.clip((1 << 16) // len(pending), 1, 1 << 16))
            ident = (ids[pending][:, None] + (np.arange(tries, dtype=np.int64) << 38)).ravel()
            u = np.stack([rng.uniform(seed, ident, PURPOSE_RANDOM_RETRY, a, x) for x in range(3)],
                         axis=1).reshape(len(pending), tries, 3)
        cand = lo + u * (hi - lo)
        taken = g.place(cand, 2 * radius, cand.shape[1])
        ok = np.nonzero(taken >= 0)[0]
        pos[pending[ok]] = cand[ok, taken[ok]]
        pending = pending[taken < 0]
        if not len(pending):
            return pos
    raise SceneError(source, "particles", "count",
                     _too_dense(n, radius, frac, dims, limit, f"{len(pending)} found no free place in "
                                                            f"{RANDOM_ROUNDS} rounds of tries"))


def _too_dense(n, radius, frac, dims, limit, why=None):
    what = "volume" if dims == 3 else "area"
    why = f"{why}; " if why else ""
    return (f"{n} spheres of radius {radius:g} take {100 * frac:.1f} % of the start region's {what}; "
            f"{why}init = 'random' places spheres without overlap up to {100 * limit:.0f} % (random "
            f"sequential addition jams at {100 * RSA_JAMMING.get(dims, 0):.1f} % in {dims}-D): lower "
            f"count, enlarge the region, use init = 'fcc' (up to {100 * FCC_PACKING:.0f} %), or allow "
            "overlaps (overlap = 'allow')")


def fcc_sites(lo, hi, spacing):
    """Face-centred cubic sites (nearest neighbours ``spacing`` apart) in ``lo .. hi``,
    (m, 3), ordered x fastest then y then z; the cubic cell is spacing * sqrt(2)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    a = spacing * math.sqrt(2.0)
    eps = 1e-9 * max(spacing, float(np.max(np.abs(hi - lo))))
    basis = np.array([[0, 0, 0], [0, 0.5, 0.5], [0.5, 0, 0.5], [0.5, 0.5, 0]]) * a
    m = np.floor((hi - lo + eps) / a).astype(np.int64) + 1
    grid = np.stack(np.meshgrid(*[np.arange(k) for k in m], indexing="ij"), axis=-1).reshape(-1, 3) * a
    pts = (grid[:, None, :] + basis[None, :, :]).reshape(-1, 3) + lo
    keep = np.all(pts <= hi + eps, axis=1)
    pts = pts[keep]
    order = np.lexsort((pts[:, 0], pts[:, 1], pts[:, 2]))
    return pts[order]


def fcc_start(source, n, radius, lo, hi, spacing, jitter, seed, ids):
    """``init = "fcc"``: n of the FCC sites in ``lo .. hi`` (all of them when n equals the
    site count, else a random subset kept in site order), each jittered by at most
    ``jitter`` per axis. With spacing >= 2r + 2 sqrt(3) jitter no two spheres overlap."""
    sites = fcc_sites(lo, hi, spacing)
    if n > len(sites):
        frac, dims = region_fraction(n, radius, lo, hi)
        raise SceneError(source, "particles", "count",
                         f"{n} spheres do not fit the {len(sites)} FCC sites (spacing {spacing:g}) of the start "
                         f"region {np.asarray(lo).tolist()}..{np.asarray(hi).tolist()} ({100 * frac:.1f} % of its "
                         f"volume asked, FCC holds at most {100 * FCC_PACKING:.0f} % and less in a small "
                         "region); lower count or spacing, or enlarge the region")
    if n < len(sites):
        key = rng.bits(seed, np.arange(len(sites), dtype=np.int64), PURPOSE_FCC_SUBSET)
        sites = sites[np.sort(np.argsort(key, kind="stable")[:n])]
    ids = np.asarray(ids, np.int64)
    if jitter:
        u = np.stack([rng.uniform(seed, ids, rng.JITTER, lane=a) for a in range(3)], axis=1)
        sites = sites + (2 * u - 1) * jitter
    return sites


# -- the pour emitter --------------------------------------------------------------------------
POUR = {
    "region_lo": (vec3, None),
    "region_hi": (vec3, None),
    "count": (integer(1), None),
    "rate": (positive, None),
    "start": (nonneg, 0.0),
    "every": (integer(1), 1),
    "attempts": (integer(1), 20),
    "velocity": (vec3, [0.0, 0.0, 0.0]),
}

#: one line per ``[[pour]]`` key (units: the scene's)
POUR_HELP = {
    "region_lo": "lower corner of the region the spheres' centres are born in (required)",
    "region_hi": "upper corner of that region (required; inside the box on closed axes)",
    "count": "spheres to pour in all (required)",
    "rate": "spheres born per unit time (default: as many as fit at each insertion step)",
    "start": "time of the first insertion",
    "every": "steps between insertion steps",
    "attempts": "random places tried per sphere per insertion step before it waits for the next one",
    "velocity": "velocity of a sphere at birth",
}


def check_pours(sc, radius):
    """Cross-checks of the ``[[pour]]`` entries (raise SceneError naming entry and key)."""
    box = sc["box"]
    closed = np.array([b != "open" for b in box["boundary"]])
    for k, p in enumerate(sc["pour"]):
        where = f"pour #{k}"
        for key in ("region_lo", "region_hi", "count"):
            if p[key] is None:
                raise SceneError(sc.source, where, key, "is required")
        lo, hi = p["region_lo"], p["region_hi"]
        if np.any(hi < lo):
            raise SceneError(sc.source, where, "region_hi", f"{hi.tolist()} must be >= region_lo {lo.tolist()} "
                                                           "on every axis")
        for key, v in (("region_lo", lo), ("region_hi", hi)):
            if np.any(((v - radius < box["lo"] - 1e-12) | (v + radius > box["hi"] + 1e-12)) & closed):
                raise SceneError(sc.source, where, key, f"{v.tolist()} puts spheres of radius {radius:g} "
                                                        f"through a wall of the box (lo={box['lo'].tolist()}, "
                                                        f"hi={box['hi'].tolist()})")
        frac, dims = region_fraction(1, radius, lo, hi)
        if dims < 2:
            raise SceneError(sc.source, where, "region_hi", "the region is a line or a point: give it an area "
                                                            "or a volume")


class Pour:
    """The ``[[pour]]`` emitters of a DEM run: which spheres are born at a step, and where.

    ``born[e]``: spheres emitter e has inserted so far; ``next_id``: the id of the next birth
    (one counter for every emitter, the same on every rank). Both are checkpointed.
    """

    def __init__(self, entries, radius, box, seed, next_id):
        self.entries = list(entries)
        self.radius = float(radius)
        self.box = box
        self.periodic = [b == "periodic" for b in box["boundary"]]
        self.seed = int(seed)
        self.born = np.zeros(len(self.entries), np.int64)
        self.next_id = int(next_id)

    @property
    def total(self):
        return int(sum(p["count"] for p in self.entries))

    @property
    def done(self):
        return bool(np.all(self.born >= [p["count"] for p in self.entries]))

    def due(self, step, dt):
        """Spheres each emitter wants to add at ``step`` (0 between its insertion steps)."""
        want = np.zeros(len(self.entries), np.int64)
        t = step * dt
        for e, p in enumerate(self.entries):
            if self.born[e] >= p["count"] or t < p["start"] - 1e-12 * max(1.0, t) or step % p["every"]:
                continue
            if p["rate"] is None:
                target = p["count"]
            else:
                # the births due by the end of this insertion interval
                target = min(p["count"], int(math.floor(p["rate"] * (t - p["start"] + p["every"] * dt) + 1e-9)))
            want[e] = max(0, target - int(self.born[e]))
        return want

    def near(self, e, pad):
        """The box ``lo .. hi`` around emitter e's region, grown by ``pad``."""
        p = self.entries[e]
        return p["region_lo"] - pad, p["region_hi"] + pad

    def births(self, step, dt, existing):
        """The spheres born at ``step``: ``(pos (m, 3), vel (m, 3), ids (m,))``, in birth order.

        ``existing(lo, hi)``: (k, 3) centres of every sphere now in the run within ``lo .. hi``
        (all ranks'). Each emitter's due spheres take, in birth order, their first try that
        misses the existing spheres and the ones born before them; the first one to find no
        place ends the emitter's births for this step (it retries at the next insertion step)."""
        want = self.due(step, dt)
        if not np.any(want):
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64)
        d = 2 * self.radius
        pos, vel = [], []
        got = None
        for e, p in enumerate(self.entries):
            m = int(want[e])
            if not m:
                continue
            lo, hi = self.near(e, d)
            old = existing(lo, hi)
            if got is not None and len(got):
                old = np.concatenate([old, got])
            g = CellHash(self.box["lo"], self.box["hi"], self.periodic, d, len(old) + m)
            g.add(old)
            tries = int(p["attempts"])
            # birth b of emitter e, try t: counter (e, b), step, lanes 3 t .. 3 t + 2
            ident = (np.int64(e) << 40) + self.born[e] + np.arange(m, dtype=np.int64)
            u = np.stack([np.stack([rng.uniform(self.seed, ident, PURPOSE_POUR, step, 3 * t + a)
                                    for a in range(3)], axis=1) for t in range(tries)], axis=1)
            cand = p["region_lo"] + u * (p["region_hi"] - p["region_lo"])
            taken = g.place(cand, d, tries)
            miss = np.nonzero(taken < 0)[0]
            k = int(miss[0]) if len(miss) else m
            new = cand[np.arange(k), taken[:k]]
            pos.append(new)
            vel.append(np.tile(p["velocity"], (k, 1)))
            got = new if got is None else np.concatenate([got, new])
            self.born[e] += k
        pos, vel = np.concatenate(pos), np.concatenate(vel)
        ids = self.next_id + np.arange(len(pos), dtype=np.int64)
        self.next_id += len(pos)
        return pos, vel, ids
