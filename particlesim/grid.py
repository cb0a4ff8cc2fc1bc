"""The uniform grid: cell layout, the sort build and the atomic build, behind one view.

Both builds give the neighbour loop (:mod:`particlesim.kernels.neighbours`) the same view
``(grid, order, data)``:

* ``grid`` - the build's cell table (``(cell_start, cell_end)`` or ``(counts, slots, M)``),
* ``order`` - for each iteration entry, its index in the state arrays,
* ``data`` - the per-particle arrays the model reads (sorted copies for the sort build,
  the state arrays themselves for the atomic build).

Cells are at least ``cutoff`` wide on every axis, and any number of cells per axis works.
Particles outside the grid go to the nearest edge cell (never a wrong neighbour set, never
an out-of-bounds read).
"""
import math
import warnings

import numpy as np

from .radix import RadixSorter

GRID_BUILDS = ("sort", "atomic")
HASHES = ("linear", "morton")


def grid_bindings(build, hash_kind, periodic=(True, True, True)):
    """The algorithm-name bindings a grid build, hash and boundary need in a KernelSet."""
    if build not in GRID_BUILDS:
        raise ValueError(f"grid must be one of {GRID_BUILDS}, not {build!r}")
    if hash_kind not in HASHES:
        raise ValueError(f"hash must be one of {HASHES}, not {hash_kind!r}")
    p = "sort" if build == "sort" else "atomic"
    merge = "row_merge" if (build, hash_kind) == ("sort", "linear") else "no_row_merge"
    return {"cell_hash": f"{hash_kind}_hash", "grid_begin": f"{p}_begin", "grid_end": f"{p}_end",
            "grid_item": f"{p}_item", "grid_owner": f"{p}_owner", "grid_row_merge": merge,
            "grid_min_image": "min_image" if any(periodic) else "min_image_none",
            "pair_sum": "neighbour_sum", "grid_scan": "scan_entries"}


def _spread3(v):
    out = 0
    for b in range(10):
        out |= ((v >> b) & 1) << (3 * b)
    return out


class GridOverflow(RuntimeWarning):
    """The atomic table was too small for the densest cell and was regrown (or fell back to sorting)."""


class UniformGrid:
    """A uniform grid over the box ``[lo, hi]``.

    Parameters
    ----------
    backend : Backend
    kernel_set : callable ``kernel_set(bindings) -> KernelSet``; the grid asks for a set bound
        with :func:`grid_bindings` (plus whatever the caller adds for its model). The caller
        launches its neighbour kernels on ``grid.ks``, which changes if the atomic build
        falls back to sorting.
    lo, hi : (3,) float, the region the grid covers (length units)
    cutoff : float, the largest interaction distance (length units)
    periodic : (3,) bool
    build : 'sort' | 'atomic'
    hash_kind : 'linear' | 'morton'
    dtype : numpy float type of positions
    capacity : int, particle capacity
    max_per_cell : int, initial slots per cell for the atomic build
    x_split : int, cells per cutoff along x (1: cells at least a cutoff wide on every axis)
    """

    def __init__(self, backend, kernel_set, lo, hi, cutoff, periodic, build="sort", hash_kind="linear",
                 dtype=np.float64, capacity=1, max_per_cell=8, x_split=1):
        self.be = backend
        self._kernel_set = kernel_set
        self._periodic_any = bool(np.any(periodic))
        self.ks = kernel_set(grid_bindings(build, hash_kind, (self._periodic_any,)))
        self.build_kind, self.hash_kind = build, hash_kind
        lo = np.asarray(lo, np.float64)
        hi = np.asarray(hi, np.float64)
        ext = hi - lo
        if not (cutoff > 0):
            raise ValueError(f"grid cutoff must be positive, got {cutoff}")
        if np.any(ext <= 0):
            raise ValueError(f"grid extent must be positive on every axis, got lo={lo}, hi={hi}")
        periodic = np.asarray(periodic, bool)
        if np.any(periodic & (ext < 2 * cutoff)):
            raise ValueError("a periodic box must be at least twice the interaction cutoff along "
                             f"every periodic axis (extent {ext}, cutoff {cutoff})")
        dims = np.maximum(1, np.floor(ext / cutoff)).astype(np.int64)
        # thin cells along x: a particle's x run then covers only [x - cutoff, x + cutoff]
        # (2 + 1/m cutoffs instead of 3; the runs stay contiguous, the rows stay 9)
        x_split = int(x_split)
        if x_split < 1:
            raise ValueError(f"x_split must be a whole number >= 1, got {x_split}")
        dims[0] *= x_split
        if hash_kind == "morton" and np.any(dims > 1024):
            dims = np.minimum(dims, 1024)
        self.x_split = x_split
        self.dims = dims
        self.cell = ext / dims
        self.lo, self.hi, self.periodic, self.cutoff = lo, hi, periodic, float(cutoff)
        gp = np.concatenate([lo, 1.0 / self.cell, ext, [cutoff * cutoff, cutoff]])
        gi = np.concatenate([dims, periodic.astype(np.int64), [x_split]])
        self.gp = backend.asarray(gp, dtype)
        self.gi = backend.asarray(gi, np.int64)
        if hash_kind == "linear":
            self.n_hash = int(np.prod(dims))
        else:
            gx, gy, gz = (int(d) - 1 for d in dims)
            self.n_hash = (_spread3(gx) | (_spread3(gy) << 1) | (_spread3(gz) << 2)) + 1
        self.nbits = max(1, int(self.n_hash - 1).bit_length())
        self.max_per_cell = int(max_per_cell)
        self.capacity = 0
        self.regrows = 0
        self.fallbacks = 0
        self._view = (None, None)  # the last build's kind and permutation (for gather)
        self.builds = 0  # builds so far: a Verlet list on this grid knows when it was re-sorted
        self._alloc_cells()
        self.reserve(capacity)

    # -- storage ---------------------------------------------------------------------------
    def _alloc_cells(self):
        be = self.be
        self.cell_start = be.zeros(self.n_hash + 1, np.int32) if self.build_kind == "sort" else None
        self.counts = be.zeros(self.n_hash, np.int32) if self.build_kind == "atomic" else None
        self.slots = (be.zeros(self.n_hash * self.max_per_cell, np.int32)
                      if self.build_kind == "atomic" else None)
        self.overflow = be.zeros(1, np.int32)

    def reserve(self, capacity):
        capacity = max(int(capacity), 1)
        if capacity <= self.capacity:
            return
        self.capacity = capacity
        be = self.be
        self.keys = be.empty(capacity, np.int32)
        self.vals = be.empty(capacity, np.int32)
        self.sorter = RadixSorter(be, self.ks, capacity)
        self._sorted = {}

    def _scratch(self, name, like):
        """A reusable sorted copy of array ``like`` (shape (3, cap) or (cap,))."""
        a = self._sorted.get(name)
        if a is None or a.shape != like.shape or a.dtype != like.dtype:
            a = self.be.empty(like.shape, like.dtype)
            self._sorted[name] = a
        return a

    # -- builds ----------------------------------------------------------------------------
    def build(self, n, arrays, timer=None):
        """Build the grid over the first ``n`` particles.

        Parameters
        ----------
        n : int, live particle count
        arrays : dict name -> state array; the first must be the positions ``(3, cap)``.
            These are the arrays the model reads through the grid.
        timer : optional ``PhaseTimer``

        Returns
        -------
        (grid, order, data) : the view described in the module docstring.
        """
        self.reserve(n)
        self.builds += 1
        names = list(arrays)
        pos = arrays[names[0]]
        if self.build_kind == "atomic":
            view = self._build_atomic(n, pos, arrays, timer)
            if view is not None:
                return view
        return self._build_sort(n, pos, arrays, timer)

    def gather(self, n, arrays, timer=None):
        """The view's ``data`` for the current values of ``arrays``, in the last build's order
        (no hash, no sort): what a Verlet list reads between its builds. ``arrays`` as in
        :meth:`build`, with the same particles in the same slots as at that build."""
        kind, perm = self._view
        if kind is None:
            raise RuntimeError("UniformGrid.gather before any build")
        if kind == "atomic":
            return tuple(arrays.values())
        with self._phase(timer, "reorder"):
            return self._gather_arrays(self.ks, n, perm, arrays)

    def _gather_arrays(self, ks, n, perm, arrays):
        """The scratch copies of ``arrays`` in the order ``perm`` (tuple, in ``arrays`` order);
        two 3-vectors in a row share one launch."""
        items = list(arrays.items())
        data = [self._scratch(name, a) for name, a in items]
        k = 0
        while k < len(items):
            a = items[k][1]
            if (a.ndim == 2 and a.shape[0] == 3 and k + 1 < len(items) and items[k + 1][1].ndim == 2
                    and items[k + 1][1].shape[0] == 3 and items[k + 1][1].dtype == a.dtype):
                ks.launch("k_gather_vec2", n, perm, a, items[k + 1][1], data[k], data[k + 1])
                k += 2
                continue
            ks.launch("k_gather_vec" if a.ndim == 2 else "k_gather_scalar", n, perm, a, data[k])
            k += 1
        return tuple(data)

    def regather(self, n, arrays, timer=None):
        """The last build's view ``(grid, order, data)`` with ``data`` gathered from the current
        values of ``arrays`` (no hash, no sort): a later pass of the same step over the same
        particles in the same slots, such as the force pass after a density pass."""
        table, order = self._table
        return table, order, self.gather(n, arrays, timer)

    def _phase(self, timer, name):
        return timer.phase(name) if timer is not None else _NullPhase

    def _build_sort(self, n, pos, arrays, timer):
        ks = self.ks
        with self._phase(timer, "hash"):
            ks.launch("k_hash", n, pos, self.gp, self.gi, self.keys, self.vals)
        with self._phase(timer, "sort"):
            skeys, perm = self.sorter.sort(self.keys, self.vals, n, self.nbits)
        with self._phase(timer, "reorder"):
            start = self.cell_start
            ks.launch("k_cell_starts", n + 1, skeys, n, self.n_hash, start)
            data = list(self._gather_arrays(ks, n, perm, arrays))
        self.sorted_keys = skeys
        self._view = ("sort", perm)
        self._table = ((start,), perm)
        return (start,), perm, tuple(data)

    def _build_atomic(self, n, pos, arrays, timer):
        ks, be = self.ks, self.be
        for _ in range(3):
            with self._phase(timer, "hash"):
                ks.launch("k_clear_counts", self.n_hash, self.counts)
                ks.launch("k_clear_counts", 1, self.overflow)
                ks.launch("k_atomic_insert", n, pos, self.gp, self.gi, self.counts, self.slots,
                          self.max_per_cell, self.overflow)
                need = int(be.to_host(self.overflow)[0])
            if need == 0:
                with self._phase(timer, "sort"):
                    ks.launch("k_sort_slots", self.n_hash, self.counts, self.slots, self.max_per_cell)
                self._view = ("atomic", None)
                self._table = ((self.counts, self.slots, self.max_per_cell), self.vals)
                return (self.counts, self.slots, self.max_per_cell), self.vals, tuple(arrays.values())
            # a cell held more than max_per_cell particles: nothing was dropped yet (the
            # build is redone); regrow, unless the table would dwarf the particle data
            new_m = max(need, 2 * self.max_per_cell)
            if self.n_hash * new_m > max(16 * max(n, 1), 8 * self.n_hash):
                self.fallbacks += 1
                warnings.warn(f"atomic grid: a cell holds {need} particles; a {new_m}-slot table "
                              "would be too large, switching to the sort build", GridOverflow,
                              stacklevel=3)
                self._switch_to_sort()
                return None
            self.regrows += 1
            warnings.warn(f"atomic grid: a cell holds {need} particles (> {self.max_per_cell} slots); "
                          f"table regrown to {new_m} slots per cell", GridOverflow, stacklevel=3)
            self.max_per_cell = new_m
            self.slots = be.zeros(self.n_hash * new_m, np.int32)
        self._switch_to_sort()
        return None

    def _switch_to_sort(self):
        self.build_kind = "sort"
        self.ks = self._kernel_set(grid_bindings("sort", self.hash_kind, (self._periodic_any,)))
        self.sorter = RadixSorter(self.be, self.ks, self.capacity)
        self.counts = self.slots = None
        self._alloc_cells()


class _Null:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False


_NullPhase = _Null()
