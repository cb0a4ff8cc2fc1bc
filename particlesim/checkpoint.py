"""Checkpoints: the full state of a run in one HDF5 file, written atomically.

Contents: every persistent particle attribute of the live particles (exact bits; not the
scratch or within-step ones, see :func:`particlesim.state.register_attribute`), the step, the time,
the scene text and overrides it was built from, the backend-independent run options
(precision, substeps), the grid's adaptive state (slots per cell, build after a fallback)
and whatever a model adds (:meth:`Simulation.checkpoint_extra`). Random numbers are
counter-based, so the step *is* the generator state.

A resumed run repeats the uninterrupted one bit for bit on the same backend, precision and
thread count: the state arrays are restored exactly and nothing is recomputed (the
velocity-Verlet forces included).

File layout (HDF5; serial and MPI runs write the same layout, and either resumes the other)::

    /                    attrs: format = "particlesim-checkpoint", version, step, time,
                                precision, model, substeps (the count in use),
                                substeps_request ("auto" or the number), scene_source
    /scene_toml          the scene's TOML text (str)
    /overrides           the --set overrides applied to it (str array)
    /state               attrs: n (live particles, all ranks together)
    /state/<attribute>   one dataset per particle attribute, (n,) or (n, components), in the
                         run's dtype; rows in the serial run's order (an MPI checkpoint stores
                         them sorted by id, which is the serial order of the MPI-capable models)
    /grid                attrs: build ("sort"/"atomic" after a fallback), max_per_cell
                         (MPI: "sort" if any rank fell back, the largest max_per_cell)
    /extra/<name>        model state beyond the particle arrays (checkpoint_extra)
    /mpi                 only in checkpoints written under MPI (particlesim.mpi.checkpoint):
        attrs            size (P), axis, g (global cells along the axis), layers,
                         balance_count, substeps_request ("auto" or the number)
        counts  (P,)     owned particles of each rank at the checkpoint
        bounds  (P+1,)   the slab boundaries in global cells (load-balance state)
        rows    (n,)     the /state row of each particle in rank order and, within a rank, in
                         that rank's array order: rank r's particles are
                         rows[sum(counts[:r]) : sum(counts[:r+1])]
        grid_sort (P,), max_per_cell (P,)   each rank's grid adaptive state

A serial run ignores ``/mpi``. An MPI run with the same P restores every rank's particles in
its own order with the same slab bounds (bitwise the uninterrupted run); with another P, or
from a serial file, it redistributes the particles (sorted by id) by a fresh decomposition.
"""
import glob
import io
import os

import h5py
import numpy as np

FORMAT = "particlesim-checkpoint"
VERSION = 1


class CheckpointError(ValueError):
    """A file that is not a readable particlesim checkpoint; the message names the file."""


def grid_state(sim):
    """The grid's adaptive state as saved in ``/grid`` (None without a grid)."""
    if sim.grid is None:
        return None
    return {"build": sim.grid.build_kind, "max_per_cell": sim.grid.max_per_cell}


def save(sim, path):
    """Write ``sim``'s state to ``path`` atomically (a temporary file, then a rename)."""
    st = sim.state
    # the persistent attributes: scratch and within-step values are not part of the run's state
    write(sim, path, st.to_host(st.persistent_names), st.n, grid_state(sim), sim.checkpoint_extra())


def write(sim, path, arrays, n, grid, extra, more=None):
    """Write a checkpoint of ``sim``'s scene, step and time holding the particle ``arrays``
    (name -> host array of ``n`` rows), the ``grid`` state and the model's ``extra``;
    ``more(f)`` may add groups before the file is flushed (the MPI driver's ``/mpi``).
    Atomic: a temporary file, fsync, then a rename; a failed write raises OSError naming
    ``path`` and leaves the previous checkpoint as it was."""
    path = os.fspath(path)
    clean_stale_temporaries(path)
    # HDF5 builds the file in memory and the bytes go out with plain writes: when the disk is
    # full or a size limit is reached, an HDF5 file that fails to flush is left in a state that
    # crashes the interpreter later; a failed os.write is just an OSError with its errno
    buf = io.BytesIO()
    _write_image(sim, buf, arrays, n, grid, extra, more)
    tmp = f"{path}.tmp-{os.getpid()}"
    try:
        try:
            with open(tmp, "wb") as fh:
                fh.write(buf.getbuffer())
                fh.flush()
                os.fsync(fh.fileno())
        except OSError as e:
            raise OSError(e.errno, e.strerror, path) from None
        os.replace(tmp, path)
    except BaseException:
        # a full disk or a size limit must not leave a half file next to the last good checkpoint
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _pid_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True      # another user's process: alive, and not ours to judge
    except OSError:
        return True
    return True


def clean_stale_temporaries(path):
    """Remove ``{path}.tmp-PID`` files left by processes that died while writing (a kill during
    a save leaves one; nothing else ever removes it). Temporaries of live processes are kept:
    another run may be writing that checkpoint right now. Returns the paths removed."""
    path = os.fspath(path)
    removed = []
    for tmp in glob.glob(glob.escape(path) + ".tmp-*"):
        pid = tmp.rsplit(".tmp-", 1)[1]
        if not pid.isdigit() or int(pid) == os.getpid() or _pid_alive(int(pid)):
            continue
        try:
            os.unlink(tmp)
            removed.append(tmp)
        except OSError:
            pass
    return removed


def _write_image(sim, buf, arrays, n, grid, extra, more):
    with h5py.File(buf, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["version"] = VERSION
        f.attrs["step"] = sim.step_count
        f.attrs["time"] = sim.time
        f.attrs["precision"] = sim.precision
        f.attrs["model"] = sim.scene["scene"]["model"]
        f.attrs["substeps"] = sim.substeps
        # "auto" keeps adapting after a resume; the number is the count in use at the step
        f.attrs["substeps_request"] = str(getattr(sim, "_substeps_request", sim.substeps))
        f.attrs["scene_source"] = sim.scene.source
        f.create_dataset("scene_toml", data=sim.scene.text)
        f.create_dataset("overrides", data=np.array(list(sim.scene.overrides), dtype=object),
                         dtype=h5py.string_dtype())
        g = f.create_group("state")
        g.attrs["n"] = n
        for name, a in arrays.items():
            g.create_dataset(name, data=a)
        if grid is not None:
            gg = f.create_group("grid")
            gg.attrs["build"] = grid["build"]
            gg.attrs["max_per_cell"] = grid["max_per_cell"]
        ex = f.create_group("extra")
        for k, v in extra.items():
            ex.create_dataset(k, data=v)
        if more is not None:
            more(f)


def _str(v):
    return v.decode() if isinstance(v, bytes) else str(v)


def read(path, arrays=True):
    """The contents of the checkpoint at ``path`` as a dict of host data (``state``: name ->
    array, only with ``arrays``; ``mpi``: the ``/mpi`` group's attributes and datasets, or None).
    Raises :class:`CheckpointError` naming the file for a missing, foreign or corrupt file."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise CheckpointError(f"{path}: not an HDF5 file (corrupt or not a checkpoint)") from None
    try:
        with f:
            if f.attrs.get("format") != FORMAT:
                raise CheckpointError(f"{path}: not a particlesim checkpoint (no '{FORMAT}' format attribute)")
            if int(f.attrs["version"]) > VERSION:
                raise CheckpointError(f"{path}: checkpoint version {f.attrs['version']} is newer than this "
                                      f"particlesim ({VERSION})")
            out = {"path": path, "step": int(f.attrs["step"]), "time": float(f.attrs["time"]),
                   "precision": _str(f.attrs["precision"]), "model": _str(f.attrs["model"]),
                   "substeps": int(f.attrs["substeps"]),
                   "substeps_request": _str(f.attrs.get("substeps_request", str(int(f.attrs["substeps"])))),
                   "source": _str(f.attrs["scene_source"]),
                   "scene_text": _str(f["scene_toml"][()]),
                   "overrides": [_str(o) for o in f["overrides"][()]],
                   "n": int(f["state"].attrs["n"]), "names": sorted(f["state"])}
            out["state"] = {k: f["state"][k][()] for k in f["state"]} if arrays else None
            out["grid"] = ({"build": _str(f["grid"].attrs["build"]),
                            "max_per_cell": int(f["grid"].attrs["max_per_cell"])} if "grid" in f else None)
            out["extra"] = {k: f["extra"][k][()] for k in f["extra"]}
            out["mpi"] = None
            if "mpi" in f:
                m = f["mpi"]
                out["mpi"] = {k: (_str(v) if isinstance(v, (bytes, str)) else v.item() if hasattr(v, "item") else v)
                              for k, v in m.attrs.items()}
                out["mpi"].update({k: m[k][()] for k in m})
    except CheckpointError:
        raise
    except (KeyError, OSError, ValueError, TypeError, AttributeError) as e:
        raise CheckpointError(f"{path}: corrupt or incomplete checkpoint ({type(e).__name__}: {e})") from None
    return out


def scene_of(contents):
    """The Scene a checkpoint was built from. A scene that no longer validates is the
    checkpoint's fault (the file was edited, or written by another version): the error names
    the checkpoint, and the original file only as where the scene came from."""
    from .scene import SceneError, scene_from_text
    try:
        return scene_from_text(contents["scene_text"], contents["source"], contents["overrides"])
    except SceneError as e:
        where = f"[{e.section}]" + (f" {e.key}" if e.key else "") + ": " if e.section else ""
        raise CheckpointError(f"{contents['path']}: the scene stored in the checkpoint (from {e.file}) "
                              f"is invalid: {where}{e.problem}") from None


def check_state(path, arrays, names, n):
    """Why the checkpoint's particle ``arrays`` cannot be resumed (a message naming the file),
    or None: each of ``names`` present with ``n`` rows of its components, and finite positions
    and velocities (a NaN would only surface as a failed run, blamed on a later step)."""
    from .state import ATTRIBUTES
    missing = set(names) - set(arrays)
    if missing:
        return f"{path}: state lacks attributes {sorted(missing)}"
    for name in names:
        a = np.asarray(arrays[name])
        per = ATTRIBUTES[name][0] if name in ATTRIBUTES else None
        want = None if per is None else ((n, per) if per > 1 else (n,))
        if (want is not None and a.shape != want) or (want is None and (a.ndim == 0 or a.shape[0] != n)):
            return (f"{path}: corrupt checkpoint: state/{name} has shape {a.shape}, "
                    f"expected {want if want is not None else (n, '...')}")
    for name in ("pos", "vel"):
        if name in names and np.asarray(arrays[name]).dtype.kind == "f":
            bad = np.nonzero(~np.isfinite(np.asarray(arrays[name])).reshape(n, -1).all(axis=1))[0]
            if len(bad):
                return (f"{path}: corrupt checkpoint: state/{name} holds NaN or infinite values "
                        f"({len(bad)} rows, the first row {int(bad[0])})")
    return None


def apply_grid_state(sim, grid):
    """Restore the grid's adaptive state (``read(...)["grid"]``) onto ``sim.grid``."""
    if grid is None or sim.grid is None:
        return
    if grid["build"] != sim.grid.build_kind:
        sim.grid._switch_to_sort()
    sim.grid.max_per_cell = max(sim.grid.max_per_cell, int(grid["max_per_cell"]))
    if sim.grid.slots is not None:
        sim.grid.slots = sim.be.zeros(sim.grid.n_hash * sim.grid.max_per_cell, np.int32)


def load(path, backend="cpu", **kw):
    """Rebuild the Simulation a checkpoint holds, on ``backend``."""
    from .engine import make_simulation

    c = read(path)
    path = c["path"]
    auto = c["substeps_request"] == "auto"
    sim = make_simulation(scene_of(c), backend=backend, precision=c["precision"],
                          substeps="auto" if auto else c["substeps"], **kw)
    arrays = c["state"]
    names = sim.state.persistent_names
    err = check_state(path, arrays, names, c["n"])
    if err:
        raise CheckpointError(err)
    apply_grid_state(sim, c["grid"])
    sim.state.set(c["n"], **{k: arrays[k] for k in names})
    sim.step_count = c["step"]
    sim.time = c["time"]
    sim.restore_extra(c["extra"])
    if auto and getattr(sim, "substeps", c["substeps"]) != c["substeps"]:
        # the count the run had reached (the constructor chose one for the scene's start)
        sim.substeps = c["substeps"]
        sim._set_inner_dt()
    return sim
