"""Per-rank output under MPI: each rank writes its own HDF5 files, joined by HDF5 virtual datasets.

``[output] layout`` (``particlesim.scene``) chooses how an MPI run writes frames and checkpoints:

* ``"gathered"`` (the default): every frame and checkpoint is gathered (``Gatherv``) to rank 0,
  which writes one file (:mod:`particlesim.io.h5md`, :mod:`particlesim.mpi.checkpoint`).
* ``"per-rank"``: every rank writes its own files, in parallel; rank 0 writes one small H5MD
  *master* file whose per-particle datasets are HDF5 virtual datasets (VDS) mapping onto the
  rank files, so particlesim's :class:`~particlesim.io.Trajectory`, h5py and MDAnalysis read one
  trajectory. Serial h5py supports virtual datasets; no MPI-enabled HDF5 is needed.
* ``"auto"``: ``"per-rank"`` when the run has more than one rank and at least
  :data:`AUTO_PER_RANK_ABOVE` particles, else ``"gathered"``.
* ``"mpio"``: one shared file written by every rank through h5py's ``mpio`` driver
  (:class:`MpioWriter`; checkpoints take the per-rank layout); needs an h5py built against a
  parallel HDF5 (``h5py.get_config().mpi``). Without it the scene is refused with a one-line
  error (``particlesim.scene``, :func:`mpio_problem`). Never run: no such h5py was available.

Trajectory layout (``layout = "per-rank"``)
-------------------------------------------
Frames are whole and in id order: particle ``id`` is row ``id`` of a frame of ``C`` rows (``C``,
the *row capacity*, is fixed when the file is created: the largest of the particle count, the
largest id + 1 and the state's capacity). The rows are cut into P blocks of ``B = ceil(C / P)``;
at each frame every rank sends its particles to the rank whose block holds their ids (one
``Alltoallv`` of packed rows, every field of a particle together: a rank receives at most ``B``
rows) and writes that block to its own file. The master's ``value`` datasets map row block r of every frame onto rank r's file::

    run.h5                       master: the H5MD layout of particlesim.io.h5md, except that
                                 particles/all/{position,velocity,id,<extra>}/value are virtual
                                 datasets (frames, C[, k]) with the writer's fill values (NaN,
                                 id -1) where no particle has that id;
                                 step, time, box/edges and the observables are plain datasets
      /parameters/particlesim/per_rank      attrs: layout, capacity (C), segments
        segment_000 ...          attrs: first (frame), frames (-1: open, grows), size (P), block (B)
                                 files (P,) str: rank files, relative to the master's directory
    run.h5.ranks/s000-r00000.h5  rank 0's block of every frame of segment 0:
        attrs                    format = "particlesim-rank-frames", rank, size, segment,
                                 id_lo (first id of the block), block (B), master
        position (frames, B, 3), velocity (frames, B, 3), id (frames, B) int64 fill -1,
        <extra> (frames, B[, k]), step (frames,) (fill STEP_FILL: written after the values)

The unlimited mappings make the master follow the rank files as they grow: rank 0 only
appends ``step``, ``time``, ``box/edges`` and the observables per frame. A resumed run (any
number of ranks) starts a new *segment*: the master is rewritten (atomically) with the old
segments' mappings cut to the frames kept and a new set of rank files from the resume frame on.

Ids must lie in ``[0, C)``: models with dense ids (DEM, boids, SPH, cellular without births past
the capacity) qualify; a frame with an id at or past ``C`` (e.g. Reeves emitters that have given
birth to more particles than the state's capacity) raises a ``ValueError`` naming the file, the id
and ``C`` on every rank (use ``layout = "gathered"`` for such a run).

Observables: the master holds ``kinetic_energy`` and ``particle_count``, reduced over the ranks
(``allreduce``: the last bits of the kinetic energy depend on P). A model's other observables are
computed on the whole gathered state and are written by the ``"gathered"`` layout only. Extra
per-particle fields (``frame_extra``) are computed on each rank's own particles: a field that
depends on the whole frame (the cellular model's colour scale, normalised by the frame's largest
generation) is normalised per rank.

Kill safety (docs/reliability.md): the rank files use the gathered writer's layout rules (one
frame per chunk, every chunk written once and whole, chunk cache off, default HDF5 format, no
SWMR), and a frame is published in the master only after every rank has flushed its values
(an ``allgather`` of their outcome, which also carries a write failure to every rank): values
first, then ``time`` and ``step`` (fill values ``STEP_FILL`` and NaN mark an unfinished frame).
Readers count the master's complete ``step`` entries, as for a gathered file. A resume never
appends to a file a killed run left: it rewrites the small master and opens new rank files.

Memory: while writing, a rank holds its own particles (their host copy and its packed rows),
the rows it receives (at most ``B``) and its block of every field (``B`` rows, allocated at that
fixed size whatever the counts): never the whole frame. :attr:`PerRankWriter.peak_buffer_rows` records the largest buffers allocated.

Per-rank checkpoints (:func:`save_checkpoint`, :func:`restore_checkpoint`)
--------------------------------------------------------------------------
Each rank writes ``{path}.ranks/{token}-r{rank:05d}.h5``, a checkpoint of its own particles in
the serial layout (:mod:`particlesim.checkpoint`, atomic: temporary file, fsync, rename), in
parallel; when every rank has succeeded rank 0 writes ``path`` (atomically): the checkpoint
attributes, the scene, ``/mpi`` as the gathered checkpoint has it (``counts``, ``bounds``,
``grid_sort``, ``max_per_cell``, ...) plus ``layout = "per-rank"``, ``token`` and ``files``, and
``/state/<attribute>`` as virtual datasets concatenating the rank files in rank order (so a serial
run and h5py read it as one state). Renaming ``path`` is the commit: a kill before it leaves the
previous checkpoint and its rank files (another token) untouched; the rank files of earlier
tokens are deleted only after it. Resuming on the same P, each rank reads its own file (its
particles in its order: bitwise); on another P, each rank reads the old files one at a time and
keeps the particles it owns under equal slabs (sorted by id, then balanced), as the gathered
checkpoint's redistribution does (the same result).
"""
import errno
import os
import shutil
import tempfile
import uuid

import h5py
import numpy as np

from .h5md import (CREATOR, FRAME_INTERVAL, H5MD_VERSION, ID_FILL, H5MDError, Trajectory, TrajectoryWriter,
                   _chunk_rows, _errno_of, _fill_for, _h5md_boundary)

LAYOUTS = ("gathered", "per-rank", "auto", "mpio")
#: ``layout = "auto"`` writes per-rank files from this many particles on (with more than one rank):
#: the gathered frame of 2^22 float64 particles (position, velocity, id: 56 bytes each) is 235 MB on
#: rank 0, and rank 0's single stream sets the frame time (docs/mpi.md, "I/O per frame").
AUTO_PER_RANK_ABOVE = 1 << 22
RANK_FORMAT = "particlesim-rank-frames"
_GZIP_LEVEL = 1


def mpio_problem(source):
    """The one-line reason ``layout = "mpio"`` cannot be used here, or None if h5py has MPI."""
    if h5py.get_config().mpi:
        return None
    return (f"{source}: [output] layout: 'mpio' needs h5py built against a parallel HDF5 "
            f"(h5py {h5py.__version__} here has h5py.get_config().mpi = False); use 'per-rank'")


def resolve_layout(scene, size, n_total):
    """The layout an MPI run of ``size`` ranks with ``n_total`` particles writes: "gathered",
    "per-rank" or "mpio" (``"auto"`` resolved, see :data:`AUTO_PER_RANK_ABOVE`)."""
    try:
        layout = scene["output"].get("layout") or "gathered"
    except KeyError:
        layout = "gathered"
    if layout == "auto":
        return "per-rank" if size > 1 and n_total >= AUTO_PER_RANK_ABOVE else "gathered"
    if layout == "mpio":
        problem = mpio_problem(scene.source)
        if problem:
            raise ValueError(problem)
    return layout


def _rank_dir(path):
    return os.fspath(path) + ".ranks"


def _frame_fields(par):
    """This rank's frame: host arrays of its own particles, in id order, as the trajectory
    elements (name -> (n[, k]) array): position, velocity, id and the model's extras."""
    sim = par.sim
    h = sim.host_state(sim.frame_names)
    extra = sim.frame_extra(h) or {}
    out = {"position": h["pos"], "velocity": h["vel"], "id": np.asarray(h["id"], np.int64)}
    for k, v in extra.items():
        out[k] = np.asarray(v)
    ids = out["id"]
    if len(ids) > 1 and np.any(ids[1:] < ids[:-1]):
        order = np.argsort(ids, kind="stable")
        out = {k: v[order] for k, v in out.items()}
    return out


def _elements_of(fields):
    """(name, dtype, trail) of each frame element, position first."""
    return [(k, np.dtype(v.dtype), tuple(v.shape[1:])) for k, v in fields.items()]


# -- the exchange of a frame's rows to the ranks that write their id block -------------------------

class BlockExchange:
    """Row ``id`` of a frame of ``capacity`` rows lives in block ``id // block`` (one per rank).

    :meth:`plan` counts what this rank sends to each block owner (its particles are in id order,
    so each destination's rows are contiguous) and receives from each rank (``Alltoall``); the
    rows themselves then go in one ``Alltoallv`` (:func:`_frame_blocks`)."""

    def __init__(self, comm, capacity):
        self.comm = comm
        self.size = comm.size
        self.capacity = int(capacity)
        self.block = max(1, -(-self.capacity // self.size))
        self.lo = comm.rank * self.block
        self.hi = min(self.capacity, self.lo + self.block)

    def plan(self, ids):
        from mpi4py import MPI
        dest = np.asarray(ids, np.int64) // self.block
        send = np.bincount(dest, minlength=self.size).astype(np.int64)
        recv = np.empty_like(send)
        self.comm.Alltoall([send, MPI.INT64_T], [recv, MPI.INT64_T])
        self.send, self.recv = send, recv
        return int(recv.sum())


def _agree(comm, err):
    """Every rank raises the first rank's failure (``(errno, message, path)`` or None)."""
    errs = comm.allgather(err)
    bad = [e for e in errs if e is not None]
    if bad:
        code, msg, path = bad[0]
        if code is None:
            raise ValueError(msg)
        raise OSError(code, msg, path)


def _oserror(e, what, path):
    code = _errno_of(e) or errno.EIO
    return (code, f"{what}: {os.strerror(code)} ({e})", path)


def _freeze(f, path):
    """Close h5py file ``f`` so that HDF5 writes nothing more to it (after a failed write, as
    the gathered writer does: its descriptor is pointed at a read-only one first)."""
    if f is None:
        return
    try:
        fd = f.id.get_vfd_handle()
        ro = os.open(path, os.O_RDONLY)
        try:
            os.dup2(ro, fd)
        finally:
            os.close(ro)
    except Exception:
        pass
    try:
        f.close()
    except Exception:
        pass


def _h5(path, mode):
    # no chunk cache: chunks reach the file in program order (see particlesim.io.h5md)
    return h5py.File(path, mode, rdcc_nbytes=0)


# -- the rank files --------------------------------------------------------------------------------

class _RankFile:
    """Rank ``rank``'s file of one segment: its block of every frame's fields (see the module
    docstring). Chunks are one frame of ``rows`` rows; only the chunks holding live rows of a
    frame are written (whole, once), the others read as the fill value."""

    def __init__(self, path, rank, size, segment, lo, block, elements, master, compression="gzip"):
        self.path = path
        self.block = block
        self.n_frames = 0
        self.f = f = _h5(path, "w")
        f.attrs["format"] = RANK_FORMAT
        f.attrs.update({"rank": rank, "size": size, "segment": segment, "id_lo": lo, "block": block,
                        "master": master})
        self.ds = {}
        for name, dt, trail in elements:
            row_bytes = dt.itemsize * int(np.prod(trail, dtype=np.int64))
            rows = min(_chunk_rows(block, row_bytes), block)
            kw = {"compression": compression, "shuffle": True,
                  "compression_opts": _GZIP_LEVEL} if compression else {}
            self.ds[name] = f.create_dataset(name, shape=(0, block) + trail, maxshape=(None, block) + trail,
                                             dtype=dt, chunks=(1, rows) + trail,
                                             fillvalue=ID_FILL if name == "id" else _fill_for(dt), **kw)
        self.step = f.create_dataset("step", **TrajectoryWriter._scalar_args(np.int64))
        f.flush()

    def write(self, step, blocks, live_rows):
        """Phase 1 of a frame: the block of every field (name -> (B[, k]) array), only the chunks
        with live rows (``live_rows``: sorted row indices), then a flush; the frame's step after."""
        k = self.n_frames
        for name, ds in self.ds.items():
            ds.resize(k + 1, axis=0)
            if not len(live_rows):
                continue
            rows = ds.chunks[1]
            chunks = np.unique(live_rows // rows)
            # runs of consecutive chunks: one write each, every chunk whole
            cut = np.flatnonzero(np.diff(chunks) != 1) + 1
            for run in np.split(chunks, cut):
                a, b = int(run[0]) * rows, min(self.block, (int(run[-1]) + 1) * rows)
                ds[k, a:b] = blocks[name][a:b]
        self.f.flush()
        self.step.resize(k + 1, axis=0)
        self.step[k] = step
        self.f.flush()
        self.n_frames = k + 1

    def close(self):
        if self.f is None:
            return
        try:
            for ds in self.ds.values():
                if ds.shape[0] > self.n_frames:
                    ds.resize(self.n_frames, axis=0)
            self.f.close()
        finally:
            self.f = None


# -- the master file -------------------------------------------------------------------------------

def _virtual(parent, dsname, dt, trail, capacity, frames, segments, fill):
    """``parent/dsname``: a virtual dataset (frames, capacity, *trail) mapping each segment's row
    blocks onto its rank files' dataset ``parent``'s element name (see the module docstring)."""
    U = h5py.h5s.UNLIMITED
    name = parent.name.rsplit("/", 1)[1]
    z, o = (0,) * len(trail), (1,) * len(trail)
    shape, maxshape = (frames, capacity) + trail, (U, capacity) + trail
    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_fill_value(np.array(fill, dt))
    for seg in segments:
        B = int(seg["block"])
        for r, fname in enumerate(seg["files"]):
            lo, hi = r * B, min(capacity, (r + 1) * B)
            if hi <= lo:
                continue
            vs = h5py.h5s.create_simple(shape, maxshape)
            if seg["frames"] < 0:   # the open segment: every frame the rank file will have
                src = h5py.h5s.create_simple((0, B) + trail, (U, B) + trail)
                vs.select_hyperslab((int(seg["first"]), lo) + z, (U, 1) + o, block=(1, hi - lo) + trail)
                src.select_hyperslab((0, 0) + z, (U, 1) + o, block=(1, hi - lo) + trail)
            else:
                m = int(seg["frames"])
                src = h5py.h5s.create_simple((m, B) + trail, (U, B) + trail)
                vs.select_hyperslab((int(seg["first"]), lo) + z, (m, hi - lo) + trail)
                src.select_hyperslab((0, 0) + z, (m, hi - lo) + trail)
            dcpl.set_virtual(vs, fname.encode(), name.encode(), src)
    h5py.h5d.create(parent.id, dsname.encode(), h5py.h5t.py_create(dt), h5py.h5s.create_simple(shape, maxshape),
                    dcpl=dcpl)
    return parent[dsname]


def _build_master(path, info, segments, kept):
    """Write the master file ``path`` (a new file): ``info`` (box, scene text, capacity, elements,
    observable names), the row-block ``segments`` and the ``kept`` frames' series (step, time,
    edges, observables name -> (steps, times, values)) of a resumed run."""
    steps = kept["step"]
    n = len(steps)
    with h5py.File(path, "w") as f:
        h5 = f.create_group("h5md")
        h5.attrs["version"] = H5MD_VERSION
        h5.create_group("author").attrs["name"] = "particlesim user"
        cr = h5.create_group("creator")
        cr.attrs["name"] = CREATOR
        cr.attrs["version"] = "0.1.0"
        grp = f.create_group("particles/all")
        box = grp.create_group("box")
        kinds = tuple(info["boundary"])
        box.attrs["dimension"] = 3
        box.attrs["boundary"] = np.array([_h5md_boundary(k) for k in kinds], dtype="S8")
        box.attrs["particlesim_boundary"] = np.array(kinds, dtype="S8")
        box.attrs["particlesim_lo"] = np.asarray(info["lo"], np.float64)

        def series(parent, name, dt, data, trail=()):
            args = TrajectoryWriter._scalar_args(dt, trail)
            args["shape"] = (len(data),) + tuple(trail)
            ds = parent.create_dataset(name, **args)
            if len(data):
                ds[...] = data
            return ds

        pos = grp.create_group("position")
        step = series(pos, "step", np.int64, steps)
        tim = series(pos, "time", np.float64, kept["time"])
        edges = box.create_group("edges")
        series(edges, "value", np.float64, kept["edges"], (3,))
        edges["step"], edges["time"] = step, tim
        for name, dt, trail in info["elements"]:
            el = pos if name == "position" else grp.create_group(name)
            fill = ID_FILL if name == "id" else _fill_for(dt)
            _virtual(el, "value", np.dtype(dt), tuple(trail), info["capacity"], n, segments, fill)
            if name != "position":
                el["step"], el["time"] = step, tim
        og = f.create_group("observables")
        for name in info["observables"]:
            s, t, v = kept["observables"].get(name, ((), (), ()))
            g = og.create_group(name)
            series(g, "step", np.int64, np.asarray(s, np.int64))
            series(g, "time", np.float64, np.asarray(t, np.float64))
            series(g, "value", np.float64, np.asarray(v, np.float64))
        params = f.create_group("parameters/particlesim")
        if info.get("scene_text") is not None:
            params.create_dataset("scene_toml", data=str(info["scene_text"]), dtype=h5py.string_dtype())
        pr = params.create_group("per_rank")
        pr.attrs["layout"] = "per-rank"
        pr.attrs["capacity"] = info["capacity"]
        pr.attrs["segments"] = len(segments)
        for s in segments:
            g = pr.create_group(f"segment_{int(s['index']):03d}")
            for k in ("index", "first", "frames", "size", "block"):
                g.attrs[k] = int(s[k])
            g.create_dataset("files", data=np.array(s["files"], dtype=object), dtype=h5py.string_dtype())


def _read_master(path):
    """What a resume needs from master ``path``: its info (elements, capacity, box, observable
    names), segments, and the complete frames' series (via :class:`Trajectory`)."""
    with Trajectory(path) as t:
        f = t._file
        pr = f.get("parameters/particlesim/per_rank")
        if pr is None:
            raise H5MDError(f"{path}: not a per-rank master file (no parameters/particlesim/per_rank); "
                            f"it was written with [output] layout = 'gathered'")
        n = t.n_frames
        grp = f["particles/all"]
        # the frame interval (MDAnalysis's ts.dt) is bookkeeping that observable_names leaves out
        names = list(t.observable_names) + ([FRAME_INTERVAL] if f"observables/{FRAME_INTERVAL}" in f else [])
        info = {"lo": t.box_lo, "boundary": list(t.boundary_kinds), "capacity": int(pr.attrs["capacity"]),
                "scene_text": t.scene_text, "observables": names, "elements": []}
        for name in t.field_names:
            v = grp[name]["value"]
            info["elements"].append((name, np.dtype(v.dtype), tuple(v.shape[2:])))
        segments = []
        for key in sorted(pr):
            g = pr[key]
            s = {k: int(g.attrs[k]) for k in ("index", "first", "frames", "size", "block")}
            s["files"] = [x.decode() if isinstance(x, bytes) else str(x) for x in g["files"][()]]
            segments.append(s)
        kept = {"step": t.steps, "time": t.times,
                "edges": grp["box/edges/value"][:n], "observables": {}}
        for name in names:
            kept["observables"][name] = t.observable(name)
    return info, segments, kept


class PerRankWriter:
    """The trajectory of an MPI run in the per-rank layout (module docstring). Collective:
    every rank constructs it, calls :meth:`write_frame` for every frame and :meth:`close`.

    Parameters
    ----------
    par : MPISimulation
    path : str
        The master file; the rank files go to ``path + ".ranks/"``.
    overwrite : bool
        Replace an existing master (and its rank files).
    resume : bool
        Continue ``path`` after ``par``'s step (frames after it are dropped) with a new segment
        of rank files for this run's ranks; a missing file is created.
    compression : str or None
        Filter of the rank files' values (gzip level 1, as the gathered writer).
    """

    per_rank = True   # MPISimulation.write_frame hands the frame to every rank's writer

    def __init__(self, par, path, overwrite=False, resume=False, compression="gzip"):
        comm = par.comm
        self.comm, self.rank, self.size = comm, comm.rank, comm.size
        self.path = os.fspath(path)
        self.n_frames = 0
        self._master = None
        self._rank = None
        self._failed = None
        #: the largest buffers this writer allocated: rows received for one field, and the block
        #: (both <= ``block``), and this rank's own rows of the frame
        self.peak_buffer_rows = {"received": 0, "block": 0, "own": 0}
        sim = par.sim
        fields = _frame_fields(par)
        elements = _elements_of(fields)
        st = sim.state
        n_total = int(comm.allreduce(st.n))
        max_id = int(comm.allreduce(int(fields["id"].max()) if len(fields["id"]) else -1, op=_max()))
        capacity = int(comm.allreduce(int(st.capacity), op=_max()))
        capacity = max(n_total, max_id + 1, capacity, 1)
        box = sim.scene["box"]
        info = {"lo": box["lo"], "boundary": list(box["boundary"]), "capacity": capacity,
                "scene_text": sim.scene.text, "elements": elements,
                "observables": ["kinetic_energy", "particle_count", FRAME_INTERVAL]}
        self._edges = np.asarray(box["hi"], float) - np.asarray(box["lo"], float)
        err, plan = None, None
        if self.rank == 0:
            try:
                plan = self._plan(info, overwrite, resume, sim.step_count)
            except (OSError, H5MDError, ValueError, KeyError) as e:
                err = (getattr(e, "errno", None) or errno.EIO, f"cannot open the per-rank trajectory ({e})",
                       self.path)
        _agree(comm, err)
        plan = comm.bcast(plan, root=0)
        self.info, segments, kept = plan
        self.capacity = int(self.info["capacity"])
        self.ex = BlockExchange(comm, self.capacity)
        seg = segments[-1]
        folder = os.path.dirname(os.path.abspath(self.path))
        own = os.path.join(folder, seg["files"][self.rank])
        err = None
        try:
            self._rank = _RankFile(own, self.rank, self.size, seg["index"], self.ex.lo, self.ex.block,
                                   [(n, np.dtype(d), tuple(t)) for n, d, t in self.info["elements"]],
                                   os.path.basename(self.path), compression)
        except OSError as e:
            err = _oserror(e, "cannot create the rank file", own)
        _agree(comm, err)
        err = None
        if self.rank == 0:
            try:
                self._commit_master(segments, kept)
            except (OSError, ValueError) as e:
                err = _oserror(e, "cannot write the master file", self.path)
        _agree(comm, err)
        self.n_frames = len(kept["step"])
        self._last_step = int(kept["step"][-1]) if self.n_frames else None
        self._last_time = float(kept["time"][-1]) if self.n_frames else None
        # the first frame's interval is the planned one (every x dt); later frames measure theirs
        self._planned_interval = float(sim.scene["output"]["every"]) * float(sim.dt)

    # -- opening (rank 0) ------------------------------------------------------------------------
    def _plan(self, info, overwrite, resume, step):
        """Rank 0: (info, segments, kept frames) of the master to write."""
        rdir = _rank_dir(self.path)
        base = os.path.basename(rdir)
        exists = os.path.exists(self.path)
        if exists and not (overwrite or resume):
            raise FileExistsError(errno.EEXIST, "trajectory file exists (pass overwrite=True to replace it)",
                                  self.path)
        if resume and exists:
            old, segments, kept = _read_master(self.path)
            n_keep = int(np.searchsorted(kept["step"], int(step), side="right"))
            last = int(kept["step"][n_keep - 1]) if n_keep else None
            obs = {}
            for name, (s, t, v) in kept["observables"].items():
                m = 0 if last is None else int(np.searchsorted(s, last, side="right"))
                obs[name] = (s[:m], t[:m], v[:m])
            kept = {"step": kept["step"][:n_keep], "time": kept["time"][:n_keep],
                    "edges": kept["edges"][:n_keep], "observables": obs}
            names = [e[0] for e in info["elements"]]
            if names != [e[0] for e in old["elements"]]:
                raise ValueError(f"the run's fields {names} are not the file's {[e[0] for e in old['elements']]}")
            info = dict(info, capacity=max(int(old["capacity"]), 1), elements=old["elements"])
            cut = []
            for i, s in enumerate(segments):   # each old segment keeps its frames before n_keep
                end = segments[i + 1]["first"] if i + 1 < len(segments) else None
                frames = s["frames"] if s["frames"] >= 0 else None
                stop = n_keep if end is None else min(end, n_keep)
                if frames is not None:
                    stop = min(stop, s["first"] + frames)
                if stop > s["first"]:
                    cut.append(dict(s, frames=stop - s["first"]))
            segments = cut
            index = max([s["index"] for s in segments] + [-1]) + 1
        else:
            if os.path.isdir(rdir):
                shutil.rmtree(rdir)   # overwrite: the old run's rank files go with its master
            segments, index = [], 0
            kept = {"step": np.zeros(0, np.int64), "time": np.zeros(0), "edges": np.zeros((0, 3)),
                    "observables": {}}
        os.makedirs(rdir, exist_ok=True)
        B = max(1, -(-int(info["capacity"]) // self.size))
        files = [f"{base}/s{index:03d}-r{r:05d}.h5" for r in range(self.size)]
        for fn in files:   # left by an earlier attempt at this segment (not in any master)
            p = os.path.join(os.path.dirname(os.path.abspath(self.path)), fn)
            if os.path.exists(p):
                os.unlink(p)
        segments.append({"index": index, "first": len(kept["step"]), "frames": -1, "size": self.size,
                         "block": B, "files": files})
        return info, segments, kept

    def _commit_master(self, segments, kept):
        """Rank 0: write the master to a temporary file, fsync, rename over ``path``, and open
        it for the per-frame series."""
        folder = os.path.dirname(os.path.abspath(self.path))
        fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(self.path) + ".", suffix=".master", dir=folder)
        os.close(fd)
        try:
            _build_master(tmp, self.info, segments, kept)
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)     # mkstemp made it private; a trajectory is not
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise
        self._master = m = _h5(self.path, "r+")
        grp = m["particles/all"]
        self._step, self._time = grp["position/step"], grp["position/time"]
        self._edges_ds = grp["box/edges/value"]
        self._obs = {name: (m[f"observables/{name}/step"], m[f"observables/{name}/time"],
                            m[f"observables/{name}/value"]) for name in self.info["observables"]}

    # -- writing ---------------------------------------------------------------------------------
    def write_frame(self, par):
        """Write ``par``'s current frame (collective; after the caller's NaN/Inf check)."""
        if self._failed is not None:
            raise OSError(self._failed[0], f"writer failed earlier: {self._failed[1]}", self._failed[2])
        sim = par.sim
        step, time = int(sim.step_count), float(sim.time)
        if self._last_step is not None and step <= self._last_step:
            raise ValueError(f"step {step} does not follow the last written step {self._last_step}")
        fields = _frame_fields(par)
        ids = fields["id"]
        # the observables every model has, reduced over the ranks (collective, before any write)
        ke, count = _frame_sums(par, ids, self.capacity, self.path, step)
        blocks, rows = _frame_blocks(self.ex, fields, self.info["elements"], self.peak_buffer_rows)
        err = None
        # blocks of every field are kept until the frame is written (B rows each), so the rank
        # file writes its chunks field by field in one phase
        try:
            self._rank.write(step, blocks, rows)
        except OSError as e:
            err = _oserror(e, f"cannot write trajectory frame {self.n_frames} (step {step})", self._rank.path)
        del blocks
        self._check(err)
        err = None
        if self.rank == 0:
            try:
                interval = self._planned_interval if self._last_time is None else time - self._last_time
                self._publish(step, time, {"kinetic_energy": ke, "particle_count": count,
                                           FRAME_INTERVAL: interval})
            except OSError as e:
                err = _oserror(e, f"cannot write trajectory frame {self.n_frames} (step {step})", self.path)
        self._check(err)
        self.n_frames += 1
        self._last_step = step
        self._last_time = time

    def _check(self, err):
        errs = self.comm.allgather(err)
        bad = [e for e in errs if e is not None]
        if bad:
            self._failed = bad[0]
            if self._rank is not None:
                _freeze(self._rank.f, self._rank.path)
                self._rank.f = None
            if self._master is not None:
                _freeze(self._master, self.path)
                self._master = None
            raise OSError(*bad[0])

    def _publish(self, step, time, obs):
        """Rank 0, after every rank flushed its values: the frame's box and observables, a flush,
        then time and step (which make the frame count), a flush."""
        k = self.n_frames
        self._edges_ds.resize(k + 1, axis=0)
        self._edges_ds[k] = self._edges
        for name, v in obs.items():
            ds = self._obs[name][2]
            j = ds.shape[0]
            ds.resize(j + 1, axis=0)
            ds[j] = v
        self._master.flush()
        for name in obs:
            for ds, v in ((self._obs[name][1], time), (self._obs[name][0], step)):
                j = ds.shape[0]
                ds.resize(j + 1, axis=0)
                ds[j] = v
        self._time.resize(k + 1, axis=0)
        self._time[k] = time
        self._step.resize(k + 1, axis=0)
        self._step[k] = step
        self._master.flush()

    def close(self):
        """Close the rank files and the master (collective; silent after a failed write)."""
        err = None
        try:
            if self._rank is not None:
                self._rank.close()
        except OSError as e:
            err = _oserror(e, "cannot close the rank file", self._rank.path)
        finally:
            self._rank = None
        try:
            if self._master is not None:
                self._master.close()
        except OSError as e:
            err = err or _oserror(e, "cannot close the master file", self.path)
        finally:
            self._master = None
        if self._failed is None:
            self._check(err)


def _frame_sums(par, ids, capacity, path, step):
    """(kinetic energy, particle count) of the frame over all ranks, in one ``Allreduce``, which
    also carries the ids' range: every rank raises the same ValueError if any rank's frame has an
    id outside [0, capacity)."""
    from mpi4py import MPI
    hi = int(ids.max()) if len(ids) else -1
    lo = int(ids.min()) if len(ids) else 0
    # the sum of the ranks' kinetic energies, as MPISimulation.kinetic_energy; the ids' range as
    # counts of rows outside it (exact in float64)
    mine = np.array([float(par.sim.kinetic_energy()), float(len(ids)), float(hi >= capacity), float(lo < 0)])
    tot = np.empty_like(mine)
    par.comm.Allreduce([mine, MPI.DOUBLE], [tot, MPI.DOUBLE], op=MPI.SUM)
    if tot[2] or tot[3]:
        bad = _allmax(par.comm, (max(hi, -1), -min(lo, 0)))
        raise ValueError(f"{path}: [output] layout = 'per-rank' puts particle id i at row i of a "
                         f"{capacity}-row frame, but this frame (step {step}) has id "
                         f"{bad[0] if bad[0] >= capacity else -bad[1]}: write this run with "
                         f"layout = 'gathered'")
    return float(tot[0]), float(tot[1])


def _record_dtype(elements):
    """One row of every field of a frame, packed (the one message of the id-block exchange)."""
    return np.dtype([(name, np.dtype(dt), tuple(trail)) for name, dt, trail in elements])


def _frame_blocks(ex, fields, elements, peak):
    """This rank's block of every field of the frame (name -> (B[, k]) array, fill values where no
    particle has the id) and the sorted rows of the block that hold particles. Collective: the
    counts (``Alltoall``), then every field of every row in one ``Alltoallv`` of packed rows.
    ``peak`` records the buffer sizes (rows)."""
    ids = fields["id"]
    rec = _record_dtype(elements)
    own = np.empty(len(ids), rec)              # this rank's rows, packed: its own particles
    for name, dt, trail in elements:
        own[name] = fields[name]
    recv_n = ex.plan(ids)
    got = np.empty(recv_n, rec)                # at most B rows: ids are unique
    ex.comm.Alltoallv([own.view(np.uint8), ex.send * rec.itemsize], [got.view(np.uint8), ex.recv * rec.itemsize])
    del own
    at = got["id"] - ex.lo
    peak["own"] = max(peak["own"], len(ids))
    peak["received"] = max(peak["received"], recv_n)
    blocks = {}
    for name, dt, trail in elements:
        dt = np.dtype(dt)
        block = np.full((ex.block,) + tuple(trail), ID_FILL if name == "id" else _fill_for(dt), dt)
        block[at] = got[name]
        peak["block"] = max(peak["block"], block.shape[0])
        blocks[name] = block
    return blocks, np.sort(at)


def _max():
    from mpi4py import MPI
    return MPI.MAX


def _allmax(comm, values):
    """Element-wise maximum over the ranks of a few int64 ``values``."""
    from mpi4py import MPI
    a = np.asarray(values, np.int64)
    out = np.empty_like(a)
    comm.Allreduce([a, MPI.INT64_T], [out, MPI.INT64_T], op=MPI.MAX)
    return out


# -- per-rank checkpoints --------------------------------------------------------------------------

_PART = r"^(?P<token>\d{12}-[0-9a-f]{8})-r\d{5}\.h5(?P<tmp>\.tmp-(?P<pid>\d+))?$"


def _s(v):
    return v.decode() if isinstance(v, bytes) else str(v)


def _raise_all(comm, err):
    """Every rank raises the first failure (a message) as a CheckpointError."""
    from ..checkpoint import CheckpointError
    bad = [e for e in comm.allgather(err) if e is not None]
    if bad:
        raise CheckpointError(bad[0])


def save_checkpoint(par, path):
    """Write the checkpoint of the MPISimulation ``par`` to ``path`` in the per-rank layout
    (module docstring): every rank its own file, in parallel, then rank 0 the manifest ``path``
    (the commit). Collective; a failure on any rank raises the same CheckpointError everywhere."""
    from ..checkpoint import _pid_alive, grid_state, write
    from ..mpi.checkpoint import _same_extra
    comm, rank, size = par.comm, par.rank, par.size
    path = os.fspath(path)
    sim, st = par.sim, par.sim.state
    par.n_owned = st.n
    folder = os.path.dirname(os.path.abspath(path))
    rdir = _rank_dir(path)
    token = comm.bcast(f"{int(sim.step_count):012d}-{uuid.uuid4().hex[:8]}" if rank == 0 else None, root=0)
    err = None
    if rank == 0:
        try:
            os.makedirs(rdir, exist_ok=True)
        except OSError as e:
            err = f"{path}: cannot create {rdir} ({e})"
    _raise_all(comm, err)
    names = st.persistent_names
    local = st.to_host(names)
    counts = np.array(comm.allgather(int(st.n)), np.int64)
    g = sim.grid
    mine = (1 if g is None or g.build_kind == "sort" else 0, 0 if g is None else int(g.max_per_cell))
    grids = np.array(comm.allgather(mine), np.int64)
    extra = sim.checkpoint_extra()
    extras = comm.allgather(extra)
    bad = [r for r, e in enumerate(extras) if not _same_extra(e, extras[0])]
    if bad:
        _raise_all(comm, f"{path}: model {sim.scene['scene']['model']!r} keeps per-rank state "
                         f"({sorted(extra)}) that differs on ranks {bad}: it cannot be checkpointed under MPI")
    rel = [f"{os.path.basename(rdir)}/{token}-r{r:05d}.h5" for r in range(size)]
    own = os.path.join(folder, rel[rank])

    def part(f):
        m = f.create_group("mpi")
        m.attrs.update({"layout": "per-rank-part", "rank": rank, "size": size, "token": token})

    err = None
    try:
        write(sim, own, local, st.n, grid_state(sim), extra, part)
    except OSError as e:
        err = f"{own}: cannot write the checkpoint ({type(e).__name__}: {e})"
    _raise_all(comm, err)
    err = None
    if rank == 0:
        dec = par.dec
        grid = grid_state(sim)
        if grid is not None:
            grid = {"build": "sort" if grids[:, 0].any() else grid["build"], "max_per_cell": int(grids[:, 1].max())}
        shapes = {k: (np.dtype(v.dtype), tuple(v.shape[1:])) for k, v in local.items()}

        def manifest(f):
            m = f.create_group("mpi")
            m.attrs.update({"layout": "per-rank", "token": token, "size": size, "axis": dec.axis, "g": dec.g,
                            "layers": dec.layers, "balance_count": par.balance_count,
                            "substeps_request": str(getattr(sim, "_substeps_request", sim.substeps))})
            m.create_dataset("counts", data=counts)
            m.create_dataset("bounds", data=np.asarray(dec.bounds, np.int64))
            m.create_dataset("grid_sort", data=grids[:, 0].astype(np.int8))
            m.create_dataset("max_per_cell", data=grids[:, 1])
            m.create_dataset("files", data=np.array(rel, dtype=object), dtype=h5py.string_dtype())
            # /state: the rank files' rows, concatenated in rank order (one view for h5py and a
            # serial resume)
            total = int(counts.sum())
            offs = np.concatenate([[0], np.cumsum(counts)])
            for name, (dt, trail) in shapes.items():
                shape = (total,) + trail
                dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
                z = (0,) * len(trail)
                for r in range(size):
                    c = int(counts[r])
                    if c == 0:
                        continue
                    vs = h5py.h5s.create_simple(shape)
                    vs.select_hyperslab((int(offs[r]),) + z, (c,) + trail)
                    src = h5py.h5s.create_simple((c,) + trail)
                    dcpl.set_virtual(vs, rel[r].encode(), f"state/{name}".encode(), src)
                h5py.h5d.create(f["state"].id, name.encode(), h5py.h5t.py_create(dt), h5py.h5s.create_simple(shape),
                                dcpl=dcpl)

        try:
            write(sim, path, {}, int(counts.sum()), grid, extra, manifest)
        except OSError as e:
            err = f"{path}: cannot write the checkpoint ({type(e).__name__}: {e})"
        if err is None:
            # the manifest is committed: the parts of earlier checkpoints (other tokens) can go
            import re
            pat = re.compile(_PART)
            for fn in os.listdir(rdir):
                hit = pat.match(fn)
                if not hit or hit.group("token") == token:
                    continue
                if hit.group("tmp") and _pid_alive(int(hit.group("pid"))):
                    continue
                try:
                    os.unlink(os.path.join(rdir, fn))
                except OSError:
                    pass
    _raise_all(comm, err)


def is_per_rank(contents):
    """Whether checkpoint contents (``particlesim.checkpoint.read``) are a per-rank manifest."""
    m = contents.get("mpi")
    return m is not None and _s(m.get("layout", "")) == "per-rank"


def _owners(par, pos):
    """Owning rank of each row of host positions ``pos`` (n, 3) under ``par``'s current bounds,
    from the migration kernel on the serial grid's lattice."""
    sim, be, mg = par.sim, par.sim.be, par.migrator
    n = len(pos)
    if par.size == 1 or n == 0:
        return np.zeros(n, np.int64)
    dpos = be.asarray(np.ascontiguousarray(np.asarray(pos).T, sim.dtype))
    cells, owners = be.empty(n, np.int64), be.empty(n, np.int64)
    mg.ks.launch("k_mpi_cells", n, dpos, 0, par.dec.axis, par.ga, par.dec.g, mg.cell_owner_dev, cells, owners)
    return be.to_host(owners)[:n]


def restore_checkpoint(par, meta):
    """Put a per-rank checkpoint (``meta``: the manifest's contents without particle arrays, on
    every rank) into ``par``. Same P and slab lattice: each rank reads its own file (bitwise);
    otherwise each rank reads the old files one at a time and keeps its particles. Collective."""
    from ..checkpoint import CheckpointError, check_state, read
    from ..mpi.checkpoint import _finish_restore, _same_layout
    from ..mpi.decomposition import uniform_bounds
    comm, rank, size = par.comm, par.rank, par.size
    st, dec = par.sim.state, par.dec
    m = meta["mpi"]
    folder = os.path.dirname(os.path.abspath(meta["path"]))
    files = [os.path.join(folder, _s(x)) for x in m["files"]]
    counts = np.asarray(m["counts"], np.int64)
    token = _s(m["token"])
    names = st.persistent_names
    same = _same_layout(par, m)

    def part(i):
        c = read(files[i])
        pm = c["mpi"] or {}
        if _s(pm.get("token", "")) != token or int(pm.get("rank", -1)) != i:
            raise CheckpointError(f"{files[i]}: not rank {i}'s part of checkpoint {meta['path']} (token {token})")
        e = check_state(files[i], c["state"], names, int(counts[i]))
        if e:
            raise CheckpointError(e)
        return c["state"]

    err, local = None, None
    if len(files) != len(counts):
        err = f"{meta['path']}: corrupt checkpoint: {len(files)} rank files for {len(counts)} ranks"
    elif same:
        try:
            a = part(rank)
            local = {k: a[k] for k in names}
        except CheckpointError as e:
            err = str(e)
    _raise_all(comm, err)
    if same:
        dec.set_bounds(np.asarray(m["bounds"], np.int64))
        par.balance_count = int(m["balance_count"])
        par._update_lattice()
    else:
        dec.set_bounds(uniform_bounds(dec.g, size))
        par.balance_count = 0
        par._update_lattice()
        kept = []
        try:
            for i in range(len(files)):     # one old file in memory at a time
                if counts[i] == 0:
                    continue
                a = part(i)
                mine = _owners(par, a["pos"]) == rank
                kept.append({k: a[k][mine] for k in names})
                del a
        except CheckpointError as e:
            err = str(e)
        _raise_all(comm, err)
        if kept:
            local = {k: np.concatenate([p[k] for p in kept]) for k in names}
            order = np.argsort(local["id"], kind="stable")   # a rank's particles are in id order
            local = {k: v[order] for k, v in local.items()}
        else:
            local = {k: np.zeros((0,) + st.to_host([k])[k].shape[1:], st.to_host([k])[k].dtype) for k in names}
    _finish_restore(par, local, len(local["id"]), meta, same)


# -- layout = "mpio": one shared file through h5py's mpio driver (needs h5py built with MPI) -------

class MpioWriter:
    """``[output] layout = "mpio"``: one H5MD file that every rank writes through h5py's ``mpio``
    driver (an h5py built against a parallel HDF5: ``h5py.get_config().mpi``). Frames are whole
    and in id order as in the per-rank layout (row = id, the id blocks of :class:`BlockExchange`):
    each rank writes its block's rows of every per-particle ``value`` (independent writes, no
    compression: HDF5 writes filtered chunks only collectively); extents change collectively, and
    rank 0 writes ``step``, ``time``, the box and the observables. The file is the gathered
    layout's (real datasets, no virtual ones), read by any HDF5. A killed parallel writer leaves
    what HDF5's parallel metadata cache had written: the per-frame kill safety of the other
    layouts is not claimed here, and ``--resume`` does not append to such a file.

    Not run: no MPI-enabled h5py was available where this was written (docs/mpi.md)."""

    per_rank = True

    def __init__(self, par, path, overwrite=False):
        problem = mpio_problem(par.scene.source)
        if problem:
            raise ValueError(problem)
        comm = par.comm
        self.comm, self.rank = comm, comm.rank
        self.path = os.fspath(path)
        sim, st = par.sim, par.sim.state
        fields = _frame_fields(par)
        self.elements = _elements_of(fields)
        n_total = int(comm.allreduce(st.n))
        max_id = int(comm.allreduce(int(fields["id"].max()) if len(fields["id"]) else -1, op=_max()))
        self.capacity = max(n_total, max_id + 1, int(comm.allreduce(int(st.capacity), op=_max())), 1)
        self.ex = BlockExchange(comm, self.capacity)
        self.peak_buffer_rows = {"received": 0, "block": 0, "own": 0}
        exists = comm.bcast(os.path.exists(self.path) if self.rank == 0 else None, root=0)
        if exists and not overwrite:
            raise FileExistsError(errno.EEXIST, "trajectory file exists (pass overwrite=True to replace it)",
                                  self.path)
        box = sim.scene["box"]
        self._edges = np.asarray(box["hi"], float) - np.asarray(box["lo"], float)
        self.f = f = h5py.File(self.path, "w", driver="mpio", comm=comm)
        # every structural call below is collective: every rank makes the same ones
        h5 = f.create_group("h5md")
        h5.attrs["version"] = H5MD_VERSION
        h5.create_group("author").attrs["name"] = "particlesim user"
        cr = h5.create_group("creator")
        cr.attrs["name"] = CREATOR
        cr.attrs["version"] = "0.1.0"
        grp = f.create_group("particles/all")
        b = grp.create_group("box")
        kinds = tuple(box["boundary"])
        b.attrs["dimension"] = 3
        b.attrs["boundary"] = np.array([_h5md_boundary(k) for k in kinds], dtype="S8")
        b.attrs["particlesim_boundary"] = np.array(kinds, dtype="S8")
        b.attrs["particlesim_lo"] = np.asarray(box["lo"], np.float64)
        pos = grp.create_group("position")
        self._step = pos.create_dataset("step", **TrajectoryWriter._scalar_args(np.int64))
        self._time = pos.create_dataset("time", **TrajectoryWriter._scalar_args(np.float64))
        e = b.create_group("edges")
        self._edges_ds = e.create_dataset("value", **TrajectoryWriter._scalar_args(np.float64, (3,)))
        e["step"], e["time"] = self._step, self._time
        self.ds = {}
        for name, dt, trail in self.elements:
            el = pos if name == "position" else grp.create_group(name)
            row_bytes = dt.itemsize * int(np.prod(trail, dtype=np.int64))
            rows = min(_chunk_rows(self.capacity, row_bytes), self.capacity)
            self.ds[name] = el.create_dataset("value", shape=(0, self.capacity) + trail,
                                              maxshape=(None, self.capacity) + trail, dtype=dt,
                                              chunks=(1, rows) + trail,
                                              fillvalue=ID_FILL if name == "id" else _fill_for(dt))
            if name != "position":
                el["step"], el["time"] = self._step, self._time
        og = f.create_group("observables")
        self._obs = {}
        for name in ("kinetic_energy", "particle_count"):
            g = og.create_group(name)
            self._obs[name] = tuple(g.create_dataset(k, **TrajectoryWriter._scalar_args(dt))
                                    for k, dt in (("step", np.int64), ("time", np.float64), ("value", np.float64)))
        f.create_group("parameters/particlesim").create_dataset("scene_toml", data=str(sim.scene.text),
                                                                dtype=h5py.string_dtype())
        f.flush()
        self.n_frames = 0

    def write_frame(self, par):
        sim = par.sim
        step, time = int(sim.step_count), float(sim.time)
        fields = _frame_fields(par)
        ke, count = _frame_sums(par, fields["id"], self.capacity, self.path, step)
        blocks, _ = _frame_blocks(self.ex, fields, self.elements, self.peak_buffer_rows)
        k = self.n_frames
        ex = self.ex
        for name, ds in self.ds.items():
            ds.resize(k + 1, axis=0)                       # collective
            if ex.hi > ex.lo:
                ds[k, ex.lo:ex.hi] = blocks[name][:ex.hi - ex.lo]   # this rank's rows (independent)
        for ds in (self._edges_ds, self._time, self._step, *[d for t in self._obs.values() for d in t]):
            ds.resize(ds.shape[0] + 1, axis=0)             # collective
        if self.rank == 0:
            self._edges_ds[k] = self._edges
            self._time[k] = time
            self._step[k] = step
            for name, v in (("kinetic_energy", ke), ("particle_count", count)):
                s_, t_, v_ = self._obs[name]
                v_[k], t_[k], s_[k] = v, time, step
        self.f.flush()                                     # collective
        self.n_frames = k + 1

    def close(self):
        if self.f is not None:
            self.f.close()                                 # collective
            self.f = None
