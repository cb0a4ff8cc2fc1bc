"""Rendering trajectory files: one frame to a PNG, or every frame to a GIF / MP4 movie.

The per-particle attributes come from the file when present (written by the Reeves
model): ``color`` (n, 3) linear RGB, ``alpha`` (n,), ``size`` (n,) radius in length units,
``shape`` (n,) int (0 point, 1 blob, 2 streak, 3 glyph), and a heading field (n, 3)
(``orientation`` or ``heading``, or the name given) that draws oriented glyphs. Absent
ones default to white, alpha 1, the scene's ``[particles] radius`` (or 1/250 of the
largest box edge) and blobs.

Defaults that follow the scene (:func:`scene_picture_defaults`, :func:`auto_camera`): DEM
spheres are coloured by height with sphere footprints; colour ranges are the 1st..99th
percentiles of the coloured value in the frame (one range for a whole movie); the default
camera frames the particles' bounding box when they fill little of the box, and looks
straight down the z axis at a 2-D scene (``dims = 2``).
"""
import math
import os
import tomllib

import numpy as np

from .camera import Camera
from .core import SHAPES, Renderer, RenderError, auto_exposure, write_image

HEADING_FIELDS = ("orientation", "heading")
IMAGE_EXTENSIONS = (".png",)
MOVIE_EXTENSIONS = (".gif", ".mp4")


def _open(path):
    from ..io import Trajectory
    return Trajectory(path)


def _scene_table(traj):
    return _table_of_text(traj.scene_text)


def _table_of_text(text):
    if not text:
        return {}
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return {}


def scene_defaults(traj):
    """(particle radius or None, up vector) from the scene stored in the trajectory."""
    return text_defaults(traj.scene_text)


def text_defaults(text):
    """(particle radius or None, up vector) from scene TOML text (what a trajectory stores):
    the renderer's defaults, shared by ``particlesim render`` and the frames drawn during a run."""
    sc = _table_of_text(text)
    radius = sc.get("particles", {}).get("radius") if isinstance(sc.get("particles"), dict) else None
    up = np.array([0.0, 1.0, 0.0])
    g = sc.get("scene", {}).get("gravity") if isinstance(sc.get("scene"), dict) else None
    try:
        g = np.asarray(g, dtype=np.float64).reshape(3)
        if np.all(np.isfinite(g)) and np.linalg.norm(g) > 0:
            up = -g / np.linalg.norm(g)
    except (TypeError, ValueError):
        pass
    try:
        radius = float(radius) if radius is not None else None
    except (TypeError, ValueError):
        radius = None
    return radius, up


def scene_picture_defaults(table):
    """Picture defaults that depend on the scene (a TOML table: what a trajectory stores):
    DEM (the default model) is drawn as spheres coloured by height. Options and the scene's
    ``[render]`` section override these."""
    sc = table.get("scene") if isinstance(table.get("scene"), dict) else {}
    if sc.get("model", "dem") == "dem":
        return {"color_by": "height", "footprint": "sphere"}
    return {}


def is_planar(table):
    """A 2-D scene: a section (``[boids]``, ``[sph]``, ``[cellular]`` ...) says ``dims = 2``."""
    return any(isinstance(v, dict) and v.get("dims") == 2 for v in table.values())


#: the default camera frames the particles instead of the box when the diagonal of their
#: bounding box is below this fraction of the box's diagonal
FILL_FRACTION = 0.5
#: margin around the particles' bounding box, as a fraction of its diagonal
FRAME_MARGIN = 0.08


def frame_region(lo, hi, pos, size=0.0):
    """``(lo, hi)`` the default camera frames: the box ``lo .. hi``, or, when the particles
    ``pos`` ((n, 3), host) fill little of it (see :data:`FILL_FRACTION`) or there is no box
    (``lo`` None), their bounding box grown by a sphere radius ``size`` and a margin."""
    p = np.asarray(pos, float).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    if not len(p):
        return (lo, hi) if lo is not None else (-np.ones(3), np.ones(3))
    plo, phi = p.min(0) - size, p.max(0) + size
    diag = float(np.linalg.norm(phi - plo))
    if lo is not None and diag >= FILL_FRACTION * float(np.linalg.norm(np.asarray(hi) - np.asarray(lo))):
        return lo, hi
    pad = max(FRAME_MARGIN * diag, 1e-3 * (diag or 1.0), size)
    return plo - pad, phi + pad


def auto_camera(lo, hi, pos, width, height, up, size=0.0, planar=False, kind="perspective"):
    """The default camera: :meth:`Camera.fit` to :func:`frame_region`, from a three-quarter
    view above, or straight down the z axis (x to the right) for a 2-D scene."""
    flo, fhi = frame_region(lo, hi, pos, size)
    up = np.asarray(up, float)
    direction = None
    if planar:
        direction = (0.0, 0.0, 1.0)
        if abs(up[2]) > 0.9 * np.linalg.norm(up):
            up = np.array([0.0, 1.0, 0.0])
    return Camera.fit(flo, fhi, kind=kind, up=up, direction=direction, aspect=width / height)


def frames_positions(traj, frames, most=16):
    """Positions of up to ``most`` of the ``frames`` (evenly spaced), stacked: what a movie's
    one camera frames."""
    idx = list(frames)
    if len(idx) > most:
        idx = [idx[int(round(j))] for j in np.linspace(0, len(idx) - 1, most)]
    return np.concatenate([np.asarray(traj.frame(k, ("position",))["position"], float).reshape(-1, 3)
                           for k in idx]) if idx else np.zeros((0, 3))


def _box(traj):
    lo, hi = np.asarray(traj.box_lo, float), np.asarray(traj.box_hi, float)
    if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo):
        return lo, hi
    return None, None


def default_camera(traj, width, height, kind="perspective", up=None):
    """A camera that frames the trajectory's box (or, without a usable box, frame 0)."""
    lo, hi = _box(traj)
    if lo is None:
        p = traj.frame(0, ("position",))["position"]
        p = p[np.all(np.isfinite(p), axis=1)]
        lo, hi = (p.min(0), p.max(0)) if len(p) else (-np.ones(3), np.ones(3))
    if up is None:
        up = scene_defaults(traj)[1]
    return Camera.fit(lo, hi, kind=kind, up=up, aspect=width / height)


def framing_camera(lo, hi, width, height, up_default, kind="perspective", eye=None, look_at=None, up=None,
                   fov=None, view_height=None):
    """The camera of the picture settings: :meth:`Camera.fit` to the box ``[lo, hi]`` (``up``
    against gravity by default), with any of eye / look_at / up / fov / view_height replaced.
    Returns None when nothing is set (the callers then frame the box themselves, the same way)."""
    if eye is None and look_at is None and up is None and kind == "perspective" and fov is None \
            and view_height is None:
        return None
    base = Camera.fit(lo, hi, kind=kind, up=up if up is not None else up_default, aspect=width / height)
    try:
        return Camera(kind, eye if eye is not None else base.position,
                      look_at if look_at is not None else base.look_at,
                      up if up is not None else base.up, fov=35.0 if fov is None else fov,
                      view_height=view_height or base.view_height)
    except ValueError as e:
        raise RenderError(str(e)) from None


def _field(data, name, n, comps, path, k):
    a = data.get(name)
    if a is None:
        return None
    a = np.asarray(a)
    want = (n, comps) if comps > 1 else (n,)
    if a.shape != want:
        raise RenderError(f"{path}: field '{name}' of frame {k} has shape {a.shape}, expected {want}")
    return a


#: colour ramp for ``color_by`` (linear RGB, evenly spaced from low to high values)
RAMP = np.array([[0.05, 0.15, 1.0], [0.0, 0.75, 1.0], [0.2, 1.0, 0.3], [1.0, 0.85, 0.05], [1.0, 0.25, 0.05]])
COLOR_BY = ("height", "speed", "id", "pressure", "density")
#: the colour of particles a frame marks as ``boundary`` (SPH walls and obstacles) under ``color_by``
BOUNDARY_COLOR = (0.35, 0.35, 0.38)


#: the colour ramp spans these percentiles of the coloured value (outliers saturate)
COLOR_PERCENTILES = (1.0, 99.0)


def color_range(values):
    """``(lo, hi)``: the :data:`COLOR_PERCENTILES` of ``values`` (a flat spread is widened so
    that it maps to the ramp's middle)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if not len(v):
        return 0.0, 1.0
    lo, hi = (float(x) for x in np.percentile(v, COLOR_PERCENTILES))
    if not hi > lo:
        w = max(abs(lo), 1.0) * 1e-6
        lo, hi = lo - w, hi + w
    return lo, hi


def color_values(color_by, pos, vel, ids, up, data=None, fixed=None, path="frame"):
    """``(values in [0, 1], (lo, hi))`` of the particles for ``color_by``: height along ``up``,
    speed, (SPH) pressure or density mapped from ``fixed`` = (lo, hi), or when None from the
    :func:`color_range` of the frame's values (boundary particles excluded); 'id' is a
    golden-ratio hash of the id (neighbours differ), with no range."""
    n = len(pos)
    if color_by == "id":
        ids = np.arange(n) if ids is None else np.asarray(ids)
        return (ids * 0.6180339887498949) % 1.0, None
    if color_by in ("pressure", "density"):
        f = (data or {}).get(color_by)
        if f is None:
            raise RenderError(f"{path}: color_by={color_by!r} needs a '{color_by}' field "
                              "(SPH trajectories have one)")
        v = np.nan_to_num(np.asarray(f, float))
    elif color_by == "height":
        v = np.asarray(pos, float) @ np.asarray(up, float)
    else:  # speed
        if vel is None:
            raise RenderError(f"{path}: color_by='speed' needs a velocity field")
        v = np.linalg.norm(np.nan_to_num(np.asarray(vel, float)), axis=1)
    wall = (data or {}).get("boundary")
    live = v if wall is None else v[np.asarray(wall) == 0]
    lo, hi = fixed if fixed is not None else color_range(live)
    return (v - lo) / (hi - lo), (lo, hi)


def ramp(t):
    """Values in [0, 1] -> (n, 3) colours along :data:`RAMP`."""
    t = np.clip(np.nan_to_num(np.asarray(t, np.float64)), 0.0, 1.0) * (len(RAMP) - 1)
    k = np.minimum(t.astype(int), len(RAMP) - 2)
    f = (t - k)[:, None]
    return RAMP[k] * (1 - f) + RAMP[k + 1] * f


def box_edges(lo, hi, camera, width, height, level):
    """The 12 edges of the box ``[lo, hi]`` as streak particles (midpoint, edge vector, colour)
    whose pixels get about ``level`` each (a streak spreads its colour over its samples)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[(hi if (c >> a) & 1 else lo)[a] for a in range(3)] for c in range(8)])
    edges = [(c, c | (1 << a)) for c in range(8) for a in range(3) if not (c >> a) & 1]
    p0, p1 = corners[[e[0] for e in edges]], corners[[e[1] for e in edges]]
    s0, s1 = camera.project(p0, width, height), camera.project(p1, width, height)
    px_len = np.nan_to_num(np.linalg.norm(s1 - s0, axis=1), nan=0.0)
    samples = np.ceil(px_len) + 1
    col = np.outer(samples * level, [0.55, 0.6, 0.7])
    return {"n": len(edges), "pos": np.ascontiguousarray((0.5 * (p0 + p1)).T),
            "vel": np.ascontiguousarray((p1 - p0).T), "color": np.ascontiguousarray(col.T)}


class FrameSource:
    """Reads frames of a trajectory as render attributes (with the defaults above)."""

    def __init__(self, path, heading_field=None, size=None, color_by=None):
        if color_by is not None and color_by not in COLOR_BY:
            raise RenderError(f"color_by must be one of {', '.join(COLOR_BY)}, got {color_by!r}")
        self.color_by = color_by
        self.path = os.fspath(path)
        self.traj = _open(self.path)
        names = self.traj.field_names
        if heading_field is not None and heading_field not in names:
            self.traj.close()
            raise RenderError(f"{self.path}: no heading field {heading_field!r}; fields: {', '.join(names)}")
        if heading_field is None:
            # the first direction field with 3 components (boids' 'orientation' is a quaternion)
            heading_field = next((f for f in HEADING_FIELDS if f in names and self._components(f) == 3), None)
        elif self._components(heading_field) != 3:
            comps = self._components(heading_field)
            self.traj.close()
            raise RenderError(f"{self.path}: heading field {heading_field!r} has "
                              f"{comps} components per particle, expected 3")
        self.heading_field = heading_field
        radius, self.up = scene_defaults(self.traj)
        if size is None:
            if radius is None:
                lo, hi = _box(self.traj)
                radius = 0.004 * float((hi - lo).max()) if lo is not None else 0.01
            size = radius
        if not (float(size) >= 0 and math.isfinite(float(size))):
            raise RenderError(f"particle size must be a finite number >= 0, got {size}")
        self.size = float(size)
        self.table = _scene_table(self.traj)
        #: fixed (lo, hi) of the coloured value (a movie's), or None: each frame's own
        self.color_range = None
        self.last_range = None

    def _components(self, name):
        if self.traj.n_frames == 0:
            return 3
        a = np.asarray(self.traj.frame(0, (name,))[name])
        return int(np.prod(a.shape[1:])) if a.ndim > 1 else 1

    @property
    def n_frames(self):
        return self.traj.n_frames

    def index(self, k):
        n = self.traj.n_frames
        if n == 0:
            raise RenderError(f"{self.path}: the trajectory has no frames")
        if not -n <= int(k) < n:
            raise RenderError(f"{self.path}: frame {k} out of range (the file has {n} frames: 0..{n - 1})")
        return int(k) % n

    def attributes(self, k):
        """Render attributes of frame ``k``: dict of host arrays in the kernel layout."""
        k = self.index(k)
        data = self.traj.frame(k, fields="all")
        pos = _field(data, "position", len(data["position"]), 3, self.path, k)
        n = len(pos)
        vel = _field(data, "velocity", n, 3, self.path, k)
        col = _field(data, "color", n, 3, self.path, k)
        alpha = _field(data, "alpha", n, 1, self.path, k)
        size = _field(data, "size", n, 1, self.path, k)
        shape = _field(data, "shape", n, 1, self.path, k)
        head = _field(data, self.heading_field, n, 3, self.path, k) if self.heading_field else None
        if shape is None:
            shape = np.array([SHAPES["glyph"] if head is not None else SHAPES["blob"]])
        if col is None and self.color_by is not None and n:
            col = ramp(self._color_value(pos, vel, data.get("id"), n, data))
            wall = data.get("boundary")
            if wall is not None:
                col[np.asarray(wall) != 0] = BOUNDARY_COLOR
        soa = lambda a: None if a is None else np.ascontiguousarray(np.asarray(a, float).T)  # noqa: E731
        return {"n": n, "pos": soa(pos), "vel": soa(vel), "color": soa(col),
                "alpha": alpha, "size": np.array([self.size]) if size is None else size,
                "shape": np.asarray(shape, np.int64), "heading": soa(head),
                "has_shape": "shape" in data}

    def _color_value(self, pos, vel, ids, n, data=None):
        """Per-particle value in [0, 1] for ``color_by`` (the range :attr:`color_range` if set,
        else the frame's own, see :func:`color_values`)."""
        vals, rng = color_values(self.color_by, pos, vel, ids, self.up, data, self.color_range, self.path)
        self.last_range = rng
        return vals

    def close(self):
        self.traj.close()


#: brightness of the box edges after tone mapping, as 1 - exp(-BOX_LEVEL)
BOX_LEVEL = 0.12


def _render_attrs(renderer, attrs, camera, opts, exposure, operator, box=None):
    """Clear, splat one frame's particles, and (with ``box`` = (lo, hi)) its edges; returns
    the exposure (computed from the particles alone when 'auto')."""
    rd = renderer.dtype
    # host arrays are cast to the renderer's precision; backend arrays (a running state) are
    # passed as they are (the caller made them float32)
    cast = lambda a: None if a is None else (np.ascontiguousarray(a, dtype=rd)  # noqa: E731
                                             if isinstance(a, (np.ndarray, list, tuple)) else a)
    o = dict(opts)
    if not attrs["has_shape"] and o.get("shutter", 0.0) > 0.0:
        o["motion_blur"] = True  # no per-particle shapes in the file: --shutter blurs all
    renderer.clear()
    renderer.splat(cast(attrs["pos"]), attrs["n"], camera, vel=cast(attrs["vel"]), color=cast(attrs["color"]),
                   alpha=cast(attrs["alpha"]), size=cast(attrs["size"]), shape=attrs["shape"],
                   heading=cast(attrs["heading"]), **o)
    if exposure == "auto":
        exposure = auto_exposure(renderer.image(), operator)
    if box is not None:
        e = box_edges(box[0], box[1], camera, renderer.width, renderer.height, BOX_LEVEL / exposure)
        renderer.splat(cast(e["pos"]), e["n"], camera, vel=cast(e["vel"]), color=cast(e["color"]),
                       shape=np.array([SHAPES["streak"]]), shutter=1.0)
    return exposure


def check_output(path, kinds, overwrite):
    """Refuse a bad or existing output path before anything is rendered."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in kinds:
        raise RenderError(f"{path}: unsupported output type {ext or '(none)'!r}; use {' or '.join(kinds)}")
    if os.path.isdir(path):
        raise RenderError(f"{path}: is a directory")
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise RenderError(f"{path}: directory {parent} does not exist")
    if os.path.exists(path) and not overwrite:
        raise FileExistsError(17, "output exists", path)
    if ext == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise RenderError(f"{path}: writing .mp4 needs the imageio-ffmpeg package "
                              "(pip install imageio-ffmpeg); .gif works with plain imageio") from None
    return path


_SPLAT_OPTS = ("footprint", "shutter", "gain", "motion_blur", "max_radius", "glyph_min")


def render_file(path, frame=-1, out=None, width=800, height=600, camera=None, backend="cpu",
                exposure="auto", operator="exp", overwrite=False, heading_field=None, size=None,
                precision="float32", color_by=None, box=True, **splat_opts):
    """Render frame ``frame`` of the H5MD trajectory ``path``; write it to ``out`` (PNG) if given.

    ``camera`` defaults to :func:`auto_camera` (``up`` against the scene's gravity);
    ``size`` overrides the default particle radius; ``color_by`` ('height', 'speed' or 'id')
    colours particles without a ``color`` field along :data:`RAMP`; ``box`` draws the
    box edges faintly; ``splat_opts`` go to :meth:`Renderer.splat` (footprint, shutter,
    gain, motion_blur, ...).

    Returns ``(pixels, exposure)``: the 8-bit ``(height, width, 3)`` picture and the exposure used.
    Raises :class:`RenderError` for bad input and FileExistsError for an existing ``out``
    without ``overwrite``; nothing is written then.
    """
    bad = [k for k in splat_opts if k not in _SPLAT_OPTS]
    if bad:
        raise TypeError(f"render_file: unknown option(s) {bad}")
    if out is not None:
        out = check_output(out, IMAGE_EXTENSIONS, overwrite)
    src = FrameSource(path, heading_field, size, color_by)
    try:
        attrs = src.attributes(frame)
        lo, hi = _box(src.traj)
        cam = camera or auto_camera(lo, hi, attrs["pos"].T, width, height, src.up, src.size, is_planar(src.table))
    finally:
        src.close()
    r = Renderer(width, height, backend, precision)
    exposure = _render_attrs(r, attrs, cam, splat_opts, exposure, operator,
                             (lo, hi) if box and lo is not None else None)
    pixels = r.tonemap(exposure, operator)
    if out is not None:
        write_image(pixels, out)
    return pixels, exposure


def render_trajectory_frame(h5path, png_path, frame=-1, overwrite=True, **kw):
    """Write a PNG of one frame (default the last) of a trajectory; returns ``png_path``.

    For ``make run`` / ``particlesim run --render``; ``kw`` as for :func:`render_file`.
    """
    render_file(h5path, frame, png_path, overwrite=overwrite, **kw)
    return png_path


def write_movie(out, images, fps):
    """Write the 8-bit RGB ``images`` (an iterable of (h, w, 3) arrays) to a GIF or MP4 movie.

    A failure part-way removes the partial file: a movie is there complete, or not at all.
    """
    import imageio.v2 as iio

    ext = os.path.splitext(out)[1].lower()
    kw = {"duration": 1000.0 / float(fps), "loop": 0} if ext == ".gif" else {"fps": float(fps)}
    writer = iio.get_writer(out, mode="I", **kw)
    try:
        for im in images:
            writer.append_data(im)
        writer.close()
    except BaseException:
        writer.close()
        if os.path.exists(out):
            os.remove(out)
        raise


def render_movie(path, out, width=640, height=480, camera=None, backend="cpu", exposure="auto",
                 operator="exp", fps=10, frames=None, overwrite=False, heading_field=None, size=None,
                 precision="float32", progress=None, color_by=None, box=True, **splat_opts):
    """Render frames of a trajectory (all, or the indices ``frames``) to a GIF or MP4 movie.

    One camera (framing up to 16 of the frames), one exposure and one colour range for the
    whole movie ('auto': from the last frame rendered), so nothing flickers. MP4 needs the
    imageio-ffmpeg package (the ``plot`` extra). Returns the number of frames written.
    """
    bad = [k for k in splat_opts if k not in _SPLAT_OPTS]
    if bad:
        raise TypeError(f"render_movie: unknown option(s) {bad}")
    out = check_output(out, MOVIE_EXTENSIONS, overwrite)
    if not (float(fps) > 0 and math.isfinite(float(fps))):
        raise RenderError(f"fps must be positive, got {fps}")
    src = FrameSource(path, heading_field, size, color_by)
    try:
        idx = list(range(src.n_frames)) if frames is None else [src.index(k) for k in frames]
        if not idx:
            raise RenderError(f"{src.path}: no frames to render")
        lo, hi = _box(src.traj)
        cam = camera or auto_camera(lo, hi, frames_positions(src.traj, idx), width, height, src.up, src.size,
                                    is_planar(src.table))
        bx = (lo, hi) if box and lo is not None else None
        r = Renderer(width, height, backend, precision)
        # one colour range for the whole movie (the last frame's), so colours do not flicker
        last = src.attributes(idx[-1])
        src.color_range = src.last_range
        if exposure == "auto":
            exposure = _render_attrs(r, last, cam, splat_opts, "auto", operator)

        def images():
            for j, k in enumerate(idx):
                _render_attrs(r, src.attributes(k), cam, splat_opts, exposure, operator, bx)
                yield r.tonemap(exposure, operator)
                if progress is not None:
                    progress(j + 1, len(idx))

        write_movie(out, images(), fps)
    finally:
        src.close()
    return len(idx)
