"""Trajectory files in the H5MD 1.1 layout (https://www.nongnu.org/h5md/h5md.html).

One file holds one run::

    /h5md                        version=[1, 1]; author/{name}; creator/{name, version}
    /particles/<group>/box       dimension=3, boundary=[3 x 'periodic'|'none'],
                                 particlesim_lo=(3,), particlesim_boundary=[3 x kind]
    /particles/<group>/box/edges/{step, time, value (frames, 3)}    hi - lo
    /particles/<group>/position/{step, time, value (frames, N, 3)}
    /particles/<group>/velocity/{step, time, value (frames, N, 3)}
    /particles/<group>/id/{step, time, value (frames, N) int64, fill value -1}
    /particles/<group>/<extra>/{step, time, value (frames, N[, k])}
    /observables/<name>/{step, time, value (frames,)}
    /observables/dt/{step, time, value (frames,)}                  time since the previous frame
    /parameters/particlesim/scene_toml                              scene text

N is the particle capacity. A frame with fewer live particles pads the remaining rows
with the fill value (NaN for floats, -1 for ``id``); :meth:`Trajectory.frame` drops
them again. All particle elements of a group are written at every frame and share one
``step`` and one ``time`` dataset (HDF5 hard links, which H5MD allows), so a frame is a
single index across them. Quantities are in the simulation's own units; no ``unit``
attributes are written (see :class:`TrajectoryWriter`).

Kill-safe layout (see docs/reliability.md)
------------------------------------------
A frame that :meth:`TrajectoryWriter.write_frame` has returned from is never touched
again by a later write, so a process killed at any moment (SIGKILL, power is another
matter: nothing is fsynced per frame) leaves every completed frame readable:

* per-particle ``value`` datasets have chunks of one frame, shape
  (1, rows, *trail), with ``rows`` from the capacity (about ``_CHUNK_BYTES`` per
  chunk, never from a frame's live count). Each chunk is written once, whole (and
  compressed once, if compression is on); rows past a frame's live chunks are never
  written and read as the fill value.
* the small per-frame series (``step``, ``time``, ``box/edges``, observables) are
  uncompressed, so a write stores only the frame's own bytes into its chunk; the
  bytes of earlier frames are never rewritten.
* the HDF5 chunk cache is off for writing, so data reach the file in program order,
  and a frame is published in two flushes: values first, then ``time`` and ``step``
  (whose fill values, ``STEP_FILL`` and NaN, mark a frame that was never finished).
  A kill inside a frame leaves values one frame longer than ``step``; readers count
  the complete frames only and appending drops the rest.
* the file keeps the default (oldest) HDF5 format: the newer superblock records
  "open for writing" and a killed writer's file then refuses to open (even
  read-only) until ``h5clear`` is run; SWMR mode has the same superblock.

The files open in MDAnalysis (fixed particle count only)::

    u = MDAnalysis.Universe.empty(n_atoms, trajectory=True)
    u.load_new(path, format="H5MD", convert_units=False)

MDAnalysis's H5MD reader has no notion of a frame interval of its own: its ``ts.dt`` is
``ts.data["dt"]``, which it fills, like every observable, from ``/observables/dt/value[frame]``
(without it, it warns "Reader has no dt information, set to 1.0 ps"). The writer therefore
keeps ``/observables/dt``: the time between a frame and the one before it (frame 0 takes the
interval to frame 1; the series is created with the second frame, so a one-frame file has
none). A caller's own observable named ``dt`` (SPH's step size) is stored as ``step_dt``.
:attr:`Trajectory.observable_names` leaves ``dt`` out (it is bookkeeping, not a measurement);
``Trajectory.observable("dt")`` reads it. MDAnalysis draws the box from the origin, to
``box/edges``; positions are the simulation's own (in ``[lo, hi]``, ``lo`` in the box attribute
``particlesim_lo``): translate by ``-lo`` to put them inside the box it draws.

This module depends on numpy, h5py and the standard library only.
"""
import errno
import os
import re
import tempfile
import time as _time
import warnings

import h5py
import numpy as np

__all__ = ["H5MDError", "H5MDRecoveryWarning", "TrajectoryWriter", "Trajectory",
           "read_frame", "summarize", "bench_write"]

H5MD_VERSION = np.array([1, 1])
CREATOR = "particlesim"
ID_FILL = -1
# Fill value of ``step``: a slot that holds it was resized but never written, i.e. the
# frame was interrupted. Far from any real step (steps count up from 0).
STEP_FILL = np.iinfo(np.int64).min
_BOUNDARY_KINDS = ("periodic", "reflect", "open")
_VECTOR_FIELDS = ("position", "velocity")
_RESERVED = frozenset(("box", "id", "position", "velocity", "step", "time"))
# The observable that MDAnalysis reads as the frame interval (ts.dt), and the name a caller's
# own "dt" observable is stored under instead (see the module docstring).
FRAME_INTERVAL = "dt"
STEP_DT = "step_dt"
# Bytes per chunk of a per-particle value (one frame, part of the particle axis): big
# enough that a frame is a few large writes, small enough that a frame with few live
# particles writes few bytes (unwritten chunks read as the fill value).
_CHUNK_BYTES = 512 * 1024
# Fewest rows per chunk, so that a writer opened with a tiny capacity that later grows
# does not end up with thousands of chunks per frame.
_MIN_CHUNK_ROWS = 1024
# Frames per chunk of the per-frame scalar series (step, time, edges, observables):
# uncompressed, so a frame writes only its own 8 bytes there; 256 frames (2 KiB) so that a
# file with a dozen observable series starts small (a file-size limit or a short run), while
# the chunk index (a B-tree) still gains a node entry only every 256 frames.
_SCALAR_CHUNK = 256
_GZIP_LEVEL = 1  # per-frame chunks are compressed once; level 1 keeps that cheap


class H5MDError(Exception):
    """Raised for a file that is missing, corrupt, or not a particlesim/H5MD trajectory.

    The message names the file and the problem, e.g. ``"traj.h5: not an HDF5 file"``
    or ``"traj.h5: missing group 'particles/all/position'"``.
    """


class H5MDRecoveryWarning(UserWarning):
    """Issued when :class:`Trajectory` opens a file whose last frame(s) were not
    completed (a killed or failed writer): the message names the file and how many
    frames were kept and dropped (see :attr:`Trajectory.dropped_frames`)."""


def _put(ds, start, values):
    """``ds[start:start + m] = values`` along axis 0 (``values``: ``(m,) + ds.shape[1:]``, or
    ``(1, m2) + ...`` for the first ``m2`` rows of one frame of a per-particle element), with
    axis 0 set to exactly ``start + m`` long (as ``ds.resize`` did before each write).

    h5py's low-level calls: its ``resize`` and ``__setitem__`` cost 25 and 120 us in Python a
    call (selection objects, dtype checks), 28 us together this way (measured). A frame makes
    about 30 such writes; at 16,384 spheres that was half of its time.
    """
    arr = np.ascontiguousarray(values, dtype=ds.dtype)
    shape = ds.id.shape
    if arr.ndim != len(shape):
        raise ValueError(f"{ds.name}: writing a {arr.ndim}-d block into a {len(shape)}-d dataset")
    end = start + arr.shape[0]
    if shape[0] != end:
        ds.id.set_extent((end,) + tuple(shape[1:]))
    fspace = ds.id.get_space()
    fspace.select_hyperslab((start,) + (0,) * (len(shape) - 1), arr.shape)
    ds.id.write(h5py.h5s.create_simple(arr.shape), fspace, arr)


def _fill_for(dtype):
    """The padding value for a dataset of ``dtype``: NaN, -1, 0 or False."""
    dtype = np.dtype(dtype)
    if dtype.kind == "f":
        return np.nan
    if dtype.kind == "i":
        return -1
    if dtype.kind == "u":
        return 0
    if dtype.kind == "b":
        return False
    raise TypeError(f"unsupported dtype {dtype} (need float, int, unsigned or bool)")


def _h5md_boundary(kind):
    # H5MD knows only 'periodic' and 'none'; reflecting and open walls are both 'none'.
    return "periodic" if kind == "periodic" else "none"


def _str_attr(value):
    return value.decode() if isinstance(value, bytes) else str(value)


def _chunk_rows(capacity, row_bytes):
    """Rows per chunk of a per-particle value of ``capacity`` rows of ``row_bytes``:
    the capacity split into equal chunks of at most about ``_CHUNK_BYTES``."""
    capacity = max(int(capacity), _MIN_CHUNK_ROWS)
    n_chunks = -(-capacity * row_bytes // _CHUNK_BYTES)
    return max(1, -(-capacity // max(n_chunks, 1)))


def _errno_of(exc):
    """The errno behind an HDF5/h5py error (h5py often leaves ``errno`` None but the
    HDF5 message says e.g. ``errno = 28``), or None."""
    for e in (exc, exc.__cause__, exc.__context__):
        if isinstance(e, OSError) and e.errno:
            return e.errno
    m = re.search(r"errno\s*=\s*(\d+)", str(exc))
    return int(m.group(1)) if m else None

class TrajectoryWriter:
    """Write a particle trajectory, frame by frame, as an H5MD 1.1 file.

    Parameters
    ----------
    path : str or os.PathLike
        File to write. Frames go to this path directly, in the kill-safe layout of the
        module docstring: a process killed (or a write that fails) at any moment leaves
        every frame whose :meth:`write_frame` returned readable.
    n_capacity : int
        Particles per frame, the second axis of every ``value`` dataset (>= 1). Frames
        with fewer live particles are padded; a frame with more grows the axis. Chunk
        shapes are sized from it, so pass the simulation's capacity (not the first
        frame's count) when the count varies.
    box_lo, box_hi : array_like, shape (3,)
        Box corners, in length units. ``box/edges`` stores ``hi - lo`` (H5MD boxes
        start at the origin); ``lo`` is kept in the box attribute ``particlesim_lo``.
    boundary : sequence of 3 str
        Per axis ``'periodic'``, ``'reflect'`` or ``'open'``. H5MD's ``boundary``
        attribute gets ``'periodic'`` or ``'none'``; the original kinds are kept in
        the box attribute ``particlesim_boundary``.
    dtype : numpy float dtype, default float32
        Storage type of position and velocity.
    group : str, default "all"
        Name of the particles group.
    author : str
        Written to ``h5md/author`` (attribute ``name``).
    creator_version : str
        Written to ``h5md/creator`` (attribute ``version``; ``name`` is "particlesim").
    fields : tuple of str, default ("position", "velocity")
        Vector elements created up front; must contain ``"position"`` and may
        contain ``"velocity"``. Other per-particle data go through ``extra``.
    scene_text : str, optional
        Scene description (TOML), stored as ``parameters/particlesim/scene_toml``.
    overwrite : bool, default False
        Replace an existing file. Without it (and without ``append``) an existing
        file raises :class:`FileExistsError` and is left untouched.
    append : bool, default False
        Continue an existing file written by this class after its last complete frame
        (for restarts), also one left by a killed run: an interrupted last frame is
        dropped. Layout, dtype and fields are taken from the file; ``box_lo``,
        ``box_hi`` and ``boundary`` may be omitted but must match if given. A file
        that HDF5 cannot reopen for writing in place is rewritten with its complete
        frames (temporary file in the same directory, fsync, ``os.replace``). A
        missing file is created as usual.
    truncate_after_step : int, optional
        With ``append``: first drop every frame (and observable sample) whose step is
        greater than this, e.g. frames written after the checkpoint a run restarts
        from.
    compression : str or None, default "gzip"
        HDF5 filter for the per-particle values (``None`` for none), applied to each
        one-frame chunk once. The per-frame scalar series are never compressed.
    compression_opts : optional
        Filter option, e.g. the gzip level (default 1).
    chunk_frames : int, optional
        Accepted for compatibility; must be 1 if given (a chunk never holds two
        frames, see the module docstring).

    Notes
    -----
    No ``unit`` attributes are written: particlesim works in reduced units, and
    MDAnalysis's H5MD reader raises RuntimeError for any unit string it does not know
    (even ``""``, and even with ``convert_units=False``), whereas without units it
    loads the file as is when ``convert_units=False``.

    ``box/edges`` is a time-dependent element (``value`` of shape (frames, 3)) rather
    than a fixed (3,) dataset, because MDAnalysis reads ``box/edges/value[frame]``.

    A write that fails (disk full, file-size limit, I/O error) raises one
    :class:`OSError` with ``errno`` and ``filename`` set; the file is left as it was
    before that frame (no further byte is written to it) and :meth:`close` after it
    does not raise.
    """

    def __init__(self, path, *, n_capacity, box_lo=None, box_hi=None, boundary=None,
                 dtype=np.float32, group="all", author="particlesim user",
                 creator_version="0.1.0", fields=("position", "velocity"),
                 scene_text=None, overwrite=False, append=False, truncate_after_step=None,
                 compression="gzip", compression_opts=None, chunk_frames=None):
        self.path = os.fspath(path)
        if overwrite and append:
            raise ValueError("overwrite and append are mutually exclusive")
        if truncate_after_step is not None and not append:
            raise ValueError("truncate_after_step needs append=True")
        n_capacity = int(n_capacity)
        if n_capacity < 1:
            raise ValueError(f"n_capacity must be >= 1, got {n_capacity}")
        if chunk_frames is not None and int(chunk_frames) != 1:
            raise ValueError(f"chunk_frames must be 1 (one frame per chunk), got "
                             f"{chunk_frames}")
        self._group_name = str(group)
        self._compression = compression
        if compression_opts is None and compression == "gzip":
            compression_opts = _GZIP_LEVEL
        self._compression_opts = compression_opts
        self._file = None
        self._failed = None  # the OSError of a failed write; the file is frozen then
        # name -> value dataset of every per-particle element except the box
        self._elements = {}
        self._observables = {}
        #: set by an append that had to rewrite the file (see ``append``)
        self.rewritten = False
        exists = os.path.exists(self.path)
        if exists and not (overwrite or append):
            raise FileExistsError(
                errno.EEXIST,
                "trajectory file exists (pass overwrite=True to replace it or "
                "append=True to continue it)", self.path)
        if append and exists:
            self._open_append(n_capacity, box_lo, box_hi, boundary, scene_text,
                              truncate_after_step)
        else:
            if box_lo is None or box_hi is None or boundary is None:
                raise ValueError("box_lo, box_hi and boundary are required for a new file")
            self._create(n_capacity, box_lo, box_hi, boundary, dtype, author,
                         creator_version, fields, scene_text, overwrite)

    # -- opening ------------------------------------------------------------------

    def _h5file(self, mode, path=None):
        # No chunk cache: every chunk goes to the file when it is written, in program
        # order, instead of at some later flush or eviction (see the module docstring).
        # Default (oldest) file format: see the module docstring for why not 'latest'.
        return h5py.File(self.path if path is None else path, mode, rdcc_nbytes=0)

    @staticmethod
    def _check_box(box_lo, box_hi, boundary):
        lo = np.asarray(box_lo, dtype=np.float64).reshape(-1)
        hi = np.asarray(box_hi, dtype=np.float64).reshape(-1)
        if lo.shape != (3,) or hi.shape != (3,):
            raise ValueError("box_lo and box_hi must have 3 components")
        if not np.all(hi > lo):
            raise ValueError(f"box_hi {hi} must exceed box_lo {lo} on every axis")
        kinds = tuple(str(b) for b in boundary)
        if len(kinds) != 3 or any(k not in _BOUNDARY_KINDS for k in kinds):
            raise ValueError(f"boundary must be 3 of {_BOUNDARY_KINDS}, got {boundary!r}")
        return lo, hi, kinds

    def _create(self, n_capacity, box_lo, box_hi, boundary, dtype, author,
                creator_version, fields, scene_text, overwrite):
        lo, hi, kinds = self._check_box(box_lo, box_hi, boundary)
        dtype = np.dtype(dtype)
        if dtype.kind != "f":
            raise ValueError(f"dtype must be a float type, got {dtype}")
        fields = tuple(fields)
        if "position" not in fields or any(f not in _VECTOR_FIELDS for f in fields):
            raise ValueError(f"fields must contain 'position' and only {_VECTOR_FIELDS}, "
                             f"got {fields!r}")
        # 'w-' refuses to clobber a file created since the exists() check above.
        self._file = f = self._h5file("w" if overwrite else "w-")
        try:
            h5 = f.create_group("h5md")
            h5.attrs["version"] = H5MD_VERSION
            h5.create_group("author").attrs["name"] = str(author)
            creator = h5.create_group("creator")
            creator.attrs["name"] = CREATOR
            creator.attrs["version"] = str(creator_version)
            grp = f.create_group(f"particles/{self._group_name}")
            box = grp.create_group("box")
            box.attrs["dimension"] = 3
            box.attrs["boundary"] = np.array([_h5md_boundary(k) for k in kinds], dtype="S8")
            box.attrs["particlesim_boundary"] = np.array(kinds, dtype="S8")
            box.attrs["particlesim_lo"] = lo
            self._capacity = n_capacity
            self._n_frames = 0
            self._last_step = None
            self._last_time = None
            self._lo, self._edges = lo, hi - lo
            # position owns the step/time datasets; every other element links to them.
            pos = grp.create_group("position")
            self._step = pos.create_dataset("step", **self._scalar_args(np.int64))
            self._time = pos.create_dataset("time", **self._scalar_args(np.float64))
            self._edges_ds = self._new_element(box, "edges", np.float64, (3,),
                                               per_particle=False)
            for name in fields:
                self._elements[name] = self._new_element(grp, name, dtype, (3,))
            self._elements["id"] = self._new_element(grp, "id", np.int64, ())
            if scene_text is not None:
                self._set_scene(scene_text)
            f.flush()
        except BaseException:
            f.close()
            self._file = None
            raise

    def _open_append(self, n_capacity, box_lo, box_hi, boundary, scene_text, truncate):
        traj = Trajectory(self.path, group=self._group_name)  # validates, recovers
        try:
            if traj.creator_name != CREATOR or "id" not in traj.field_names:
                raise H5MDError(f"{self.path}: not written by particlesim "
                                f"(creator {traj.creator_name!r}); cannot append")
            n_keep = traj.n_frames
            if truncate is not None:
                n_keep = int(np.searchsorted(traj.steps, int(truncate), side="right"))
            last_step = int(traj.steps[n_keep - 1]) if n_keep else None
            obs_keep = {}
            interval = [FRAME_INTERVAL] if f"observables/{FRAME_INTERVAL}" in traj._file else []
            for name in [*traj.observable_names, *interval]:
                # samples after the last kept frame belong to dropped frames
                steps = traj.observable(name)[0]
                obs_keep[name] = (0 if last_step is None else
                                  int(np.searchsorted(steps, last_step, side="right")))
            stored = (traj.box_lo, traj.box_hi, traj.boundary_kinds)
        finally:
            traj.close()
        if box_lo is not None or box_hi is not None or boundary is not None:
            lo, hi, kinds = self._check_box(
                stored[0] if box_lo is None else box_lo,
                stored[1] if box_hi is None else box_hi,
                stored[2] if boundary is None else boundary)
            if not (np.allclose(lo, stored[0]) and np.allclose(hi, stored[1])
                    and kinds == stored[2]):
                raise ValueError(f"{self.path}: box {lo}..{hi} {kinds} does not match the "
                                 f"file's {stored[0]}..{stored[1]} {stored[2]}")
        self._lo, self._edges = stored[0], stored[1] - stored[0]
        try:
            if not _closed_cleanly(self.path):
                # A killed writer's superblock may record an end of file short of the
                # chunks it wrote last; HDF5 would hand that space out again and write
                # over them (seen as 'addr overflow' errors). Continue a copy instead.
                raise OSError(errno.EIO, "file was not closed cleanly", self.path)
            self._reopen(n_keep, obs_keep)
        except (OSError, KeyError, ValueError, RuntimeError) as e:
            # HDF5 cannot continue it in place (damaged metadata past the kept frames):
            # rewrite the kept frames, then continue the copy.
            if self._file is not None:
                try:
                    self._file.close()
                except Exception:
                    pass
                self._file = None
            self._elements, self._observables = {}, {}
            _rewrite_kept(self.path, self._group_name, n_keep, obs_keep, cause=e)
            self.rewritten = True
            self._reopen(n_keep, obs_keep)
        try:
            if n_capacity > self._capacity:
                self._grow(n_capacity)
            if scene_text is not None:
                self._set_scene(scene_text)
            self._file.flush()
        except BaseException:
            self._file.close()
            self._file = None
            raise

    def _reopen(self, n_keep, obs_keep):
        self._file = f = self._h5file("r+")
        grp = f[f"particles/{self._group_name}"]
        self._step = grp["position/step"]
        self._time = grp["position/time"]
        self._edges_ds = grp["box/edges/value"]
        for name, item in grp.items():
            if name != "box" and isinstance(item, h5py.Group) and "value" in item:
                self._elements[name] = item["value"]
        if "observables" in f:
            for name, item in f["observables"].items():
                self._observables[name] = (item["step"], item["time"], item["value"])
        # Drop frames past the restart point and a half-written frame that a killed
        # run left behind. Values first, step last, as write_frame publishes them.
        for ds in [*self._elements.values(), self._edges_ds, self._time, self._step]:
            if ds.shape[0] != n_keep:
                ds.resize(n_keep, axis=0)
        for name, dsets in self._observables.items():
            for ds in reversed(dsets):
                if ds.shape[0] != obs_keep.get(name, 0):
                    ds.resize(obs_keep.get(name, 0), axis=0)
        self._n_frames = n_keep
        self._last_step = int(self._step[n_keep - 1]) if n_keep else None
        self._last_time = float(self._time[n_keep - 1]) if n_keep else None
        self._capacity = self._elements["position"].shape[1]
        f.flush()

    def _set_scene(self, text):
        params = self._file.require_group("parameters/particlesim")
        if "scene_toml" in params:
            del params["scene_toml"]
        params.create_dataset("scene_toml", data=str(text), dtype=h5py.string_dtype())

    # -- dataset helpers ----------------------------------------------------------

    def _filters(self):
        if self._compression is None:
            return {}
        out = {"compression": self._compression, "shuffle": True}
        if self._compression_opts is not None:
            out["compression_opts"] = self._compression_opts
        return out

    @staticmethod
    def _scalar_args(dtype, trail=()):
        dtype = np.dtype(dtype)
        fill = STEP_FILL if dtype.kind == "i" else _fill_for(dtype)
        return dict(shape=(0,) + tuple(trail), maxshape=(None,) + tuple(trail),
                    dtype=dtype, chunks=(_SCALAR_CHUNK,) + tuple(trail), fillvalue=fill)

    def _new_element(self, parent, name, dtype, trail, per_particle=True):
        """Create ``parent/name/{step,time,value}`` with ``n_frames`` fill-valued frames.

        ``value`` has shape (frames, capacity, *trail) (or (frames, *trail) when not
        ``per_particle``), is resizable along the frame and particle axes, and links
        ``step``/``time`` to the shared datasets so that frames stay aligned. Chunks
        are (1, rows, *trail), rows from the capacity (see ``_chunk_rows``); a
        non-per-particle element is a scalar series (uncompressed, ``_SCALAR_CHUNK``).
        """
        dtype = np.dtype(dtype)
        el = parent.require_group(name)  # position already holds the shared step/time
        if per_particle:
            row_bytes = dtype.itemsize * int(np.prod(trail, dtype=np.int64))
            rows = _chunk_rows(self._capacity, row_bytes)
            value = el.create_dataset(
                "value", shape=(self._n_frames, self._capacity) + tuple(trail),
                maxshape=(None, None) + tuple(trail), dtype=dtype,
                chunks=(1, rows) + tuple(trail), fillvalue=_fill_for(dtype),
                **self._filters())
        else:
            args = self._scalar_args(dtype, trail)
            args["shape"] = (self._n_frames,) + tuple(trail)
            value = el.create_dataset("value", **args)
        if "step" not in el:
            el["step"] = self._step  # hard links
            el["time"] = self._time
        return value

    def _grow(self, n):
        # Grow by half again at least, so that a slowly rising count resizes rarely.
        new = max(int(n), self._capacity + self._capacity // 2)
        for ds in self._elements.values():
            ds.resize(new, axis=1)  # new rows read as the fill value
        self._capacity = new

    # -- writing ------------------------------------------------------------------

    @property
    def n_frames(self):
        """Number of frames written so far (including those already in an appended file)."""
        return self._n_frames

    @property
    def n_capacity(self):
        """Current length of the particle axis (grows when a frame needs more)."""
        return self._capacity

    def _check_rows(self, name, arr, n, trail=None):
        arr = np.asarray(arr)
        if arr.ndim == 0 or arr.shape[0] < n:
            raise ValueError(f"{name}: need at least {n} rows, got shape {arr.shape}")
        if trail is not None and arr.shape[1:] != trail:
            raise ValueError(f"{name}: expected shape (n, {', '.join(map(str, trail))})"
                             f", got {arr.shape}")
        return arr[:n]

    def write_frame(self, step, time, *, position, velocity=None, ids=None, count=None,
                    observables=None, extra=None):
        """Append one frame.

        Parameters
        ----------
        step : int
            Integration step; must increase from frame to frame.
        time : float
            Simulation time.
        position : array_like, shape (n, 3)
            Positions (length units). Only the first ``n`` rows are written.
        velocity : array_like, shape (n, 3), optional
            Velocities (length/time); requires ``"velocity"`` in ``fields``. Missing
            velocities are stored as NaN.
        ids : array_like of int, shape (n,), optional
            Non-negative particle ids; default ``arange(n)``.
        count : int, optional
            Number of live particles ``n``; default ``len(position)``. Lets the caller
            pass capacity-sized arrays whose first ``count`` rows are live.
        observables : dict of str to float, optional
            Scalars written to ``/observables/<name>/{step,time,value}`` (value shape
            (samples,)). MDAnalysis indexes observables by frame number, so give every
            observable at every frame if the file is meant for it. ``dt`` is the
            writer's own (the time since the previous frame, see the module docstring):
            a ``dt`` given here is stored as ``step_dt``.
        extra : dict of str to array_like, optional
            Per-particle arrays of shape (n,) or (n, k), e.g. ``"color"``,
            ``"orientation"``, written as ``particles/<group>/<name>`` and padded like
            position. The dtype and k of the first occurrence are kept; frames
            without an element read as its fill value.

        Raises
        ------
        ValueError
            For invalid arguments (nothing is written then).
        OSError
            If the file cannot be written (``errno`` e.g. ENOSPC or EFBIG,
            ``filename`` the trajectory). The file keeps every earlier frame and the
            writer is unusable afterwards (:meth:`close` is still safe).
        """
        if self._failed is not None:
            raise OSError(self._failed.errno, f"writer failed earlier: "
                          f"{self._failed.strerror}", self.path)
        if self._file is None:
            raise ValueError(f"{self.path}: writer is closed")
        step, time = int(step), float(time)
        if self._last_step is not None and step <= self._last_step:
            raise ValueError(f"step {step} does not follow the last written step "
                             f"{self._last_step} (steps must increase)")
        position = np.asarray(position)
        if position.ndim != 2:
            raise ValueError(f"position: expected shape (n, 3), got {position.shape}")
        n = position.shape[0] if count is None else int(count)
        if n < 0:
            raise ValueError(f"count must be >= 0, got {n}")
        data = {"position": self._check_rows("position", position, n, (3,))}
        if velocity is not None:
            if "velocity" not in self._elements:
                raise ValueError("velocity given but the file has no 'velocity' field "
                                 "(pass fields=('position', 'velocity'))")
            data["velocity"] = self._check_rows("velocity", velocity, n, (3,))
        if ids is None:
            data["id"] = np.arange(n, dtype=np.int64)
        else:
            data["id"] = self._check_rows("ids", ids, n, ()).astype(np.int64)
            if n and data["id"].min() < 0:
                raise ValueError("ids must be >= 0 (-1 marks padding rows)")
        new_extra = {}
        for name, arr in (extra or {}).items():
            if name in _RESERVED or not name or "/" in name:
                raise ValueError(f"invalid extra field name {name!r}")
            arr = np.asarray(arr)
            if arr.ndim not in (1, 2):
                raise ValueError(f"extra {name!r}: expected shape (n,) or (n, k), "
                                 f"got {arr.shape}")
            if name in self._elements:
                ds = self._elements[name]
                arr = self._check_rows(name, arr, n, ds.shape[2:])
            else:
                arr = self._check_rows(name, arr, n)
                _fill_for(arr.dtype)  # reject unsupported dtypes before writing
                new_extra[name] = arr
            data[name] = arr
        obs = {}
        for name, v in (observables or {}).items():
            if not name or "/" in name:
                raise ValueError(f"invalid observable name {name!r}")
            obs[STEP_DT if name == FRAME_INTERVAL else name] = float(v)
        have = (self._observables[FRAME_INTERVAL][2].shape[0] if FRAME_INTERVAL in self._observables
                else 0)
        first_dt = False
        if self._last_time is not None and (have == self._n_frames or (have == 0 and self._n_frames == 1)):
            # the second frame starts the series with a sample for the first one too, so that it
            # has a value at every frame (MDAnalysis indexes observables by frame); a file
            # appended to whose series does not match its frames (written before it existed)
            # stays without it
            first_dt = have == 0
            obs[FRAME_INTERVAL] = time - self._last_time
        try:
            self._write(step, time, n, data, new_extra, obs, first_dt)
        except OSError as e:
            raise self._fail(e, step) from None

    def _write(self, step, time, n, data, new_extra, obs, first_dt=False):
        f = self._file
        # Structure changes (rare) are flushed on their own, before any frame data.
        if n > self._capacity or new_extra or any(o not in self._observables for o in obs):
            if n > self._capacity:
                self._grow(n)
            grp = f[f"particles/{self._group_name}"]
            for name, arr in new_extra.items():
                self._elements[name] = self._new_element(grp, name, arr.dtype,
                                                         arr.shape[1:])
            for name in obs:
                if name not in self._observables:
                    og = f.require_group("observables").create_group(name)
                    self._observables[name] = (
                        og.create_dataset("step", **self._scalar_args(np.int64)),
                        og.create_dataset("time", **self._scalar_args(np.float64)),
                        og.create_dataset("value", **self._scalar_args(np.float64)))
            f.flush()
        k = self._n_frames
        # Phase 1: the values. Only the chunks that hold live rows are written, each
        # whole and once; the others stay unallocated and read as the fill value.
        for name, ds in self._elements.items():
            shape = ds.id.shape
            arr = data.get(name)
            if arr is None or n == 0:
                if shape[0] != k + 1:
                    ds.id.set_extent((k + 1,) + tuple(shape[1:]))
                continue
            rows = ds.chunks[1]
            m = min(shape[1], -(-n // rows) * rows)
            block = np.full((1, m) + tuple(shape[2:]), _fill_for(ds.dtype), dtype=ds.dtype)
            block[0, :n] = arr
            _put(ds, k, block)
        _put(self._edges_ds, k, np.asarray(self._edges)[None])
        for name, value in obs.items():
            ds = self._observables[name][2]
            # a new frame-interval series also takes the first frame's sample (see write_frame)
            rows = 2 if (first_dt and name == FRAME_INTERVAL) else 1
            _put(ds, ds.id.shape[0], np.full(rows, value))
        f.flush()
        # Phase 2: publish the frame. step goes last: its length (and the fill value in
        # an unwritten slot) is what readers count complete frames by.
        for name in obs:
            for ds, v, v0 in ((self._observables[name][1], time, self._last_time),
                              (self._observables[name][0], step, self._last_step)):
                vals = [v0, v] if (first_dt and name == FRAME_INTERVAL) else [v]
                _put(ds, ds.id.shape[0], vals)
        _put(self._time, k, [time])
        _put(self._step, k, [step])
        f.flush()
        self._n_frames = k + 1
        self._last_step = step
        self._last_time = time

    def _fail(self, exc, step):
        """Freeze the file after a failed write and return the OSError to raise.

        HDF5 would otherwise flush its half-updated metadata at close (again into a
        full disk or past a size limit) and could tear what the last good flush left.
        Pointing HDF5's descriptor at a read-only one of the same file makes every
        later write fail, so the file stays as it was when the write failed, which
        the layout makes equivalent to a kill at that moment.
        """
        code = _errno_of(exc) or errno.EIO
        err = OSError(code, f"cannot write trajectory frame {self._n_frames} (step "
                      f"{step}): {os.strerror(code)} ({exc})", self.path)
        self._failed = err
        self._abandon()
        return err

    def _abandon(self):
        f, self._file = self._file, None
        if f is None:
            return
        try:
            fd = f.id.get_vfd_handle()
            ro = os.open(self.path, os.O_RDONLY)
            try:
                os.dup2(ro, fd)
            finally:
                os.close(ro)
        except Exception:
            pass  # not the sec2 driver, or the file is gone: nothing left to protect
        try:
            f.close()
        except Exception:
            pass  # the flush at close fails by design

    def close(self):
        """Flush and close the file (idempotent; silent after a failed write)."""
        if self._file is None:
            return
        try:
            if self._failed is None:
                # An interrupted write_frame (e.g. KeyboardInterrupt) left values one
                # frame longer than step; trim so that other readers see whole frames.
                for ds in [*self._elements.values(), self._edges_ds]:
                    if ds.shape[0] > self._n_frames:
                        ds.resize(self._n_frames, axis=0)
            self._file.close()
        except OSError as e:
            self._failed = self._failed or OSError(_errno_of(e) or errno.EIO,
                                                   f"cannot close trajectory ({e})",
                                                   self.path)
            self._abandon()
            raise self._failed from None
        finally:
            self._file = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _closed_cleanly(path):
    """True if HDF5 file ``path`` ends where its superblock says (HDF5 truncates the
    file to that end-of-allocation address on close; a killed writer leaves the
    recorded address stale). Superblock versions 0-3; False if it cannot tell."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(64)
        size = os.path.getsize(path)
    except OSError:
        return False
    if head[:8] != b"\x89HDF\r\n\x1a\n":
        return False  # a user block or not HDF5: do not guess
    version = head[8]
    if version in (0, 1):
        width = head[13]
        at = 24 + (4 if version == 1 else 0) + 2 * width
    elif version in (2, 3):
        width = head[9]
        at = 12 + 2 * width
    else:
        return False
    eoa = int.from_bytes(head[at:at + width], "little")
    return eoa == size


def _rewrite_kept(path, group, n_keep, obs_keep, cause=None):
    """Rewrite trajectory ``path`` with its first ``n_keep`` frames (and the first
    ``obs_keep[name]`` samples of each observable) atomically: a temporary file in the
    same directory, fsync, ``os.replace``, fsync of the directory.

    Used by ``append`` when HDF5 cannot reopen ``path`` for writing in place.
    """
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".",
                               suffix=".rewrite", dir=folder)
    os.close(fd)
    try:
        with h5py.File(path, "r") as src, h5py.File(tmp, "w") as dst:
            _copy_group(src, dst, group, n_keep, obs_keep)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(e, (OSError, KeyError, ValueError, RuntimeError)):
            raise H5MDError(f"{path}: cannot continue the file in place ({cause}) nor "
                            f"rewrite its {n_keep} complete frames ({e})") from e
        raise
    try:
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def _copy_attrs(src, dst):
    for key, value in src.attrs.items():
        dst.attrs[key] = value


def _copy_group(src, dst, group, n_keep, obs_keep):
    """Copy a particlesim trajectory from h5py file ``src`` into ``dst``, cutting every
    frame series after ``n_keep`` frames (observables after ``obs_keep[name]``)."""
    def series(s, d, name, n):
        kw = dict(shape=(n,) + s.shape[1:], maxshape=s.maxshape, dtype=s.dtype,
                  chunks=s.chunks, fillvalue=s.fillvalue, compression=s.compression,
                  compression_opts=s.compression_opts, shuffle=s.shuffle)
        out = d.create_dataset(name, **kw)
        for k in range(n):  # frame by frame: memory stays one frame
            out[k] = s[k]
        _copy_attrs(s, out)
        return out

    def plain(s, d):
        for name, item in s.items():
            if isinstance(item, h5py.Group):
                g = d.create_group(name)
                _copy_attrs(item, g)
                plain(item, g)
            else:
                d.create_dataset(name, data=item[()], dtype=item.dtype)
                _copy_attrs(item, d[name])

    _copy_attrs(src, dst)
    for top, item in src.items():
        if top == "particles":
            continue
        if top == "observables":
            og = dst.create_group(top)
            _copy_attrs(item, og)
            for name, obs in item.items():
                g = og.create_group(name)
                _copy_attrs(obs, g)
                for part in ("value", "time", "step"):
                    series(obs[part], g, part, obs_keep.get(name, 0))
            continue
        g = dst.create_group(top)
        _copy_attrs(item, g)
        plain(item, g)
    sp = src["particles"]
    dp = dst.create_group("particles")
    _copy_attrs(sp, dp)
    sg, dg = sp[group], dp.create_group(group)
    _copy_attrs(sg, dg)
    pos = dg.create_group("position")
    _copy_attrs(sg["position"], pos)
    step = series(sg["position/step"], pos, "step", n_keep)
    tim = series(sg["position/time"], pos, "time", n_keep)
    for name, el in sg.items():
        if name == "box":
            box = dg.create_group("box")
            _copy_attrs(el, box)
            edges = box.create_group("edges")
            _copy_attrs(el["edges"], edges)
            series(el["edges/value"], edges, "value", n_keep)
            edges["step"], edges["time"] = step, tim
            continue
        d = pos if name == "position" else dg.create_group(name)
        if name != "position":
            _copy_attrs(el, d)
        series(el["value"], d, "value", n_keep)
        if name != "position":
            d["step"], d["time"] = step, tim

class Trajectory:
    """Read-only view of an H5MD trajectory (written by particlesim or another H5MD writer).

    Parameters
    ----------
    path : str or os.PathLike
    group : str, optional
        Particles group to read; default the first one (as MDAnalysis does).

    Raises
    ------
    H5MDError
        If the file is missing, is not HDF5, or lacks the ``h5md`` group, a particles
        group, its ``box`` or its ``position`` element.

    Warns
    -----
    H5MDRecoveryWarning
        If the file ends in frames that a killed or failed writer did not complete;
        they are left out (:attr:`n_frames` counts the complete ones).

    Attributes
    ----------
    path : str
    group : str
        Name of the particles group read.
    dropped_frames : int
        Incomplete trailing frames left out (0 for a cleanly written file); see also
        :attr:`recovered`.
    creator_name, creator_version : str or None
        From ``h5md/creator``.
    """

    def __init__(self, path, group=None):
        self.path = os.fspath(path)
        if not os.path.exists(self.path):
            raise H5MDError(f"{self.path}: file not found")
        if not os.path.isfile(self.path):
            raise H5MDError(f"{self.path}: not a file")
        try:
            is_hdf5 = h5py.is_hdf5(self.path)
        except OSError as e:
            raise H5MDError(f"{self.path}: cannot read ({e})") from e
        if not is_hdf5:
            raise H5MDError(f"{self.path}: not an HDF5 file")
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as e:
            raise H5MDError(f"{self.path}: corrupt or unreadable HDF5 file ({e})") from e
        try:
            self._validate(group)
        except BaseException:
            self._file.close()
            raise

    def _missing(self, what):
        return H5MDError(f"{self.path}: missing group '{what}'")

    def _validate(self, group):
        f = self._file
        if not isinstance(f.get("h5md"), h5py.Group):
            raise H5MDError(f"{self.path}: missing group 'h5md' (not an H5MD file)")
        creator = f["h5md"].get("creator")
        attrs = creator.attrs if isinstance(creator, h5py.Group) else {}
        self.creator_name = _str_attr(attrs["name"]) if "name" in attrs else None
        self.creator_version = _str_attr(attrs["version"]) if "version" in attrs else None
        particles = f.get("particles")
        if not isinstance(particles, h5py.Group) or len(particles) == 0:
            raise self._missing("particles")
        self.group = next(iter(particles)) if group is None else str(group)
        prefix = f"particles/{self.group}"
        self._grp = particles.get(self.group)
        if not isinstance(self._grp, h5py.Group):
            raise self._missing(prefix)
        if not isinstance(self._grp.get("box"), h5py.Group):
            raise self._missing(f"{prefix}/box")
        pos = self._grp.get("position")
        if not isinstance(pos, h5py.Group):
            raise self._missing(f"{prefix}/position")
        for part in ("value", "step", "time"):
            if not isinstance(pos.get(part), h5py.Dataset):
                raise H5MDError(f"{self.path}: missing dataset '{prefix}/position/{part}'")
        try:
            self._steps = self._series(pos, "step")
            self._times = self._series(pos, "time")
            # The shortest of these counts the complete frames (see write_frame), and
            # a step slot still holding the fill value was never written.
            longest = max(len(self._steps), len(self._times), pos["value"].shape[0])
            n = min(len(self._steps), len(self._times), pos["value"].shape[0])
            n = min(n, _complete_prefix(self._steps, self._times))
            n = self._last_readable(pos["value"], n)
            self._n = n
            self._steps, self._times = self._steps[:n], self._times[:n]
            self._read_box()
        except (OSError, KeyError, ValueError, TypeError) as e:
            raise H5MDError(f"{self.path}: unreadable trajectory data ({e})") from e
        #: frames present in the file but not complete (an interrupted write), not read
        self.dropped_frames = longest - self._n
        if self.dropped_frames:
            warnings.warn(f"{self.path}: the last write was interrupted: kept "
                          f"{self._n} complete frame(s), dropped {self.dropped_frames}",
                          H5MDRecoveryWarning, stacklevel=3)
        # Elements sampled at other steps than position map frames by step number.
        self._frame_map = {}

    def _last_readable(self, value, n):
        """``n``, or fewer if the last frames' ``value`` rows cannot be read (HDF5
        metadata of the frames being written when a writer died)."""
        while n > 0:
            try:
                value[n - 1]
                return n
            except (OSError, ValueError, RuntimeError):
                n -= 1
        return n

    @property
    def recovered(self):
        """True if the file ended in an interrupted frame that was left out."""
        return self.dropped_frames > 0

    @staticmethod
    def _series(element, name, n=None):
        """An element's ``step`` or ``time`` as an array (H5MD also allows a scalar
        interval with an ``offset`` attribute)."""
        ds = element[name]
        if ds.shape == ():
            n = element["value"].shape[0] if n is None else n
            return ds.attrs.get("offset", 0) + ds[()] * np.arange(n)
        return ds[()]

    def _read_box(self):
        box = self._grp["box"]
        dim = int(box.attrs.get("dimension", 3))
        if dim != 3:
            raise H5MDError(f"{self.path}: box dimension {dim}, expected 3")
        self.boundary = tuple(_str_attr(b) for b in box.attrs.get("boundary",
                                                                  ["none"] * 3))
        kinds = box.attrs.get("particlesim_boundary")
        self.boundary_kinds = (tuple(_str_attr(b) for b in kinds) if kinds is not None
                               else None)
        self.box_lo = np.asarray(box.attrs.get("particlesim_lo", np.zeros(3)),
                                 dtype=np.float64)
        edges = box.get("edges")
        if isinstance(edges, h5py.Group):
            value = edges["value"]
            edges = value[0] if value.shape[0] else np.full(3, np.nan)
        elif isinstance(edges, h5py.Dataset):
            edges = edges[()]
        else:
            edges = np.full(3, np.nan)
        edges = np.asarray(edges, dtype=np.float64)
        if edges.ndim == 2:  # triclinic: edge vectors as rows; keep the diagonal
            edges = np.diag(edges)
        self.box_hi = self.box_lo + edges

    # -- metadata -------------------------------------------------------------------

    @property
    def n_frames(self):
        """Number of complete frames."""
        return self._n

    def __len__(self):
        return self._n

    @property
    def steps(self):
        """Integration step of each frame, int array of shape (n_frames,)."""
        return self._steps.copy()

    @property
    def times(self):
        """Simulation time of each frame, float array of shape (n_frames,)."""
        return self._times.copy()

    @property
    def field_names(self):
        """Per-particle elements of the group (``position`` first), excluding ``box``."""
        names = [n for n, item in self._grp.items() if n != "box" and (
            isinstance(item, h5py.Dataset)
            or (isinstance(item, h5py.Group) and "value" in item))]
        return sorted(names, key=lambda n: (n != "position", n != "velocity", n))

    @property
    def observable_names(self):
        """Names under ``/observables``, sorted, less the frame interval ``dt`` (the writer's
        bookkeeping for MDAnalysis, see the module docstring; ``observable("dt")`` reads it)."""
        obs = self._file.get("observables")
        return sorted(n for n in obs if n != FRAME_INTERVAL) if isinstance(obs, h5py.Group) else []

    @property
    def scene_text(self):
        """The scene TOML stored with the run, or None."""
        ds = self._file.get("parameters/particlesim/scene_toml")
        if not isinstance(ds, h5py.Dataset):
            return None
        return _str_attr(ds[()])

    # -- data -----------------------------------------------------------------------

    def _index(self, name, k):
        """Row of element ``name``'s value for frame ``k``, or None if not sampled."""
        if name not in self._frame_map:
            el = self._grp[name]
            if "step" in el and el["step"] != self._grp["position/step"]:
                self._frame_map[name] = self._series(el, "step")
            else:
                self._frame_map[name] = None
        steps = self._frame_map[name]
        if steps is None:
            return k if k < self._grp[name]["value"].shape[0] else None
        j = int(np.searchsorted(steps, self._steps[k]))
        return j if j < len(steps) and steps[j] == self._steps[k] else None

    def _read_element(self, name, k):
        item = self._grp[name]
        if isinstance(item, h5py.Dataset):  # time-independent element
            return item[()]
        j = self._index(name, k)
        if j is None:
            return None
        return item["value"][j]

    def frame(self, k, fields=None):
        """Data of frame ``k`` with padding rows removed.

        Parameters
        ----------
        k : int
            Frame index; negative counts from the end (-1 = last).
        fields : sequence of str or "all", optional
            Elements to read. Default: those of ``position``, ``velocity`` and ``id``
            that the file has. Names must be in :attr:`field_names`.

        Returns
        -------
        dict of str to ndarray
            ``position``/``velocity`` of shape (n, 3), ``id`` of shape (n,), extras of
            shape (n,) or (n, k), where n is the frame's live particle count (rows
            whose ``id`` equals the id fill value, -1, are dropped).
        """
        n = self._n
        if not -n <= k < n:
            raise IndexError(f"frame {k} out of range for {n} frames")
        k = k % n
        available = self.field_names
        if fields is None:
            fields = [f for f in ("position", "velocity", "id") if f in available]
        elif isinstance(fields, str) and fields == "all":
            fields = available
        else:
            fields = [fields] if isinstance(fields, str) else list(fields)
            unknown = [f for f in fields if f not in available]
            if unknown:
                raise KeyError(f"{self.path}: no field(s) {unknown}; available: "
                               f"{available}")
        try:
            live = None
            if "id" in available:
                ids = self._read_element("id", k)
                if ids is not None:
                    fill = self._grp["id/value"].fillvalue
                    live = ids != fill
            out = {}
            for name in fields:
                arr = self._read_element(name, k)
                if arr is None:
                    continue  # element not sampled at this frame's step
                if live is not None and arr.ndim and arr.shape[0] == live.shape[0]:
                    arr = arr[live]
                out[name] = arr
        except OSError as e:
            raise H5MDError(f"{self.path}: cannot read frame {k} ({e})") from e
        return out

    def n_live(self, k):
        """Number of live (non-padding) particles in frame ``k``."""
        if "id" in self.field_names:
            return len(self.frame(k, ("id",))["id"])
        return self._grp["position/value"].shape[1]

    def observable(self, name):
        """Samples of observable ``name``.

        Returns
        -------
        steps : int ndarray, shape (m,)
        times : float ndarray, shape (m,)
        values : ndarray, shape (m,) (or (m, ...) for non-scalar observables)
        """
        obs = self._file.get(f"observables/{name}")
        if not isinstance(obs, h5py.Group) or "value" not in obs:
            raise KeyError(f"{self.path}: no observable {name!r}; available: "
                           f"{self.observable_names}")
        try:
            values = obs["value"][()]
            steps = self._series(obs, "step", len(values))
            times = self._series(obs, "time", len(values))
        except OSError as e:
            raise H5MDError(f"{self.path}: cannot read observable {name!r} ({e})") from e
        m = min(len(steps), len(times), len(values), _complete_prefix(steps, times))
        if self.creator_name == CREATOR:
            # particlesim writes each sample with a frame and publishes the frame's position
            # step last (TrajectoryWriter._write): a sample past the last complete frame is
            # from a frame that a killed writer did not finish, as the append path counts it
            last = int(self._steps[-1]) if self._n else None
            m = 0 if last is None else min(m, int(np.searchsorted(steps[:m], last, side="right")))
        return steps[:m], times[:m], values[:m]

    def close(self):
        """Close the file (idempotent)."""
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _complete_prefix(steps, times):
    """Number of leading samples whose step and time were written (not fill values)."""
    m = min(len(steps), len(times))
    bad = (np.asarray(steps[:m]) == STEP_FILL) | np.isnan(np.asarray(times[:m],
                                                                      dtype=np.float64))
    return int(np.argmax(bad)) if bad.any() else m


def read_frame(path, k=-1, fields=None):
    """Open ``path``, return :meth:`Trajectory.frame` ``(k, fields)`` and close it."""
    with Trajectory(path) as traj:
        return traj.frame(k, fields)


def _fmt(x):
    return f"{x:.6g}" if isinstance(x, (float, np.floating)) else str(x)


def summarize(path):
    """A multi-line human-readable summary of a trajectory file.

    Lists frames, step and time ranges, live particle counts in the first and last
    frame, the box, the fields and each observable with its first and last value.
    """
    with Trajectory(path) as t:
        creator = " ".join(x for x in (t.creator_name, t.creator_version) if x)
        lines = [f"{t.path}: H5MD trajectory, particles group '{t.group}'"
                 + (f", written by {creator}" if creator else "")]
        if t.n_frames:
            s, tm = t.steps, t.times
            lines.append(f"frames: {t.n_frames}, steps {s[0]}..{s[-1]}, "
                         f"time {_fmt(tm[0])}..{_fmt(tm[-1])}")
            lines.append(f"particles: {t.n_live(0)} in first frame, "
                         f"{t.n_live(-1)} in last (capacity "
                         f"{t._grp['position/value'].shape[1]})")
        else:
            lines.append("frames: 0")
        kinds = t.boundary_kinds or t.boundary
        lines.append("box: lo (" + ", ".join(map(_fmt, t.box_lo)) + ") hi ("
                     + ", ".join(map(_fmt, t.box_hi)) + "), boundary "
                     + "/".join(kinds))
        lines.append("fields: " + ", ".join(t.field_names))
        names = t.observable_names
        if names:
            lines.append("observables:")
            for name in names:
                _, _, v = t.observable(name)
                if len(v):
                    lines.append(f"  {name}: {len(v)} samples, first {_fmt(v[0])}, "
                                 f"last {_fmt(v[-1])}")
                else:
                    lines.append(f"  {name}: 0 samples")
        else:
            lines.append("observables: none")
        scene = t.scene_text
        lines.append(f"scene: {len(scene.splitlines())} lines of TOML" if scene
                     else "scene: none")
    return "\n".join(lines)


def bench_write(n=65536, frames=20, *, varying=False, compression="gzip", path=None,
                writer_cls=None, seed=0):
    """Time :meth:`TrajectoryWriter.write_frame` and report the write rate.

    Parameters
    ----------
    n : int
        Particle capacity (and, unless ``varying``, the live count of every frame).
    frames : int
        Frames to write.
    varying : bool
        Fountain-like: the writer is opened with ``n_capacity=1`` (as a run that
        starts empty does) and the live count rises linearly from 0 to ``n`` over the
        frames, with colour (n, 3) float32 and alpha (n,) float32 extras.
    compression : str or None
        Passed to the writer.
    path : str, optional
        File to write (replaced); default a temporary file, removed afterwards.
    writer_cls : class, optional
        Writer to time (default :class:`TrajectoryWriter`; e.g. an older version's).

    Returns
    -------
    dict
        ``frames``, ``seconds`` (write_frame and close), ``payload_mb`` (live bytes
        given: float32 position and velocity, int64 id, extras; 1 MB = 1e6 bytes),
        ``mb_per_s`` (payload_mb / seconds), ``file_mb`` (size on disk).
    """
    writer_cls = writer_cls or TrajectoryWriter
    rng = np.random.default_rng(seed)
    pos = rng.random((n, 3), dtype=np.float32)
    vel = rng.standard_normal((n, 3), dtype=np.float32)
    ids = np.arange(n, dtype=np.int64)
    color = rng.random((n, 3), dtype=np.float32)
    alpha = rng.random(n, dtype=np.float32)
    own = path is None
    if own:
        fd, path = tempfile.mkstemp(suffix=".h5")
        os.close(fd)
    if os.path.exists(path):
        os.unlink(path)
    payload = 0
    try:
        t0 = _time.perf_counter()
        w = writer_cls(path, n_capacity=1 if varying else n, box_lo=[0, 0, 0],
                       box_hi=[1, 1, 1], boundary=["periodic"] * 3,
                       compression=compression)
        for k in range(frames):
            m = int(round(n * k / max(frames - 1, 1))) if varying else n
            extra = {"color": color[:m], "alpha": alpha[:m]} if varying else None
            # a moving system: positions change every frame (compression sees new data)
            pos += np.float32(1e-3)
            w.write_frame(k, 0.01 * k, position=pos, velocity=vel, ids=ids, count=m,
                          observables={"kinetic_energy": 1.0, "particle_count": m},
                          extra=extra)
            payload += m * (12 + 12 + 8 + (16 if varying else 0))
        w.close()
        seconds = _time.perf_counter() - t0
        size = os.path.getsize(path)
    finally:
        if own and os.path.exists(path):
            os.unlink(path)
    return {"frames": frames, "seconds": seconds, "payload_mb": payload / 1e6,
            "mb_per_s": payload / 1e6 / seconds, "file_mb": size / 1e6}
