"""The Verlet neighbour list: the grid's candidates within ``cutoff + skin``, kept for steps.

The 27-cell loop tests every particle of 27 cells (about 6.4 times the cutoff sphere's
volume) at every step. A Verlet list runs that loop only now and then, with the cutoff
widened by a *skin*, and stores each particle's candidates; the steps in between visit the
stored candidates only (about ``(1 + skin/cutoff)**3`` times the neighbours) and still test
each pair against the true cutoff, so the pairs, terms and cutoff are exactly the grid
loop's. The list stays valid while no particle has moved more than ``skin / 2`` since the
build (then no pair can have closed from beyond ``cutoff + skin`` to within ``cutoff``);
:meth:`VerletList.valid` checks that at every step, and a build follows when it fails.

Storage follows JAX-MD's dense format: a table of ``capacity`` candidates per particle
(rows on the CPU, columns on CUDA) and a count per particle. The build counts on past a full
row and reports the largest count; the table is then regrown to ``multiplier`` times that
and the build repeated, so nothing is ever dropped. (Packing the CPU rows end to end was
tried: the pass was no faster at 65,536 boids, so the table is read as it is.)

Between builds the particles keep their slots (no sort, no migration): the grid's
:meth:`~particlesim.grid.UniformGrid.gather` refreshes the sorted copies in the build's
order. Under MPI the ghosts keep their slots too: the driver re-sends their positions
(:meth:`particlesim.mpi.halo.Halo.refresh`) instead of exchanging them anew, and the
validity test is reduced over the ranks.
"""
import numpy as np

from .grid import grid_bindings
from .scene import SceneError


def scene_list(backend, precision, source, section, cutoff, skin, box, half=False):
    """The Verlet list a scene asks for with ``[section] skin`` (None for skin 0), after checking
    that the list's reach ``cutoff + skin`` fits the box: at most half of every periodic length.
    ``half``: as in :class:`VerletList`."""
    if not skin > 0:
        return None
    periodic = np.array([b == "periodic" for b in box["boundary"]])
    ext = np.asarray(box["hi"], float) - np.asarray(box["lo"], float)
    if np.any(periodic & (ext < 2 * (cutoff + skin))):
        raise SceneError(source, section, "skin", f"{skin:g}: the interaction cutoff plus the skin "
                                                  f"({cutoff + skin:g}) must be at most half of every "
                                                  f"periodic box length ({ext.min():g})")
    return VerletList(backend, precision, cutoff, skin, half=half)

LAYOUTS = ("rows", "cols")


class VerletList:
    """A Verlet list built on a uniform grid whose cutoff is the interaction cutoff plus the skin.

    The grid is passed to each call (an MPI rank replaces its grid when it rebalances); a
    build of that grid by anyone else (an observable's pass) re-sorts it, and the list then
    knows it is stale.

    Parameters
    ----------
    backend : Backend
    precision : "float32" | "float64"
    cutoff : float, the interaction cutoff (length units)
    skin : float > 0, the extra reach of the list (length units)
    capacity : int, initial candidates per particle (the table grows as needed)
    multiplier : float, headroom of a regrown table over the largest count
    half : bool, keep each pair once (Newton's third law) where the grid is sort-built on the
        CPU: the model then runs the coloured half pass (``k_pair_force_half``, see
        :attr:`is_half` and :attr:`blocks`) instead of ``pair_sum``; for antisymmetric pair
        terms only. Elsewhere (CUDA, the atomic build) the list stays full.
    """

    def __init__(self, backend, precision, cutoff, skin, capacity=32, multiplier=1.25, half=False):
        if not skin > 0:
            raise ValueError(f"Verlet list skin must be positive, got {skin}")
        self.be, self.precision = backend, precision
        self.cutoff, self.skin = float(cutoff), float(skin)
        self.multiplier = float(multiplier)
        # rows: one thread's candidates are contiguous; columns: consecutive GPU threads read
        # consecutive words
        self.layout = "rows" if backend.name == "cpu" else "cols"
        self.dtype = np.float32 if precision == "float32" else np.float64
        self.grid = None   # the grid of the last build
        self._stamp = None  # (grid, its build count) at the last build
        self.gp = None  # grid parameters of the list pass: the grid's, with the interaction cutoff
        self._half2 = self.dtype((0.5 * skin) ** 2)
        self._flag = backend.zeros(1, np.int32)
        self._need = backend.zeros(1, np.int32)
        self.capacity = max(int(capacity), 1)
        self.nbr = self.cnt = self.ref = None
        self.n = -1  # particles at the last build (-1: never built)
        self.names = ()  # the state arrays the pass reads, as named at the last build
        self._restored = None  # (n, host ref positions) from a checkpoint, until the first update
        self.builds = 0
        self.passes = 0
        self.regrows = 0
        self._lists = None
        self._order = None
        self.half = bool(half) and backend.name == "cpu"
        #: the last build kept each pair once; ``blocks``: the colouring's block count then
        self.is_half = False
        self.blocks = 1
        self.span = 0
        self._nn = None

    # -- the bindings -----------------------------------------------------------------------
    def _memo(self, what, grid, make, *extra):
        """``make()`` once per (what, grid, its build kind, ``extra``): the bindings and kernel
        sets are asked for several times a step (5-12 us each to make); a grid's build kind can
        change (the atomic build falls back to sorting), and ``half`` may be switched off, so
        both are part of the key."""
        # kept on the grid, so it goes with it (an id could be reused by a later grid)
        memo = grid.__dict__.setdefault("_list_memo", {})
        key = (what, self, grid.build_kind, grid.hash_kind, self.half) + extra
        v = memo.get(key)
        if v is None:
            v = memo[key] = make()
        return v

    def pass_bindings(self, grid, own_cutoff=False):
        """Bindings that make a pair kernel's ``pair_sum`` walk this list (on ``grid``).

        ``own_cutoff``: the model's ``pair_term`` applies its own radii, all within the
        cutoff; every candidate is then offered to it with no cutoff branch (``any_distance``).
        """
        return dict(self._memo("pass", grid, lambda: self._pass_bindings(grid, own_cutoff), own_cutoff))

    def _pass_bindings(self, grid, own_cutoff):
        b = grid_bindings(grid.build_kind, grid.hash_kind, (bool(np.any(grid.periodic)),))
        b.update(pair_sum="list_sum", list_accept="any_distance" if own_cutoff else "within_cutoff", list_item=f"list_item_{self.layout}")
        return b

    def _half_on(self, grid):
        """Is the list built half on ``grid``? (Entries in cell order, so the pairs of a block stay
        within the next block: the sort build; the atomic build's entries are the state order.)"""
        return self.half and grid.build_kind == "sort"

    @staticmethod
    def _forward(grid):
        """Can the half list be built from the cells ahead only (``forward_sum``)? Where every
        cell ahead holds only later entries: sort build, linear hash, no periodic axis."""
        return grid.hash_kind == "linear" and not bool(np.any(grid.periodic))

    def _build_set(self, grid):
        return self._memo("build", grid, lambda: self._make_build_set(grid))

    def _make_build_set(self, grid):
        b = grid_bindings(grid.build_kind, grid.hash_kind, (bool(np.any(grid.periodic)),))
        b.update(pair_init="list_init", grid_scan="scan_store", list_store=f"list_store_{self.layout}",
                 list_capacity=f"list_capacity_{self.layout}")
        if self._half_on(grid):
            b.update(grid_scan="scan_store_half", list_item=f"list_item_{self.layout}")
            if self._forward(grid):
                # each pair from its earlier entry: half the cells scanned, no side test
                b.update(pair_sum="forward_sum", grid_scan="scan_store")
        return self.be.kernel_set(self.precision, b)

    def half_bindings(self, grid):
        """Bindings of the half pass's kernels (``k_pair_force_half``, ``k_pair_scalar_half``)."""
        return dict(self._memo("half", grid, lambda: self._half_bindings(grid)))

    def _half_bindings(self, grid):
        b = grid_bindings(grid.build_kind, grid.hash_kind, (bool(np.any(grid.periodic)),))
        b.update(list_item=f"list_item_{self.layout}")
        return b

    # -- storage ----------------------------------------------------------------------------
    def _alloc(self, n, capacity):
        be = self.be
        rows = max(n, 1)
        # one spare slot per particle: the build's branch-free store writes there once full
        shape = (rows, capacity + 1) if self.layout == "rows" else (capacity + 1, rows)
        if self.nbr is None or self.nbr.shape != shape:
            self.nbr = be.empty(shape, np.int32)
        if self.cnt is None or len(self.cnt) < rows:
            self.cnt = be.empty(rows, np.int32)
        self.capacity = capacity

    # -- the life cycle ---------------------------------------------------------------------
    def invalidate(self):
        """Make the next :meth:`update` build (after a change of particles or of their slots)."""
        self.n = -1
        self._restored = None

    # -- checkpoints ------------------------------------------------------------------------
    def reference(self, grid):
        """``(n, ref)`` for a checkpoint: the count and the positions ((3, n), host, state order)
        of the last build, or None if the list is stale on ``grid`` (the next step builds anew
        then, in the run and in a run resumed from the file alike)."""
        if self.n < 0 or self.ref is None or self._stamp != (id(grid), grid.builds):
            return None
        return self.n, self.be.to_host(self.ref)[:, :self.n].copy()

    def restore(self, n, ref):
        """After a resume: the next :meth:`update` first rebuilds the list from the positions of
        the build the checkpointed run was using (same grid order, same candidates, so the sums
        run in the same order and the resumed run is bitwise the uninterrupted one)."""
        self.invalidate()
        self._restored = (int(n), np.asarray(ref))

    def valid(self, n, pos, grid):
        """Is the list still valid for the first ``n`` particles at ``pos`` ((3, cap), state
        order) on ``grid``? False before the first build, when the count grew, and when the grid
        was rebuilt or replaced since. Local to this rank."""
        if self.n < 0 or n > self.n or self.ref is None or self._stamp != (id(grid), grid.builds):
            return False
        if n == 0:
            return True
        be = self.be
        ks = self._build_set(grid)
        ks.launch("k_clear_counts", 1, self._flag)
        ks.launch("k_list_moved", n, pos, self.ref, grid.gp, grid.gi, self._half2, self._flag)
        return int(be.to_host(self._flag)[0]) == 0

    def update(self, grid, n, arrays, timer=None, reuse=None):
        """The list view ``(lists, order, data)`` of the first ``n`` particles on ``grid``.

        ``arrays`` as for :meth:`UniformGrid.build` (positions first, state order).
        ``reuse``: None tests :meth:`valid`; True or False is a decision taken outside
        (the MPI driver reduces it over the ranks). A build runs the grid build and the
        list build; a reuse only gathers the arrays in the build's order.
        """
        pos = arrays[next(iter(arrays))]
        if self._restored is not None:
            rn, ref = self._restored
            self._restored = None
            if rn == n:
                self._build(grid, n, arrays, pos, timer, ref=ref)
        if reuse is None:
            reuse = self.valid(n, pos, grid)
        if reuse and n == self.n and self._stamp == (id(grid), grid.builds):
            data = grid.gather(n, arrays, timer)
        else:
            data = self._build(grid, n, arrays, pos, timer)
        self.passes += 1
        return self._lists, self._order, data

    def _build(self, grid, n, arrays, pos, timer, ref=None):
        """Build from the current positions, or (``ref``, host (3, n)) from a checkpoint's."""
        be = self.be
        if grid.cutoff < (self.cutoff + self.skin) * (1 - 1e-9):
            raise ValueError(f"Verlet list: the grid's cutoff {grid.cutoff:g} is below cutoff + skin = "
                             f"{self.cutoff + self.skin:g}")
        first = next(iter(arrays))
        if ref is not None:
            host = np.zeros(pos.shape, pos.dtype)
            host[:, :n] = ref
            self.ref = be.asarray(host, pos.dtype)
            arrays_at_build = dict(arrays)
            arrays_at_build[first] = self.ref
        else:
            arrays_at_build = arrays
        table, order, data = grid.build(n, arrays_at_build, timer)
        self.names = tuple(arrays)
        if self.grid is not grid:
            gp = be.to_host(grid.gp).astype(np.float64)
            gp[9] = self.cutoff ** 2
            self.gp = be.asarray(gp, self.dtype)
            self.grid = grid
        ks = self._build_set(grid)
        half = self._half_on(grid)
        if half and self._nn is None:
            self._nn = be.zeros(1, np.int64)
            self._need = be.zeros(2, np.int32)
        with (timer.phase("list") if timer is not None else _null()):
            for _ in range(8):
                self._alloc(n, self.capacity)
                ks.launch("k_clear_counts", len(self._need), self._need)
                if half:
                    be.copy_into(self._nn, np.array([n], np.int64))
                    ks.launch("k_list_build_half", n, grid.gp, grid.gi, table, (data[0], self.nbr, self._nn),
                              grid.gp, self.cnt, self._need)
                else:
                    ks.launch("k_list_build", n, grid.gp, grid.gi, table, (data[0], self.nbr), grid.gp,
                              self.cnt, self._need)
                need = int(be.to_host(self._need)[0])
                if need <= self.capacity:
                    break
                self.regrows += 1
                self.capacity = int(np.ceil(need * self.multiplier))
            else:
                raise RuntimeError("Verlet list: the table did not settle after 8 regrowths")
            if ref is None:
                if self.ref is None or self.ref.shape[1] < pos.shape[1]:
                    self.ref = be.empty(pos.shape, pos.dtype)
                ks.launch("k_list_ref", n, pos, self.ref)
            self._lists = (self.nbr, self.cnt)
        self.n = n
        self._stamp = (id(grid), grid.builds)
        self.builds += 1
        self.is_half = half
        if half:
            self.span = int(be.to_host(self._need)[1])
            self.blocks = _colour_blocks(n, self.span)
        self._order = order
        if ref is not None:
            # the sorted copies hold the build's positions: the pass reads the current ones
            data = grid.gather(n, arrays, timer)
        return data

    def stats(self):
        """Builds, passes, regrowths, capacity, and the mean and largest candidate count per
        particle at the last build (a host copy of the counts)."""
        c = self.be.to_host(self.cnt)[:max(self.n, 0)] if self.cnt is not None else np.zeros(0)
        return {"builds": self.builds, "passes": self.passes, "regrows": self.regrows,
                "capacity": self.capacity, "skin": self.skin, "half": self.is_half,
                "blocks": self.blocks if self.is_half else 0,
                "mean_candidates": float(c.mean()) if len(c) else 0.0,
                "max_candidates": int(c.max()) if len(c) else 0}


def _colour_blocks(n, span):
    """Blocks of the half pass's two-colour scheme for ``n`` entries whose kept candidates are at
    most ``span`` entries ahead (cyclically): as many as fit with every block at least ``span``
    long, an even number (block nb-1 writes into block 0), or 1 (one serial block) below 2.

    A multiple of 4 where there are 4 or more: each colour then splits evenly over 2 (or 4)
    threads (18 blocks, 9 a colour, left one thread idle for a ninth of the pass: 1.64 against
    1.50 ms at 65,536 spheres on 2 threads). Never chosen from the thread count: the blocks fix
    the order of every sum, and so the bits, for any number of threads."""
    if n <= 0:
        return 1
    nb = n // max(int(span), 1)
    nb -= nb % (4 if nb >= 4 else 2)
    return nb if nb >= 2 else 1


class _null:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False
