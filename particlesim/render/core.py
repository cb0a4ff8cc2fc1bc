"""The renderer: particles -> floating-point image -> 8-bit sRGB PNG.

The work is done by the kernels of :mod:`particlesim.kernels.render`, compiled for the
chosen backend through its :class:`~particlesim.backend.compiler.KernelSet`.
"""
import math
import os

import numpy as np

from .camera import Camera

SHAPES = {"point": 0, "blob": 1, "streak": 2, "glyph": 3}
FOOTPRINTS = {"gaussian": 0, "disc": 1, "sphere": 2}
TONEMAPS = {"exp": 0, "reinhard": 1}


#: largest memory for the per-thread image copies of privatised accumulation
PRIVATE_MAX_BYTES = 1 << 30


class RenderError(ValueError):
    """Bad input to the renderer (the message says which argument and why)."""


class Renderer:
    """An image of ``width x height`` pixels on one backend, into which particles are splatted.

    Parameters
    ----------
    width, height : int, pixels
    backend : 'cpu' or 'cuda'
    precision : kernel float type, 'float32' (default) or 'float64'; the image itself is
        always float32.

    The image lives on the backend as a flat ``(height * width * 3,)`` float32 array
    (:attr:`buffer`); :meth:`image` returns it as ``(height, width, 3)`` on the host.
    """

    def __init__(self, width, height, backend="cpu", precision="float32"):
        from ..backend import get_backend

        width, height = int(width), int(height)
        if width < 1 or height < 1:
            raise RenderError(f"image size must be at least 1x1 pixels, got {width}x{height}")
        if precision not in ("float32", "float64"):
            raise RenderError(f"precision must be float32 or float64, got {precision!r}")
        self.width, self.height = width, height
        self.be = get_backend(backend)
        self.backend = backend
        self.dtype = np.dtype(precision)
        self.ks = self.be.kernel_set(precision, {})
        self.buffer = self.be.zeros(width * height * 3, np.float32)
        self._one = {}
        self._copies = None
        self._pix = self._val = None

    # -- helpers -------------------------------------------------------------------------
    def _const(self, key, host):
        """A cached one-element attribute array on the backend (a value shared by all particles)."""
        arr = self._one.get(key)
        if arr is None:
            arr = self.be.asarray(host)
            self._one[key] = arr
        return arr

    def _dev(self, a, dtype):
        if isinstance(a, np.ndarray) or np.isscalar(a) or isinstance(a, (list, tuple)):
            return self.be.asarray(np.asarray(a, dtype=dtype))
        return a  # already on the backend

    def clear(self):
        """Set every pixel to zero."""
        self.ks.launch("k_render_clear", self.width * self.height * 3, self.buffer)

    def render_params(self, footprint="gaussian", shutter=0.0, gain=1.0, motion_blur=False,
                      max_radius=64.0, glyph_min=3.0):
        if footprint not in FOOTPRINTS:
            raise RenderError(f"footprint must be one of {', '.join(FOOTPRINTS)}, got {footprint!r}")
        shutter, gain = float(shutter), float(gain)
        if not (shutter >= 0.0 and math.isfinite(shutter)):
            raise RenderError(f"shutter must be a finite time >= 0, got {shutter}")
        if not (gain >= 0.0 and math.isfinite(gain)):
            raise RenderError(f"gain must be finite and >= 0, got {gain}")
        if not max_radius >= 0.5 or not glyph_min >= 0.0:
            raise RenderError("max_radius must be >= 0.5 and glyph_min >= 0 pixels")
        return np.array([FOOTPRINTS[footprint], shutter, gain, 1.0 if motion_blur else 0.0,
                         max_radius, glyph_min, 0.0], dtype=np.float64)

    # -- drawing -------------------------------------------------------------------------
    def accumulation(self, n, accumulate="auto"):
        """'atomic' or 'private' for ``n`` particles (see :meth:`splat`)."""
        if accumulate not in ("auto", "atomic", "private"):
            raise RenderError(f"accumulate must be 'auto', 'atomic' or 'private', got {accumulate!r}")
        if accumulate != "auto":
            return accumulate
        m = self.width * self.height * 3
        if (self.backend == "cpu" and n >= self.width * self.height // 8
                and self._threads() * m * 4 <= PRIVATE_MAX_BYTES):
            return "private"
        return "atomic"

    def _threads(self):
        import numba
        return max(1, numba.get_num_threads())

    def splat(self, pos, n, camera, vel=None, color=None, alpha=None, size=None, shape=None,
              heading=None, footprint="gaussian", shutter=0.0, gain=1.0, motion_blur=False,
              max_radius=64.0, glyph_min=3.0, accumulate="auto"):
        """Add ``n`` particles to the image (arrays already on the backend, or host arrays).

        Layout as in the state: ``pos``, ``vel``, ``color``, ``heading`` are ``(3, m)`` and
        ``alpha``, ``size``, ``shape`` ``(m,)`` with ``m >= n``, or ``m == 1`` for one value
        shared by all particles (``None``: velocity 0, white, alpha 1, size 0, blob).
        Sizes are radii in length units; the real arrays must have the renderer's precision.

        ``accumulate``: 'atomic' - one thread per particle, atomic adds into the one image
        (GPU, and small counts on the CPU); 'private' - one image copy per CPU thread, each
        filled by one thread with plain adds, then summed (no atomics, so memory accesses
        overlap; on the CPU much faster for many particles, and the summation order is
        fixed for a given thread count); plain points go through a two-pass path there
        (pixel offsets first, then a lean scatter loop); 'auto' picks private on the CPU for
        ``n >= width*height/8`` when the copies fit in PRIVATE_MAX_BYTES, else atomic.
        """
        rd = self.dtype
        if not isinstance(camera, Camera):
            raise RenderError(f"camera must be a particlesim.render.Camera, got {type(camera).__name__}")
        n = int(n)
        mode = self.accumulation(n, accumulate)
        cam = self.be.asarray(camera.params(self.width, self.height), rd)
        rph = self.render_params(footprint, shutter, gain, motion_blur, max_radius, glyph_min)
        rph[6] = 1.0 if mode == "private" else 0.0
        rp = self.be.asarray(rph, rd)
        vel = self._const(("vel",), np.zeros((3, 1), rd)) if vel is None else self._dev(vel, rd)
        color = self._const(("color",), np.ones((3, 1), rd)) if color is None else self._dev(color, rd)
        alpha = self._const(("alpha",), np.ones(1, rd)) if alpha is None else self._dev(alpha, rd)
        size = self._const(("size",), np.zeros(1, rd)) if size is None else self._dev(size, rd)
        shape = self._const(("shape",), np.ones(1, np.int64)) if shape is None else self._dev(shape, np.int64)
        heading = self._const(("heading",), np.zeros((3, 1), rd)) if heading is None else self._dev(heading, rd)
        pos = self._dev(pos, rd)
        if mode == "atomic":
            self.ks.launch("k_render_splat", n, pos, vel, color, alpha, size, shape, heading, cam,
                           rp, self.width, self.height, self.buffer)
            return
        t = self._threads()
        m = self.width * self.height * 3
        if self._copies is None or self._copies.shape[0] != t * m:
            self._copies = self.be.zeros(t * m, np.float32)  # zeroed again by k_render_sum_copies
        chunk = (n + t - 1) // t
        if self._pix is None or self._pix.shape[0] < n:
            self._pix = self.be.empty(n, np.int64)
            self._val = self.be.empty((3, n), np.dtype(rd))
        self.ks.launch("k_render_point_pixels", n, pos, vel, color, alpha, shape, cam, rp, self.width,
                       self.height, self._pix, self._val)
        self.ks.launch("k_render_point_scatter", t, chunk, n, self._pix, self._val, m, self._copies)
        # a host-side shape array that says 'all plain points' needs no second pass
        only_points = (isinstance(shape, np.ndarray) and not (rph[1] > 0 and rph[3] > 0)
                       and bool(np.all(shape[: n if shape.shape[0] > 1 else 1] == SHAPES["point"])))
        if not only_points:
            self.ks.launch("k_render_splat_private", t, chunk, n, pos, vel, color, alpha, size, shape,
                           heading, cam, rp, self.width, self.height, self._copies)
        self.ks.launch("k_render_sum_copies", m, self._copies, t, m, self.buffer)

    def image(self):
        """The floating-point image, ``(height, width, 3)`` float32 on the host (linear RGB)."""
        return self.be.to_host(self.buffer).reshape(self.height, self.width, 3)

    def tonemap(self, exposure="auto", operator="exp"):
        """The image as 8-bit sRGB, ``(height, width, 3)`` uint8 on the host (see :func:`tonemap`)."""
        if exposure == "auto":
            exposure = auto_exposure(self.image(), operator)
        tp = self.be.asarray(_tonemap_params(exposure, operator), self.dtype)
        out = self.be.zeros(self.width * self.height * 3, np.uint8)
        self.ks.launch("k_render_tonemap", self.width * self.height * 3, self.buffer, tp, out)
        return self.be.to_host(out).reshape(self.height, self.width, 3)


def _tonemap_params(exposure, operator):
    if operator not in TONEMAPS:
        raise RenderError(f"tone-mapping operator must be one of {', '.join(TONEMAPS)}, got {operator!r}")
    exposure = float(exposure)
    if not (exposure > 0.0 and math.isfinite(exposure)):
        raise RenderError(f"exposure must be a positive number or 'auto', got {exposure}")
    return np.array([TONEMAPS[operator], exposure], dtype=np.float64)


def auto_exposure(image, operator="exp", percentile=99.5, target=0.92):
    """An exposure that maps the ``percentile`` of the lit pixels' luminance to ``target``
    (before the sRGB curve), so a few hot spots saturate and the rest stays visible.
    1.0 for an empty image."""
    img = np.asarray(image, dtype=np.float64)
    lum = (0.2126 * img[..., 0] + 0.7152 * img[..., 1] + 0.0722 * img[..., 2]).ravel()
    lum = lum[np.isfinite(lum) & (lum > 0)]
    if lum.size == 0:
        return 1.0
    ref = float(np.percentile(lum, percentile))
    if operator == "reinhard":
        return target / (1.0 - target) / ref
    return -math.log(1.0 - target) / ref


def _as_n3(a, n, name, dtype=np.float64):
    """(n, 3) or (3,) host data -> (3, n) or (3, 1) contiguous array."""
    a = np.asarray(a, dtype=dtype)
    if a.shape == (3,):
        return np.ascontiguousarray(a.reshape(3, 1))
    if a.shape != (n, 3):
        raise RenderError(f"{name} must have shape ({n}, 3) or (3,), got {a.shape}")
    return np.ascontiguousarray(a.T)


def _as_n(a, n, name, dtype=np.float64):
    a = np.asarray(a, dtype=dtype)
    if a.ndim == 0:
        return a.reshape(1)
    if a.shape != (n,):
        raise RenderError(f"{name} must have shape ({n},) or be a scalar, got {a.shape}")
    return np.ascontiguousarray(a)


def render_frame(positions, colors=None, alphas=None, sizes=None, shapes=None, velocities=None,
                 headings=None, camera=None, width=640, height=480, backend="cpu",
                 footprint="gaussian", shutter=0.0, gain=1.0, motion_blur=False,
                 precision="float32", max_radius=64.0, glyph_min=3.0, accumulate="auto"):
    """Render particles additively into a linear floating-point image.

    Parameters
    ----------
    positions : (n, 3) array, length units
    colors : (n, 3) or (3,) linear RGB, default white
    alphas : (n,) or scalar transparency (a weight on the colour), default 1
    sizes : (n,) or scalar blob radius in length units, default 0 (one pixel)
    shapes : (n,) int or scalar or name: 0/'point' (one pixel), 1/'blob' (footprint of
        radius ``size``), 2/'streak' (a blob streaked along the velocity when ``shutter`` >
        0), 3/'glyph' (a triangle along ``headings``); default 'glyph' with headings,
        else 'blob'
    velocities : (n, 3) or (3,), length/time (for streaks), default 0
    headings : (n, 3) or (3,) direction of each particle (for glyphs)
    camera : :class:`Camera`; default :meth:`Camera.fit` to the particles' bounding box
    width, height : image size in pixels
    backend : 'cpu' or 'cuda'
    footprint : 'gaussian' (sigma = size/2, cut at 3 sigma), 'disc' or 'sphere'
    shutter : exposure time; a streak covers ``[t - shutter/2, t + shutter/2]``, i.e. it is
        ``|v| * shutter`` long (in pixels after projection)
    motion_blur : streak every particle (not only shape 2) when ``shutter`` > 0
    gain : intensity factor on every particle
    max_radius : footprint radius cap in pixels; glyph_min : smallest glyph, pixels
    accumulate : 'auto', 'atomic' or 'private' (see :meth:`Renderer.splat`)

    Returns
    -------
    (height, width, 3) float32 image. A particle deposits ``color * alpha * gain`` in
    total (less what falls outside the image); overlapping particles add, in an order
    that depends on the thread schedule (so sums agree to rounding, not bitwise).
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise RenderError(f"positions must have shape (n, 3), got {pos.shape}")
    n = pos.shape[0]
    rd = np.dtype(precision)
    if int(width) < 1 or int(height) < 1:
        raise RenderError(f"image size must be at least 1x1 pixels, got {width}x{height}")
    if camera is None:
        fin = pos[np.all(np.isfinite(pos), axis=1)]
        lo, hi = (fin.min(0), fin.max(0)) if len(fin) else (-np.ones(3), np.ones(3))
        pad = np.maximum(1e-3, 0.05 * (hi - lo).max())
        camera = Camera.fit(lo - pad, hi + pad, aspect=width / height)
    if isinstance(shapes, str):
        if shapes not in SHAPES:
            raise RenderError(f"shape must be one of {', '.join(SHAPES)}, got {shapes!r}")
        shapes = SHAPES[shapes]
    if shapes is None:
        shapes = SHAPES["glyph"] if headings is not None else SHAPES["blob"]
    shp = _as_n(shapes, n, "shapes", np.int64)
    if np.any((shp < 0) | (shp > 3)):
        raise RenderError("shapes must be 0 (point), 1 (blob), 2 (streak) or 3 (glyph)")
    r = Renderer(width, height, backend, precision)
    r.splat(np.ascontiguousarray(pos.T, dtype=rd), n, camera,
            vel=None if velocities is None else _as_n3(velocities, n, "velocities", rd),
            color=None if colors is None else _as_n3(colors, n, "colors", rd),
            alpha=None if alphas is None else _as_n(alphas, n, "alphas", rd),
            size=None if sizes is None else _as_n(sizes, n, "sizes", rd),
            shape=shp,
            heading=None if headings is None else _as_n3(headings, n, "headings", rd),
            footprint=footprint, shutter=shutter, gain=gain, motion_blur=motion_blur,
            max_radius=max_radius, glyph_min=glyph_min, accumulate=accumulate)
    return r.image()


def tonemap(image, exposure="auto", operator="exp", backend="cpu"):
    """Linear float image ``(h, w, 3)`` -> 8-bit sRGB ``(h, w, 3)`` uint8.

    ``exposure`` k (or 'auto', see :func:`auto_exposure`); operator 'exp' maps
    ``x -> 1 - exp(-k x)``, 'reinhard' ``x -> k x / (1 + k x)``; then the sRGB curve.
    """
    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise RenderError(f"image must have shape (height, width, 3), got {img.shape}")
    r = Renderer(img.shape[1], img.shape[0], backend)
    r.buffer = r.be.asarray(img.reshape(-1))
    return r.tonemap(exposure, operator)


def write_image(pixels, path):
    """Write an 8-bit ``(h, w, 3)`` array as an image file (PNG by extension), with imageio,
    or matplotlib when imageio is not installed."""
    path = os.fspath(path)
    try:
        import imageio.v2 as iio
    except ImportError:
        iio = None
    try:
        if iio is not None:
            iio.imwrite(path, pixels)
        else:
            import matplotlib.image as mpimg
            mpimg.imsave(path, pixels)
    except BaseException:
        if os.path.exists(path):
            os.remove(path)
        raise


def save_png(image, path, exposure="auto", operator="exp", overwrite=True, backend="cpu"):
    """Tone-map a float image (or write an 8-bit one as is) to the PNG file ``path``."""
    path = os.fspath(path)
    if not overwrite and os.path.exists(path):
        raise FileExistsError(17, "output exists", path)
    img = np.asarray(image)
    pixels = img if img.dtype == np.uint8 else tonemap(img, exposure, operator, backend)
    write_image(pixels, path)
    return path
