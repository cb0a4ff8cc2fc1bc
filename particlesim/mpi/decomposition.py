"""Slabs: the cut of the box into P slabs along one axis, and their load balancing.

Slab boundaries lie on the *global* cell lattice of the serial grid along the slab axis
(cells of width ``w = L / g`` with ``g = floor(L / cutoff)``): rank ``r`` owns global cells
``[bounds[r], bounds[r+1])``, i.e. the half-open interval ``[lo + bounds[r] w, lo + bounds[r+1] w)``.
Ownership is decided with the serial grid's own cell formula (same origin, same inverse
width, same clamping), so every cell is entirely owned by one rank. A rank builds the
serial grid's lattice (same origin, cells, periodic axes and minimum images) over its owned
particles plus the ghosts of the ``layers`` cells beyond each face; all other cells are
empty. It therefore sees, for each owned particle, exactly the neighbours the serial grid
sees, cell by cell in the serial order, with each cell's particles in id order: the force
on a particle is the same floating-point sum as in the serial run (bitwise), and ghosts
across a periodic boundary need no shift (the grid's minimum image handles them as in
the serial run).

Load balancing follows LAMMPS ``balance shift``: from the global histogram of particles
per cell, each boundary moves toward the position that splits the count evenly, at most
half-way to its neighbouring boundaries per iteration, until max/average is below the
threshold or the iterations run out; every slab stays at least ``min_cells`` cells (at
least one cutoff) thick.
"""
import numpy as np

AXES = {"x": 0, "y": 1, "z": 2}


class DecompositionError(ValueError):
    """The box cannot be cut as asked (too many ranks for the cutoff, bad axis ...)."""


def choose_axis(box_lo, box_hi, setting="longest"):
    """The slab axis: 'x', 'y', 'z' or 'longest' (ties go to the last axis, z before y before x:
    with the linear cell hash z is the slowest cell coordinate, so a slab is one block of cells)."""
    if setting in AXES:
        return AXES[setting]
    if setting != "longest":
        raise DecompositionError(f"[mpi] axis must be 'longest', 'x', 'y' or 'z', not {setting!r}")
    ext = np.asarray(box_hi, float) - np.asarray(box_lo, float)
    return int(2 - np.argmax(ext[::-1]))


def uniform_bounds(g, size):
    """Equal-thickness slabs: ``bounds[k] = round(k g / P)``."""
    return np.array([(k * g) // size if k < size else g for k in range(size + 1)], np.int64)


def imbalance(counts):
    """max / average of the per-rank counts (1.0 for an empty system)."""
    counts = np.asarray(counts, np.float64)
    tot = counts.sum()
    return float(counts.max() * len(counts) / tot) if tot > 0 else 1.0


def slab_counts(hist, bounds):
    cum = np.concatenate([[0], np.cumsum(hist, dtype=np.int64)])
    return cum[bounds[1:]] - cum[bounds[:-1]]


def _enforce_min(b, min_cells):
    p = len(b) - 1
    for k in range(1, p):
        b[k] = max(b[k], b[k - 1] + min_cells)
    for k in range(p - 1, 0, -1):
        b[k] = min(b[k], b[k + 1] - min_cells)
    return b


def balance_shift(hist, bounds, min_cells=1, threshold=1.05, iterations=20):
    """New slab boundaries for the per-cell particle histogram ``hist`` (LAMMPS ``balance shift``).

    Deterministic (integer arithmetic on a histogram every rank holds), so every rank computes
    the same boundaries. Returns ``bounds`` unchanged when already balanced.
    """
    hist = np.asarray(hist, np.int64)
    b = np.array(bounds, np.int64)
    p = len(b) - 1
    g = len(hist)
    if p == 1:
        return b
    if g < p * min_cells:
        raise DecompositionError(f"{g} cells cannot hold {p} slabs of {min_cells} cells")
    cum = np.concatenate([[0], np.cumsum(hist)])
    total = int(cum[-1])
    if total == 0:
        return b
    for _ in range(iterations):
        if imbalance(slab_counts(hist, b)) <= threshold:
            break
        new = b.copy()
        for k in range(1, p):
            target = k * total / p
            # the cell boundary whose cumulative count is nearest the even split
            c = int(np.searchsorted(cum, target))
            if c > 0 and (c > g or abs(cum[c - 1] - target) <= abs(cum[c] - target)):
                c -= 1
            # bounded move: at most half-way to the neighbouring boundaries
            lo = b[k] - (b[k] - b[k - 1]) // 2
            hi = b[k] + (b[k + 1] - b[k]) // 2
            new[k] = min(max(c, lo), hi)
        new = _enforce_min(new, min_cells)
        if np.array_equal(new, b):
            break
        b = new
    return b


class SlabDecomposition:
    """P slabs of the global cell lattice along ``axis``.

    Parameters
    ----------
    box_lo, box_hi : (3,) box corners
    axis : int
    g : int, global cells along the axis
    size, rank : the communicator's
    periodic : bool, the box is periodic along the axis
    layers : int, ghost cell layers on each side (cells within the cutoff plus skin)
    bounds : optional (size+1,) int slab boundaries in cells (default: equal slabs)
    """

    def __init__(self, box_lo, box_hi, axis, g, size, rank, periodic, layers, bounds=None):
        self.lo = np.asarray(box_lo, np.float64)
        self.hi = np.asarray(box_hi, np.float64)
        self.axis, self.g, self.size, self.rank = int(axis), int(g), int(size), int(rank)
        self.periodic = bool(periodic)
        self.layers = int(layers)
        self.min_cells = max(1, self.layers)
        self.length = float(self.hi[self.axis] - self.lo[self.axis])
        self.width = self.length / self.g
        if self.g < self.size * self.min_cells:
            raise DecompositionError(
                f"the box is {self.g} cells of {self.width:g} (>= one interaction range) long along "
                f"{'xyz'[self.axis]}; {self.size} ranks need at least {self.size * self.min_cells} "
                f"(each slab at least {self.min_cells} cell(s) thick, so that a halo never reaches past "
                f"the neighbouring slab): run with at most {self.g // self.min_cells} ranks or cut "
                f"along a longer axis ([mpi] axis)")
        self.set_bounds(uniform_bounds(self.g, self.size) if bounds is None else bounds)

    def set_bounds(self, bounds):
        b = np.asarray(bounds, np.int64)
        if len(b) != self.size + 1 or b[0] != 0 or b[-1] != self.g or np.any(np.diff(b) < self.min_cells):
            raise DecompositionError(f"bad slab bounds {b.tolist()} for {self.g} cells, {self.size} ranks, "
                                     f"minimum {self.min_cells} cells per slab")
        self.bounds = b
        self.cell_owner = np.repeat(np.arange(self.size, dtype=np.int64), np.diff(b))

    # -- neighbours --------------------------------------------------------------------------
    @property
    def ring(self):
        return self.periodic and self.size > 1

    def neighbour(self, side):
        """The rank on the ``side`` (-1 left, +1 right), or None past a non-periodic wall."""
        r = self.rank + side
        if 0 <= r < self.size:
            return r
        if self.ring:
            return r % self.size
        return None

    def cells(self, rank=None):
        r = self.rank if rank is None else rank
        return int(self.bounds[r]), int(self.bounds[r + 1])

    def slab(self, rank=None):
        """The owned interval ``[lo, hi)`` along the axis (length units)."""
        c0, c1 = self.cells(rank)
        a = self.lo[self.axis]
        return a + c0 * self.width, a + c1 * self.width

    def ghost_send_cells(self, side):
        """Cells of this rank sent as ghosts to the ``side`` neighbour: ``[lo, hi)``."""
        c0, c1 = self.cells()
        if side < 0:
            return c0, min(c1, c0 + self.layers)
        return max(c0, c1 - self.layers), c1

    def owner_of(self, coord):
        """Host helper: the ranks owning coordinates along the axis (serial-grid cell formula, clamped)."""
        f = (np.asarray(coord, np.float64) - self.lo[self.axis]) * (self.g / self.length)
        c = np.clip(np.nan_to_num(np.floor(f), nan=0.0), 0, self.g - 1).astype(np.int64)
        return self.cell_owner[c]
