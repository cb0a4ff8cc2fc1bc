"""Checkpoints under MPI: one file in the serial layout (plus ``/mpi``), written by rank 0.

(With ``[output] layout = "per-rank"`` every rank writes its own file instead and rank 0 a small
manifest: :mod:`particlesim.io.perrank`; :func:`load` recognises either and dispatches.)

:func:`save` gathers every attribute of every rank's *owned* particles to rank 0 with
``Gatherv`` (byte-exact NumPy buffers, no pickling), in rank order and in each rank's array
order, together with the per-rank counts, the slab boundaries and each rank's grid state.
Rank 0 writes the serial checkpoint layout (:mod:`particlesim.checkpoint`) with the particles
sorted by id - the serial run's order, so a serial run resumes it as if it had written it -
plus an ``/mpi`` group whose ``rows`` give back every rank's slice in its own order. The write
is atomic (temporary file, then rename) and every rank returns only when the file is complete.

:func:`load` (collective): rank 0 reads and checks the file; a missing, foreign or corrupt
file raises the same :class:`~particlesim.checkpoint.CheckpointError` naming the file on every
rank (nobody is left waiting in a collective). Every rank builds the scene's
:class:`~particlesim.mpi.driver.MPISimulation`, then rank 0 scatters (``Scatterv``) the
particles:

* same P as written (and the same slab lattice): each rank gets exactly its own particles in
  the same order and the same slab bounds, so the run continues bit for bit as the
  uninterrupted run with that P;
* another P, or a serial checkpoint: the particles, in id order, go to their owners under
  equal slabs (the owner computed by the same device kernel as migration), then the load is
  balanced as at the start of a run. The MPI run reproduces the serial answer, so the result
  equals the uninterrupted run to round-off (the tests measure it at 1e-9 relative).
"""
import os

import numpy as np

from ..checkpoint import CheckpointError, apply_grid_state, check_state, grid_state, read, scene_of, write
from ..state import ATTRIBUTES
from ..io.perrank import is_per_rank
from .decomposition import uniform_bounds


def _per(name):
    return ATTRIBUTES[name][0]


def _dtype(st, name):
    return st._shape_dtype(name, 1)[1]


def _raise_everywhere(comm, err):
    """Every rank raises ``err`` (a message from rank 0, or None: no error)."""
    err = comm.bcast(err, root=0)
    if err is not None:
        raise CheckpointError(err)


# -- save ------------------------------------------------------------------------------------------

def save(par, path):
    """Write the checkpoint of the MPISimulation ``par`` to ``path``. Collective."""
    from mpi4py import MPI
    comm, rank, size = par.comm, par.rank, par.size
    path = os.fspath(path)
    sim = par.sim
    st = sim.state
    par.n_owned = st.n               # between steps the state holds the owned particles only
    names = st.persistent_names     # scratch and within-step values are not part of the run's state
    local = st.to_host(names)
    counts = np.zeros(size, np.int64)
    comm.Allgather([np.array([st.n], np.int64), MPI.INT64_T], [counts, MPI.INT64_T])
    total = int(counts.sum())
    gathered = {}
    for name in names:
        a = np.ascontiguousarray(local[name], _dtype(st, name))
        if rank == 0:
            recv = np.empty((total,) + a.shape[1:], a.dtype)
            comm.Gatherv(a, [recv, counts * _per(name)], root=0)
            gathered[name] = recv
        else:
            comm.Gatherv(a, None, root=0)
    # each rank's grid state (the rank's grid may have fallen back or grown on its own)
    g = sim.grid
    mine = np.array([1 if g is None or g.build_kind == "sort" else 0, 0 if g is None else g.max_per_cell],
                    np.int64)
    grids = np.zeros((size, 2), np.int64) if rank == 0 else None
    comm.Gather(mine, grids, root=0)
    # the Verlet list's reference positions (owned rows, slot order), if every rank keeps its
    # list: a same-P resume rebuilds that very list (MPISimulation._restore_list)
    ref = par.list_reference()
    keep = bool(comm.allreduce(ref is not None, op=MPI.LAND))
    ref_all = None
    if keep:
        if rank == 0:
            ref_all = np.empty((total, 3), np.float64)
            comm.Gatherv(ref, [ref_all, counts * 3], root=0)
        else:
            comm.Gatherv(ref, None, root=0)
    # model state beyond the particles: must be the same on every rank (it is per-run state)
    extra = sim.checkpoint_extra()
    extras = comm.gather(extra, root=0)
    err = None
    if rank == 0:
        bad = [r for r, e in enumerate(extras) if not _same_extra(e, extra)]
        if bad:
            err = (f"{path}: model {sim.scene['scene']['model']!r} keeps per-rank state "
                   f"({sorted(extra)}) that differs on ranks {bad}: it cannot be checkpointed under MPI")
        else:
            try:
                _write_root(par, path, gathered, counts, grids, extra, ref_all)
            except Exception as e:  # noqa: BLE001 - every rank must hear of it, not wait for it
                err = f"{path}: cannot write the checkpoint ({type(e).__name__}: {e})"
    _raise_everywhere(comm, err)
    comm.Barrier()
    return keep


def _same_extra(a, b):
    if set(a) != set(b):
        return False
    return all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in a)


def _write_root(par, path, gathered, counts, grids, extra, list_ref=None):
    sim, dec = par.sim, par.dec
    ids = gathered["id"]
    order = np.argsort(ids, kind="stable")          # file row k holds rank-order particle order[k]
    rows = np.empty_like(order)
    rows[order] = np.arange(len(order), dtype=order.dtype)
    arrays = {k: v[order] for k, v in gathered.items()}
    any_sort = bool(grids[:, 0].any())
    grid = grid_state(sim)
    if grid is not None:
        grid = {"build": "sort" if any_sort else grid["build"], "max_per_cell": int(grids[:, 1].max())}

    def more(f):
        m = f.create_group("mpi")
        m.attrs["size"] = par.size
        m.attrs["axis"] = dec.axis
        m.attrs["g"] = dec.g
        m.attrs["layers"] = dec.layers
        m.attrs["balance_count"] = par.balance_count
        m.attrs["substeps_request"] = str(getattr(sim, "_substeps_request", sim.substeps))
        m.create_dataset("counts", data=counts)
        m.create_dataset("bounds", data=np.asarray(dec.bounds, np.int64))
        m.create_dataset("rows", data=rows.astype(np.int64))
        m.create_dataset("grid_sort", data=grids[:, 0].astype(np.int8))
        m.create_dataset("max_per_cell", data=grids[:, 1])
        # the step of the next balance check (-1: not yet set): a list keeps it pending
        m.attrs["next_balance"] = -1 if par._next_balance is None else int(par._next_balance)
        if list_ref is not None:
            # file row k: the position of particle k (id order) at its rank's last list build
            m.create_dataset("verlet_ref", data=list_ref[order])

    write(sim, path, arrays, len(ids), grid, extra, more)


# -- load ------------------------------------------------------------------------------------------

def load(path, backend="cpu", comm=None, **kw):
    """The MPISimulation a checkpoint (serial or MPI, any P) holds, on ``comm``. Collective."""
    from mpi4py import MPI

    from .driver import MPISimulation
    comm = comm if comm is not None else MPI.COMM_WORLD
    path = os.fspath(path)
    contents, meta, err = None, None, None
    if comm.rank == 0:
        try:
            contents = read(path, arrays=False)
            if not is_per_rank(contents):   # a per-rank manifest: each rank reads its part below
                contents = read(path)
            # what every rank needs (small): not the particle arrays, not the per-particle rows
            meta = {k: v for k, v in contents.items() if k != "state"}
            if meta["mpi"] is not None:
                meta["mpi"] = {k: v for k, v in meta["mpi"].items() if k not in ("rows", "verlet_ref")}
                meta["mpi"]["has_verlet_ref"] = "verlet_ref" in contents["mpi"]
        except CheckpointError as e:
            err = str(e)
    _raise_everywhere(comm, err)
    meta = comm.bcast(meta, root=0)
    mpi = meta["mpi"]
    substeps = meta["substeps"]
    if mpi is not None and str(mpi.get("substeps_request")) == "auto":
        substeps = "auto"
    par = MPISimulation(scene_of(meta), backend=backend, precision=meta["precision"], comm=comm,
                        substeps=substeps, **kw)
    if is_per_rank(meta):
        from ..io.perrank import restore_checkpoint
        restore_checkpoint(par, meta)    # [output] layout = "per-rank" (particlesim.io.perrank)
    else:
        restore(par, contents, meta)
    return par


def _check_root(par, c):
    """Rank 0: the file's particles fit this run (every attribute, consistent sizes)."""
    path, st, n = c["path"], par.sim.state, c["n"]
    err = check_state(path, c["state"], st.persistent_names, n)   # the serial resume's checks
    if err:
        return err
    m = c["mpi"]
    if m is not None:
        counts, rows = np.asarray(m["counts"]), np.asarray(m["rows"])
        if (counts.sum() != n or np.any(counts < 0) or len(rows) != n
                or not np.array_equal(np.sort(rows), np.arange(n))):
            return f"{path}: corrupt checkpoint: /mpi counts and rows do not describe the {n} particles"
        if len(m["bounds"]) != len(counts) + 1:
            return f"{path}: corrupt checkpoint: /mpi bounds do not match {len(counts)} ranks"
    return None


def _same_layout(par, m):
    """The file was written with this P on the same slab lattice."""
    d = par.dec
    return (m is not None and int(m["size"]) == par.size and int(m["axis"]) == d.axis
            and int(m["g"]) == d.g and int(m["layers"]) == d.layers)


def restore(par, c, meta):
    """Put a checkpoint's particles and run state into ``par`` (built from the same scene).
    ``c``: :func:`~particlesim.checkpoint.read`'s contents on rank 0 (None elsewhere); ``meta``:
    the same without the per-particle arrays (``state``, ``mpi/rows``), on every rank. Collective."""
    from mpi4py import MPI
    comm, rank, size = par.comm, par.rank, par.size
    sim, st, dec = par.sim, par.sim.state, par.dec
    m = meta["mpi"]
    _raise_everywhere(comm, _check_root(par, c) if rank == 0 else None)
    same = _same_layout(par, m)
    counts = np.zeros(size, np.int64)
    if same:
        dec.set_bounds(np.asarray(m["bounds"], np.int64))
        par.balance_count = int(m["balance_count"])
        counts[:] = np.asarray(m["counts"], np.int64)
        if rank == 0:
            rows = np.asarray(c["mpi"]["rows"], np.int64)
            arrays = {k: c["state"][k][rows] for k in st.persistent_names}
    else:
        dec.set_bounds(uniform_bounds(dec.g, size))
        par.balance_count = 0
    par._update_lattice()
    if not same and rank == 0:
        arrays, counts[:] = _by_owner(par, {k: c["state"][k] for k in st.persistent_names})
    comm.Bcast([counts, MPI.INT64_T], root=0)
    local = {}
    for name in st.persistent_names:
        per, dt = _per(name), _dtype(st, name)
        recv = np.empty((int(counts[rank]),) + ((per,) if per > 1 else ()), dt)
        if rank == 0:
            comm.Scatterv([np.ascontiguousarray(arrays[name], dt), counts * per], recv, root=0)
        else:
            comm.Scatterv(None, recv, root=0)
        local[name] = recv
    if same and m.get("has_verlet_ref"):
        recv = np.empty((int(counts[rank]), 3), np.float64)
        if rank == 0:
            comm.Scatterv([np.ascontiguousarray(np.asarray(c["mpi"]["verlet_ref"], np.float64)[rows]), counts * 3],
                          recv, root=0)
        else:
            comm.Scatterv(None, recv, root=0)
        par._list_restore = recv
    if same and int(m.get("next_balance", -1)) >= 0:
        par._next_balance = int(m["next_balance"])
    _finish_restore(par, local, int(counts[rank]), meta, same)


def _finish_restore(par, local, n, meta, same):
    """The end of a restore, on every rank: this rank's ``n`` particles (``local``: name -> host
    array), a balance when the layout is new, the shared run state and this rank's grid."""
    comm, size = par.comm, par.size
    sim, st = par.sim, par.sim.state
    m = meta["mpi"]
    st.set(n, **local)
    par.n_owned = st.n
    if not same and size > 1 and par.settings["balance"]:
        par.rebalance(force=False)
    # the run state every rank shares
    sim.step_count = int(meta["step"])
    sim.time = float(meta["time"])
    if sim.substeps != meta["substeps"]:
        sim.substeps = int(meta["substeps"])
        sim._set_inner_dt()
    sim.restore_extra(meta["extra"])
    # this rank's grid, sized for its particles, with its adaptive state
    if par._g0 is not None:
        par._make_grid()
        if same:
            apply_grid_state(sim, {"build": "sort" if int(m["grid_sort"][comm.rank]) else par._g0["build"],
                                   "max_per_cell": int(m["max_per_cell"][comm.rank])})
        else:
            apply_grid_state(sim, meta["grid"])
    par.n_owned = st.n
    par._n_after = st.n
    par.n_ghost = 0
    comm.Barrier()


def _by_owner(par, arrays):
    """Rank 0: ``arrays`` sorted by id, then grouped by owning rank (counts per rank), the owner
    computed by the migration kernel on the serial grid's lattice."""
    sim, be = par.sim, par.sim.be
    order = np.argsort(arrays["id"], kind="stable")
    arrays = {k: v[order] for k, v in arrays.items()}
    n = len(order)
    if par.size == 1 or n == 0:
        return arrays, np.array([n] + [0] * (par.size - 1), np.int64)
    pos = be.asarray(np.ascontiguousarray(np.asarray(arrays["pos"]).T, sim.dtype))
    cells, owners = be.empty(n, np.int64), be.empty(n, np.int64)
    mg = par.migrator
    mg.ks.launch("k_mpi_cells", n, pos, 0, par.dec.axis, par.ga, par.dec.g, mg.cell_owner_dev, cells, owners)
    own = be.to_host(owners)[:n]
    by = np.argsort(own, kind="stable")           # stable: id order within each rank
    return {k: v[by] for k, v in arrays.items()}, np.bincount(own, minlength=par.size).astype(np.int64)


# -- the CLI's trajectory on resume ----------------------------------------------------------------

def open_resume_writer(par, path):
    """The trajectory of a resumed run, appended after the checkpoint's step (frames written
    after it, before a crash, are dropped): rank 0 opens it, other ranks get a stand-in. Collective."""
    from .driver import _NullWriter
    layout = par.output_layout()
    if layout == "mpio":
        raise ValueError(f"{path}: [output] layout = 'mpio': a trajectory written through the mpio driver is "
                         f"not resumed (use 'per-rank', whose resume starts a new segment)")
    if layout == "per-rank":
        from ..io.perrank import PerRankWriter
        return PerRankWriter(par, path, resume=True)   # a new segment of rank files
    total = par.n
    if par.rank != 0:
        return _NullWriter()
    from ..io import open_trajectory
    return open_trajectory(par.sim, path, total, resume=True)
