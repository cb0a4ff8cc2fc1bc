"""``particlesim export FILE.h5 --to OUT.gsd|OUT.xyz|OUT.lammpstrj``: a trajectory for other tools.

The common particle viewers and analysis tools (OVITO, VMD, MDAnalysis, HOOMD's own scripts,
LAMMPS post-processing) read HOOMD's GSD, (extended) XYZ or LAMMPS text dumps, and few read
H5MD. Each frame of the H5MD trajectory becomes one frame of the export, with that frame's own
particle count (a Reeves system or a growing cell sheet changes it every frame), its step, its
time and the box:

========== ================================================================================
format     what a frame holds
========== ================================================================================
``.gsd``   (through the ``gsd`` package, ``pip install 'particlesim[export]'``)
           ``configuration.step``, ``configuration.box = [Lx, Ly, Lz, 0, 0, 0]``;
           ``particles.position`` (float32) shifted by ``-(lo + hi) / 2``, because a HOOMD box
           is centred on the origin, ``particles.velocity``, ``particles.orientation`` (the
           boids' ``(w, x, y, z)`` quaternion), ``particles.diameter`` (2 x the ``size``
           field, the radius a particle is drawn with, or 2 x the scene's ``[particles]
           radius``); every other per-particle field and the ids as
           ``log["particles/<name>"]``; ``log["particlesim/time"]``,
           ``log["particlesim/box_center"]`` (add it back for the simulation's coordinates) and
           ``log["particlesim/<observable>"]``.
``.xyz``   extended XYZ: the count, a comment line with ``Lattice``, ``Origin`` (= lo),
           ``pbc``, ``Properties``, ``Step``, ``Time`` and the observables, then one line a
           particle: species ``A``, position, velocity, ``id`` and every other field.
``.lammpstrj`` a LAMMPS text dump (``dump custom``): ``ITEM: TIMESTEP``, ``ITEM: NUMBER OF
           ATOMS``, ``ITEM: BOX BOUNDS`` with ``lo hi`` per axis and the flags ``pp``
           (periodic), ``ff`` (reflecting) or ``ss`` (open), ``ITEM: ATOMS id type x y z vx vy
           vz ...``; a field of k components is k columns ``name[1]`` .. ``name[k]``.
========== ================================================================================

Positions are unchanged in XYZ and LAMMPS files (both carry the box's lower corner); ids are the
simulation's (from 0: LAMMPS numbers atoms from 1, other tools do not care). MDAnalysis reads
XYZ and LAMMPS dumps of a fixed count only (its readers refuse a count that changes); OVITO
and gsd read every frame. MDAnalysis's LAMMPS reader moves positions by ``-lo`` (to a box
from the origin) and takes time as step x its ``dt`` argument.
"""
import math
import os
import tempfile
import tomllib

import numpy as np

from .io import H5MDError, Trajectory

#: file extension -> format name
FORMATS = {".gsd": "gsd", ".xyz": "xyz", ".lammpstrj": "lammps"}

_LAMMPS_FLAGS = {"periodic": "pp", "reflect": "ff", "open": "ss"}


class ExportError(ValueError):
    """An export that cannot be made; ``str()`` is one line naming the file and the problem."""


def export_format(out):
    """The format of output path ``out`` from its extension (ExportError for any other)."""
    ext = os.path.splitext(os.fspath(out))[1].lower()
    if ext not in FORMATS:
        what = f"unknown extension {ext!r}" if ext else "no extension"
        raise ExportError(f"{out}: {what}; the export formats are {', '.join(FORMATS)}")
    return FORMATS[ext]


def check_output(out, overwrite=False):
    """Raise ExportError when ``out`` cannot be written (its format, an existing file without
    ``overwrite``, a directory, a missing directory); returns the format name."""
    fmt = export_format(out)
    p = os.fspath(out)
    if os.path.isdir(p):
        raise ExportError(f"{p}: is a directory; give a file name")
    if os.path.lexists(p) and not overwrite:
        raise ExportError(f"{p}: output exists (use --overwrite to replace it)")
    parent = os.path.dirname(os.path.abspath(p))
    if not os.path.isdir(parent):
        raise ExportError(f"{p}: directory {parent} does not exist")
    if fmt == "gsd":
        _gsd_hoomd()
    return fmt


def _gsd_hoomd():
    try:
        import gsd.hoomd
    except ImportError:
        raise ExportError("GSD export needs the gsd package: pip install 'particlesim[export]' "
                          "(or pip install gsd)") from None
    return gsd.hoomd


class _Frames:
    """The frames of an open Trajectory with what every format needs: per frame the live
    particles' fields (id order as stored), the step, the time and the observables."""

    def __init__(self, traj):
        self.t = traj
        self.lo, self.hi = np.asarray(traj.box_lo, float), np.asarray(traj.box_hi, float)
        self.kinds = tuple(traj.boundary_kinds or ["periodic" if b == "periodic" else "open"
                                                   for b in traj.boundary])
        self.steps, self.times = traj.steps, traj.times
        self.fields = [f for f in traj.field_names if f not in ("position", "velocity", "id")]
        # observables sampled at the frames' steps (a sample missing at a frame is NaN)
        self.obs = {}
        for name in traj.observable_names:
            s, _, v = traj.observable(name)
            v = np.asarray(v, float)
            if v.ndim != 1:
                continue
            col = np.full(len(self.steps), np.nan)
            if len(s):
                j = np.clip(np.searchsorted(s, self.steps), 0, len(s) - 1)
                hit = s[j] == self.steps
                col[hit] = v[j[hit]]
            self.obs[name] = col
        self.radius = _scene_radius(traj.scene_text)

    def __len__(self):
        return self.t.n_frames

    def present(self, f):
        """The other fields that frame ``f`` holds (a field that first appeared in a later
        frame is absent from the earlier ones)."""
        return [name for name in self.fields if name in f]

    def frame(self, k):
        f = self.t.frame(k, fields="all")
        n = len(f["position"])
        if "velocity" not in f:
            f["velocity"] = np.full((n, 3), np.nan)
        if "id" not in f:
            f["id"] = np.arange(n, dtype=np.int64)
        return f


def _scene_radius(text):
    """``[particles] radius`` of the stored scene, or None (the scene need not validate: only
    a number is read)."""
    if not text:
        return None
    try:
        r = tomllib.loads(text).get("particles", {}).get("radius")
    except (tomllib.TOMLDecodeError, AttributeError):
        return None
    return float(r) if isinstance(r, (int, float)) and not isinstance(r, bool) else None


def _columns(name, a):
    """Per-particle field ``a`` (n,) or (n, k) as (column names, (n, k) array)."""
    a = np.asarray(a)
    if a.ndim == 1:
        return [name], a[:, None]
    k = int(np.prod(a.shape[1:]))
    return [f"{name}[{i + 1}]" for i in range(k)], a.reshape(a.shape[0], k)


def _fmt_for(dtype):
    """printf format that gives ``dtype``'s values back exactly when read."""
    dtype = np.dtype(dtype)
    if dtype.kind in "iub":
        return "%d"
    return "%.9g" if dtype.itemsize <= 4 else "%.17g"


def _table(arrays):
    """Lines of text, one a row, from a list of (n, k) arrays (each column in a format that
    reads back exactly)."""
    fmt = " ".join(_fmt_for(a.dtype) for a in arrays for _ in range(a.shape[1]))
    cols = [c for a in arrays for c in np.asarray(a).T.tolist()]
    return [fmt % row for row in zip(*cols)]


def _write_xyz(fr, fh):
    edges = fr.hi - fr.lo
    lattice = " ".join(_num(x) for x in np.diag(edges).ravel())
    pbc = " ".join("T" if k == "periodic" else "F" for k in fr.kinds)
    for k in range(len(fr)):
        f = fr.frame(k)
        n = len(f["position"])
        props = ["species:S:1", "pos:R:3", "velo:R:3", "id:I:1"]
        arrays = [f["position"], f["velocity"], f["id"].reshape(-1, 1)]
        for name in fr.present(f):
            _, a = _columns(name, f[name])
            kind = "I" if a.dtype.kind in "iub" else "R"
            props.append(f"{name}:{kind}:{a.shape[1]}")
            arrays.append(a)
        obs = " ".join(f"{name}={_num(v[k])}" for name, v in fr.obs.items())
        fh.write(f"{n}\n")
        fh.write(f'Lattice="{lattice}" Origin="{" ".join(_num(x) for x in fr.lo)}" pbc="{pbc}" '
                 f'Properties={":".join(props)} Step={int(fr.steps[k])} Time={_num(fr.times[k])}'
                 + (f" {obs}" if obs else "") + "\n")
        for line in _table(arrays):
            fh.write(f"A {line}\n")


def _write_lammps(fr, fh):
    flags = " ".join(_LAMMPS_FLAGS[k] for k in fr.kinds)
    for k in range(len(fr)):
        f = fr.frame(k)
        n = len(f["position"])
        cols = ["id", "type", "x", "y", "z", "vx", "vy", "vz"]
        arrays = [f["id"].reshape(-1, 1), np.ones((n, 1), np.int64), f["position"], f["velocity"]]
        for name in fr.present(f):
            c, a = _columns(name, f[name])
            cols += c
            arrays.append(a)
        fh.write(f"ITEM: TIMESTEP\n{int(fr.steps[k])}\nITEM: NUMBER OF ATOMS\n{n}\n")
        fh.write(f"ITEM: BOX BOUNDS {flags}\n")
        for a in range(3):
            fh.write(f"{_num(fr.lo[a])} {_num(fr.hi[a])}\n")
        fh.write("ITEM: ATOMS " + " ".join(cols) + "\n")
        for line in _table(arrays):
            fh.write(line + "\n")


def _write_gsd(fr, path):
    hoomd = _gsd_hoomd()
    center = 0.5 * (fr.lo + fr.hi)
    edges = fr.hi - fr.lo
    with hoomd.open(path, "w") as g:
        for k in range(len(fr)):
            f = fr.frame(k)
            n = len(f["position"])
            s = hoomd.Frame()
            s.configuration.step = int(fr.steps[k])
            s.configuration.dimensions = 3
            s.configuration.box = [*edges.tolist(), 0.0, 0.0, 0.0]
            p = s.particles
            p.N = n
            p.types = ["A"]
            p.typeid = np.zeros(n, np.uint32)
            p.position = (np.asarray(f["position"], np.float64) - center).astype(np.float32)
            p.velocity = np.asarray(f["velocity"], np.float32)
            if "size" in f:                 # Reeves, cellular: the radius each particle is drawn with
                p.diameter = (2 * np.asarray(f["size"], np.float64)).astype(np.float32)
            elif fr.radius is not None:
                p.diameter = np.full(n, 2 * fr.radius, np.float32)
            log = {"particles/id": np.asarray(f["id"], np.int64)}
            for name in fr.present(f):
                a = np.asarray(f[name])
                if name == "orientation" and a.ndim == 2 and a.shape[1] == 4:
                    p.orientation = a.astype(np.float32)   # (w, x, y, z), HOOMD's order too
                log[f"particles/{name}"] = a
            log["particlesim/time"] = np.array([fr.times[k]], np.float64)
            log["particlesim/box_center"] = center.astype(np.float64)
            for name, v in fr.obs.items():
                log[f"particlesim/{name}"] = np.array([v[k]], np.float64)
            s.log = log
            g.append(s)


def _num(x):
    x = float(x)
    return repr(x) if math.isfinite(x) else ("nan" if math.isnan(x) else ("inf" if x > 0 else "-inf"))


def export(src, out, overwrite=False):
    """Write the trajectory ``src`` (H5MD) as ``out`` in the format its extension names.

    The file is written next to ``out`` under a temporary name and renamed over it at the end,
    so a failed export leaves no half-written file (and an existing ``out`` untouched).

    Returns
    -------
    dict
        ``format``, ``frames``, ``particles`` (the live counts of the first and last frame).

    Raises
    ------
    ExportError, H5MDError
        with one line naming the file and the problem.
    """
    fmt = check_output(out, overwrite)
    out = os.fspath(out)
    with Trajectory(src) as t:
        if t.n_frames == 0:
            raise ExportError(f"{src}: the trajectory has no frames")
        fr = _Frames(t)
        fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(out)}.", dir=os.path.dirname(os.path.abspath(out)))
        os.close(fd)
        try:
            if fmt == "gsd":
                os.unlink(tmp)          # gsd creates the file itself
                _write_gsd(fr, tmp)
            else:
                with open(tmp, "w") as fh:
                    (_write_xyz if fmt == "xyz" else _write_lammps)(fr, fh)
            os.replace(tmp, out)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        counts = (t.n_live(0), t.n_live(-1))
    return {"format": fmt, "frames": len(fr), "particles": counts}


__all__ = ["ExportError", "FORMATS", "check_output", "export", "export_format", "H5MDError"]
