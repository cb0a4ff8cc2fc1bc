"""The MPI run: :class:`MPISimulation` is the MPI step context of a model and the run's facade.

Every rank builds the model from the scene (the same initial particles, the same first
forces as the serial run), keeps the particles of its slab, and swaps the model's grid for
one of the same lattice sized for its slab's particles plus ghosts. The model is then
given this object as its step context (``sim.ctx``, :mod:`particlesim.context`): the same
interface as the serial context, so the model's own code runs unchanged. In its
``pair_pass`` block the rank

1. shifts its slab boundaries when the load is uneven (every ``[mpi] balance_every`` steps),
2. migrates particles that left its slab to their owners (every travelling attribute, id
   order kept),
3. receives ghosts: the owned particles are ``0 .. n_owned-1``, the ghosts follow,

then the model runs its passes over owned + ghosts (``refresh(names)`` re-sends the ghosts'
values between passes), and the ghosts are dropped again at the end of the block, so the
integrator (and anything else the model launches over ``state.n``) runs over owned
particles only. ``migrate()`` is steps 1-2 for a model without a neighbour pass.
Reductions in the model's checks go through ``allreduce``; frames are gathered to rank 0
with ``Gatherv``, sorted by id, and written by the serial
:class:`~particlesim.io.TrajectoryWriter` (observables are computed by the model on the
gathered state, so they are the serial run's own).

Threads: unless ``NUMBA_NUM_THREADS`` is set or ``[mpi] threads`` is given, each rank uses
``cores / ranks-on-this-node`` numba threads (at least 1).
"""
import os
import time
from contextlib import contextmanager

import numpy as np

from ..context import SerialContext, combine
from ..engine import Engine, make_simulation
from ..scene import Scene, load_scene
from ..state import ParticleState
from .decomposition import SlabDecomposition, balance_shift, choose_axis, imbalance, slab_counts
from .halo import Halo, Traffic
from .migrate import Migrator

MPI_DEFAULTS = {"axis": "longest", "skin": 0.0, "balance": True, "balance_every": 100,
                "balance_threshold": 1.05, "balance_iterations": 20, "threads": 0}


def mpi_settings(scene):
    """The scene's ``[mpi]`` section (defaults where the schema has none)."""
    out = dict(MPI_DEFAULTS)
    try:
        out.update({k: v for k, v in scene["mpi"].items() if v is not None})
    except KeyError:
        pass
    return out


def set_threads(comm, requested=0):
    """numba threads for this rank: ``requested``, or NUMBA_NUM_THREADS if set, or cores / local ranks."""
    import numba
    from mpi4py import MPI
    if requested and requested > 0:
        n = requested
    elif os.environ.get("NUMBA_NUM_THREADS"):
        return numba.get_num_threads()
    else:
        local = comm.Split_type(MPI.COMM_TYPE_SHARED, key=comm.rank)
        per_node = local.size
        local.Free()
        from .. import rank_threads   # the cores this process may use (affinity), shared by the node's ranks
        n = rank_threads(per_node)
    n = max(1, min(int(n), numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(n)
    return n


class _NullWriter:
    """What ranks other than 0 get from :meth:`MPISimulation.open_writer`."""

    n_frames = 0

    def close(self):
        pass


class MPISimulation:
    """Run a scene across the ranks of ``comm`` with the serial answer: the model's MPI step
    context (the interface of :class:`particlesim.context.SerialContext`) and the run's facade.

    Parameters
    ----------
    scene : Scene or str
    backend, precision : as for :func:`~particlesim.simulation.make_simulation`
    comm : mpi4py communicator (default ``COMM_WORLD``)
    profile : bool, time the phases (the MPI ones included)
    """

    def __init__(self, scene, backend="cpu", precision=None, comm=None, profile=False, **kw):
        from mpi4py import MPI
        if not isinstance(scene, Scene):
            scene = load_scene(scene)
        self.comm = comm if comm is not None else MPI.COMM_WORLD
        self.rank, self.size = self.comm.rank, self.comm.size
        self.scene = scene
        self.settings = mpi_settings(scene)
        self.threads = set_threads(self.comm, self.settings["threads"])
        self.sim = sim = make_simulation(scene, backend=backend, precision=precision, profile=profile, **kw)
        self.traffic = Traffic()
        self.exchange_s = 0.0
        self.balance_count = 0
        box = scene["box"]
        self.box_lo, self.box_hi = np.asarray(box["lo"], float), np.asarray(box["hi"], float)
        axis = choose_axis(self.box_lo, self.box_hi, self.settings["axis"])
        self.axis = axis
        periodic = box["boundary"][axis] == "periodic"
        grid = sim.grid
        self._g0 = None
        if grid is not None:
            self._g0 = {"lo": grid.lo.copy(), "hi": grid.hi.copy(), "dims": grid.dims.copy(),
                        "periodic": grid.periodic.copy(), "cutoff": grid.cutoff, "build": grid.build_kind,
                        "hash": grid.hash_kind, "max_per_cell": grid.max_per_cell, "x_split": grid.x_split}
            g = int(grid.dims[axis])
            width = grid.cell[axis]
            reach = grid.cutoff + float(self.settings["skin"])
            layers = max(1, int(np.ceil(reach / width * (1 - 1e-12))))
            # the serial grid's own origin and inverse cell width, in the run's float type
            ga = np.array([grid.lo[axis], 1.0 / grid.cell[axis]])
        else:
            g = 64 * self.size
            layers = 0
            L = self.box_hi[axis] - self.box_lo[axis]
            ga = np.array([self.box_lo[axis], g / L])
        self.dec = SlabDecomposition(self.box_lo, self.box_hi, axis, g, self.size, self.rank, periodic, layers)
        st = sim.state
        be = sim.be
        self.ga = be.asarray(ga, sim.dtype)
        self.migrator = Migrator(self.comm, self.dec, st, self.traffic)
        self.halo = Halo(self.comm, self.dec, st, self.traffic)
        self._update_lattice()
        self.n_owned = st.n
        self.n_ghost = 0
        self._plan_n = None  # (owned, ghosts) of the last exchange: what a kept Verlet list indexes
        self._next_balance = None  # step of the next balance check (set from the first step's count)
        self._list_restore = None  # a resumed run's Verlet list reference (owned, (n, 3)), until its first pass
        self._vgrid = None  # rank 0's grid for passes over the gathered state (output)
        sim.ctx = self  # the model's step now runs against this rank's context
        if self.size > 1:
            # keep this rank's particles (they are in id order) and balance the initial load
            self.migrator._scratch(max(st.n, 1))  # a model may start empty (Reeves)
            self.migrator.classify(0, st.n)
            keep = (be.to_host(self.migrator.owners)[:st.n] == self.rank).astype(np.int32)
            st.compact(be.asarray(keep, np.int32))
            self.n_owned = st.n
            if self.settings["balance"]:
                self.rebalance(force=False)
            self._make_grid()
        self._n_after = st.n
        self.comm.Barrier()

    # -- decomposition state ---------------------------------------------------------------------
    def _update_lattice(self):
        self.migrator.set_lattice(self.ga, self.sim.be.asarray(self.dec.cell_owner, np.int64))

    def _make_grid(self):
        """This rank's grid: the serial grid's lattice (origin, cells, periodic axes), sized for the
        owned particles plus ghosts; only the slab's cells and the ghost layers are ever filled."""
        from ..grid import UniformGrid
        sim = self.sim
        if self._g0 is None:
            return
        g0 = self._g0
        sim.grid = None  # free the serial tables first
        sim.grid = UniformGrid(sim.be, sim.kernel_set, g0["lo"], g0["hi"], g0["cutoff"], g0["periodic"],
                               g0["build"], g0["hash"], sim.dtype, max(sim.state.n, 1), g0["max_per_cell"],
                               g0["x_split"])

    def local_histogram(self):
        """Owned particles per global slab-axis cell (int64, length g)."""
        n = self.sim.state.n
        self.migrator._scratch(n)
        self.migrator.classify(0, n)
        cells = self.sim.be.to_host(self.migrator.cells)[:n]
        return np.bincount(cells, minlength=self.dec.g).astype(np.int64)

    def rebalance(self, force=True):
        """LAMMPS ``balance shift``: move the slab boundaries to even out the counts. Collective.

        Returns the imbalance (max/avg) before balancing. ``force=False``: only when above the
        threshold.
        """
        from mpi4py import MPI
        if self.size == 1:
            return 1.0
        hist = self.local_histogram()
        glob = np.empty_like(hist)
        self.comm.Allreduce([hist, MPI.INT64_T], [glob, MPI.INT64_T], op=MPI.SUM)
        before = imbalance(slab_counts(glob, self.dec.bounds))
        s = self.settings
        if before <= s["balance_threshold"] and not force:
            return before
        new = balance_shift(glob, self.dec.bounds, self.dec.min_cells, s["balance_threshold"],
                            s["balance_iterations"])
        if not np.array_equal(new, self.dec.bounds):
            self.dec.set_bounds(new)
            self._update_lattice()
            self.balance_count += 1
            self.n_owned = self.sim.state.n
            self.migrator.migrate()
            self.n_owned = self.sim.state.n
            if getattr(self.sim, "nlist", None) is not None:
                self.sim.nlist.invalidate()   # the particles changed slots
        return before

    def slab_counts(self):
        """Owned particles per rank (collective)."""
        return np.array(self.comm.allgather(self.n_owned), np.int64)

    # -- the hooks around the model's pass -------------------------------------------------------------
    def _list_reusable(self):
        """Can every rank keep its Verlet list (and so its owned order and its ghosts) this step?
        Collective. A change of count or of the ghosts, or a move beyond skin/2 anywhere: no."""
        from mpi4py import MPI
        sim, st = self.sim, self.sim.state
        local = (st.n == self._n_after and self._plan_n == (self.n_owned, self.n_ghost)
                 and sim.nlist.valid(st.n, st["pos"], sim.grid))
        return bool(self.comm.allreduce(bool(local), op=MPI.LAND))

    def _restore_list(self):
        """The first pass after a same-P resume whose checkpoint holds every rank's Verlet list
        reference (the owned particles' positions at the list's last build, in slot order). If the
        list is still valid on every rank (as the uninterrupted run tests at this step), the
        ghosts are exchanged anew at the build's positions (every owner sends what it sent at the
        build: the same ghosts in the same slots), the list is built from those positions, and the
        positions are put back (owned here, ghosts refreshed): the uninterrupted run's state, bit
        for bit. Otherwise the pass rebuilds as that run does. Collective; True: restored (inside
        the pass block, ``state.n`` = owned + ghosts)."""
        from mpi4py import MPI
        sim, st, be = self.sim, self.sim.state, self.sim.be
        ref_owned, self._list_restore = self._list_restore, None
        n = st.n
        local = n == self._n_after == len(ref_owned)
        if local and n:
            nl = sim.nlist
            ref = be.zeros(st["pos"].shape, st["pos"].dtype)
            be.copy_into(ref, np.ascontiguousarray(np.pad(ref_owned.T, ((0, 0), (0, ref.shape[1] - n))),
                                                   st["pos"].dtype))
            ks = nl._build_set(sim.grid)
            flag = be.zeros(1, np.int32)
            ks.launch("k_list_moved", n, st["pos"], ref, sim.grid.gp, sim.grid.gi, nl._half2, flag)
            local = int(be.to_host(flag)[0]) == 0
        if not self.comm.allreduce(bool(local), op=MPI.LAND):
            sim.nlist.invalidate()
            return False
        t = time.perf_counter()
        pos = st["pos"]
        host = be.to_host(pos).copy()
        current = host[:, :n].copy()
        host[:, :n] = ref_owned.T
        be.copy_into(pos, be.asarray(host, pos.dtype))
        self.migrator._scratch(max(n, 1))
        self.migrator.classify(0, n)
        self.n_ghost = self.halo.exchange(self.migrator.cells, n)
        st.n = n + self.n_ghost
        at_build = be.to_host(st["pos"])[:, :st.n].copy()
        sim.nlist.restore(st.n, at_build)
        host = be.to_host(st["pos"]).copy()
        host[:, :n] = current
        be.copy_into(st["pos"], be.asarray(host, pos.dtype))
        self.halo.refresh(("pos",))
        self._plan_n = (self.n_owned, self.n_ghost)
        self.exchange_s += time.perf_counter() - t
        return True

    def list_reference(self):
        """This rank's owned particles' positions at its Verlet list's last build ((n_owned, 3),
        float64, slot order) if the list is current (kept since then, ghosts included), else None.
        What a checkpoint stores so that a same-P resume rebuilds the very list (``_restore_list``)."""
        sim, st = self.sim, self.sim.state
        nl = getattr(sim, "nlist", None)
        if nl is None or sim.grid is None:
            return None
        ref = nl.reference(sim.grid)
        if self.size == 1:
            return None if ref is None or ref[0] != st.n else np.ascontiguousarray(ref[1][:, :st.n].T, np.float64)
        if not self.dec.layers or ref is None or st.n != self._n_after or self._plan_n != (self.n_owned, self.n_ghost) \
                or ref[0] != self.n_owned + self.n_ghost:
            return None
        return np.ascontiguousarray(ref[1][:, :st.n].T, np.float64)

    # -- the step context (particlesim.context) ---------------------------------------------------
    parallel = True

    @contextmanager
    def pair_pass(self, reads=(), reuse=None):
        """The block of a step's neighbour passes: migration and the ghost exchange first.

        A model with a Verlet list (``sim.nlist``) keeps its particles' slots while the list is
        valid on every rank: no migration, the same ghosts, whose list arrays and ``reads``
        (attribute names) are re-sent (``Halo.refresh``) instead of exchanged anew. Yields the
        ``reuse`` to give the list. Inside, ``state.n`` counts owned particles and ghosts."""
        sim, st = self.sim, self.sim.state
        if self.size == 1:
            if self._list_restore is not None:
                # one rank: the serial resume (the list rebuilt from the build's positions)
                ref, self._list_restore = self._list_restore, None
                if getattr(sim, "nlist", None) is not None and len(ref) == st.n:
                    sim.nlist.restore(st.n, np.ascontiguousarray(ref.T, sim.dtype))
            yield reuse
            return
        if getattr(sim, "nlist", None) is not None and self.dec.layers:
            if self._list_restore is not None and self._restore_list():
                # a resumed run: the checkpointed run's list, ghosts and slots, rebuilt from the
                # positions of its last build (below), and kept as the uninterrupted run keeps it
                try:
                    yield True
                finally:
                    st.n = self.n_owned
                    self._n_after = st.n
                return
            if self._list_reusable():
                t = time.perf_counter()
                st.n = self.n_owned + self.n_ghost
                names = tuple(dict.fromkeys(list(sim.nlist.names) + list(reads)))
                try:
                    self.halo.refresh(names)
                    self.exchange_s += time.perf_counter() - t
                    yield True
                finally:
                    st.n = self.n_owned
                    self._n_after = st.n
                return
            reuse = False
        t = time.perf_counter()
        self._migrate()
        n = st.n
        if self.dec.layers:
            self.n_ghost = self.halo.exchange(self.migrator.cells, n)
        self.exchange_s += time.perf_counter() - t
        try:
            yield reuse
        finally:
            st.n = self.n_owned
            self._n_after = st.n
        self._plan_n = (self.n_owned, self.n_ghost)

    def _migrate(self):
        """Put the owned particles back in id order after births or deaths, balance when due,
        and send the particles that left the slab to their owners (cells classified after)."""
        sim, st = self.sim, self.sim.state
        if st.n != self._n_after:
            # births or deaths since the last pass: put the owned particles back in id order
            self._sort_by_id()
        self.n_owned = st.n
        every = self.settings["balance_every"]
        if self._next_balance is None and every:
            # the first multiple of ``every`` from here (a resumed run keeps the schedule)
            self._next_balance = max(every, -(-sim.step_count // every) * every)
        if self.settings["balance"] and every and sim.step_count >= self._next_balance:
            # every ``every`` steps; with a Verlet list, at the first build from then on, so
            # the list is built at the same steps as in a serial run
            self.rebalance(force=False)
            self._next_balance = (sim.step_count // every + 1) * every
        moved = self.migrator.migrate()
        n = st.n
        self.n_owned = n
        if moved:
            self.migrator._scratch(n)
            self.migrator.classify(0, n)

    def migrate(self):
        """For a step with no neighbour pass: the particles that left the slab move to their
        owners (the first half of :meth:`pair_pass`)."""
        if self.size == 1:
            return
        t = time.perf_counter()
        self._migrate()
        self.exchange_s += time.perf_counter() - t
        self._n_after = self.sim.state.n

    def refresh(self, names):
        """Re-send attributes ``names`` of the current ghosts (inside :meth:`pair_pass`)."""
        if self.size > 1 and self.dec.layers:
            self.halo.refresh(tuple(names))

    def allreduce(self, value, op="sum"):
        return combine(self.comm, value, op) if self.size > 1 else value

    def share(self, m):
        """(k0, k1): the part of ``m`` new particles this rank creates."""
        return m * self.rank // self.size, m * (self.rank + 1) // self.size

    def _sort_by_id(self):
        st = self.sim.state
        n = st.n
        ids = self.sim.be.to_host(st["id"])[:n]
        if n > 1 and np.any(ids[1:] < ids[:-1]):
            self.migrator._gather(np.argsort(ids, kind="stable").astype(np.int64), n)

    # -- the Simulation interface ------------------------------------------------------------------
    def __getattr__(self, name):
        # dt, time, step_count, precision, integrator, collisions, dt_over_tc ... come from the model
        if name in ("sim", "__setstate__"):
            raise AttributeError(name)
        return getattr(self.sim, name)

    @property
    def n(self):
        """Live particles on all ranks (collective)."""
        return int(self.comm.allreduce(self.sim.state.n))

    @property
    def is_root(self):
        return self.rank == 0

    def step(self, nsteps=1):
        self.sim.step(nsteps)

    def kinetic_energy(self):
        return float(self.comm.allreduce(self.sim.kinetic_energy()))

    def momentum(self):
        return np.sum(self.comm.allgather(self.sim.momentum()), axis=0)

    def gather(self, names=None, root=0):
        """The live particles of every rank on ``root``, sorted by id (dict of NumPy arrays, vectors
        (n, 3)); None on the other ranks. ``Gatherv`` per attribute, counts first."""
        from mpi4py import MPI
        st = self.sim.state
        self.n_owned = st.n
        names = tuple(names or st.travelling_names)
        local = st.to_host(names)
        counts = np.array(self.comm.gather(self.n_owned, root=root) or [], np.int64)
        out = {}
        for name in names:
            a = np.ascontiguousarray(local[name])
            per = int(np.prod(a.shape[1:])) if a.ndim > 1 else 1
            if self.rank == root:
                recv = np.empty((int(counts.sum()),) + a.shape[1:], a.dtype)
                self.comm.Gatherv(a, [recv, counts * per], root=root)
                out[name] = recv
            else:
                self.comm.Gatherv(a, None, root=root)
        if self.rank != root:
            return None
        order = np.argsort(out["id"], kind="stable") if "id" in out else slice(None)
        return {k: v[order] for k, v in out.items()}

    def host_state(self, names=("pos", "vel", "id")):
        """Like :meth:`Simulation.host_state`, for the whole system, on every rank (sorted by id)."""
        h = self.gather(tuple(dict.fromkeys(tuple(names) + ("id",))))
        return self.comm.bcast(h, root=0) if self.size > 1 else h

    def _on_full_state(self, full, fn):
        """Rank 0: ``fn()`` with the model looking at the gathered state (and the serial grid), so its
        observables and frames are the serial run's own."""
        sim = self.sim
        st = ParticleState(sim.be, sim.dtype, max(len(full["id"]), 1), sim.state.names)
        st.set(len(full["id"]), **full)
        saved, saved_ctx, saved_list, saved_grid = sim.state, sim.ctx, sim.nlist, sim.grid
        sim.state = st
        # the gathered state is a serial view: no collective (only this rank is here); the rank's
        # Verlet list and grid stay the rank's (the view's pair passes build a grid of their own on
        # the serial lattice: an output step must not re-sort the rank's grid, or its list would
        # be rebuilt at a step where the run without that output keeps it)
        sim.ctx, sim.nlist = SerialContext(sim), None
        if saved_grid is not None:
            sim.grid = self._view_grid(st.n)
        last = getattr(self, "_last_sum", None)
        saved_last = getattr(sim, "last", None)
        if last is not None:
            sim.last = last  # the model's per-step event counts, summed over the ranks
        try:
            return fn()
        finally:
            sim.state, sim.ctx, sim.nlist, sim.grid = saved, saved_ctx, saved_list, saved_grid
            if last is not None:
                sim.last = saved_last

    def _view_grid(self, n):
        """Rank 0's grid for the gathered state (the serial lattice), kept between output steps."""
        from ..grid import UniformGrid
        g0, sim = self._g0, self.sim
        if self._vgrid is None:
            self._vgrid = UniformGrid(sim.be, sim.kernel_set, g0["lo"], g0["hi"], g0["cutoff"], g0["periodic"],
                                      g0["build"], g0["hash"], sim.dtype, max(n, 1), g0["max_per_cell"],
                                      g0["x_split"])
        self._vgrid.reserve(max(n, 1))
        return self._vgrid

    def _sum_last(self):
        """The model's last-step event counts (``sim.last``: births, deaths, children) summed over
        the ranks, for the root's observables. Collective."""
        last = getattr(self.sim, "last", None)
        self._last_sum = None
        if isinstance(last, dict) and self.size > 1:
            self._last_sum = {k: self.comm.allreduce(v) for k, v in last.items()}

    def _root_observables(self, full):
        return self._on_full_state(full, self.sim.observables)

    def observables(self):
        full = self.gather()
        self._sum_last()
        obs = self._root_observables(full) if self.rank == 0 else None
        return self.comm.bcast(obs, root=0)

    # -- checkpoints (particlesim.mpi.checkpoint) -------------------------------------------------
    def save_checkpoint(self, path):
        """Gather every rank's particles to rank 0, which writes the serial checkpoint layout plus
        ``/mpi`` (atomically); returns on every rank once the file is complete. Collective.
        With ``[output] layout = "per-rank"`` (or "auto" above its size, or "mpio") every rank
        writes its own file in parallel and rank 0 a small manifest (particlesim.io.perrank)."""
        from . import checkpoint
        kept = False
        if self.output_layout() != "gathered":
            from ..io import perrank
            perrank.save_checkpoint(self, path)
        else:
            kept = checkpoint.save(self, path)
        if not kept:
            # the file holds no Verlet list reference: this run rebuilds its list at its next
            # step, as the resumed run will (both then sum the same pairs in the same order)
            self.sim._after_checkpoint()

    def output_layout(self):
        """The layout this run writes ("gathered", "per-rank" or "mpio"; ``[output] layout``,
        "auto" resolved by the particle count). Collective."""
        from ..io.perrank import resolve_layout
        return resolve_layout(self.scene, self.size, self.n)

    @classmethod
    def from_checkpoint(cls, path, backend="cpu", comm=None, **kw):
        """Resume a checkpoint (serial or MPI, any P) on ``comm``: same P gives each rank its own
        particles back (bitwise continuation); another P redistributes them. Collective."""
        from . import checkpoint
        return checkpoint.load(path, backend, comm=comm, **kw)

    # -- output ------------------------------------------------------------------------------------
    def open_writer(self, path, overwrite=False):
        """Rank 0: the serial TrajectoryWriter; other ranks: a stand-in. Collective.
        ``[output] layout = "per-rank"``: every rank's :class:`~particlesim.io.perrank.PerRankWriter`."""
        layout = self.output_layout()
        if layout == "mpio":
            from ..io.perrank import MpioWriter
            return MpioWriter(self, path, overwrite=overwrite)
        if layout == "per-rank":
            from ..io.perrank import PerRankWriter
            return PerRankWriter(self, path, overwrite=overwrite)
        total = self.n
        if self.rank != 0:
            return _NullWriter()
        from ..io import open_trajectory
        return open_trajectory(self.sim, path, total, overwrite=overwrite)

    def write_frame(self, writer):
        """Gather every attribute to rank 0 (sorted by id) and let the model write its serial frame
        (after the collective NaN/Inf check: no rank writes or gathers a non-finite frame)."""
        self.sim.check_finite()
        if getattr(writer, "per_rank", False):
            writer.write_frame(self)   # every rank writes its id block (particlesim.io.perrank)
            return
        full = self.gather()
        self._sum_last()
        if self.rank == 0:
            self._on_full_state(full, lambda: self.sim._write_frame(writer))

    def run(self, steps, writer=None, every=None, progress=None):
        """As :meth:`Simulation.run`, across the ranks (only rank 0 reports progress).

        The same loop: it calls this wrapper's ``step`` and ``write_frame``; ``step_count``
        and ``be`` come from the model through ``__getattr__``."""
        Engine.run(self, steps, writer, every, progress if self.rank == 0 else None)
