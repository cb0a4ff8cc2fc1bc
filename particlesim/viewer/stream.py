"""Frames for the page: quantised positions, one colour byte, a heading for glyphs.

A frame carries only what the page draws. Positions are 16-bit fractions of the
quantisation box (the scene box, grown to the particles' bounding box when some are
outside it: an open boundary), so a 1M-particle frame is 6 MB of positions instead of 12
(float32) or 24 (float64); the error is (hi - lo) / 65535 per axis, 3e-5 of the box, well
under a particle radius in every built-in scene. The colour value (speed, height, an
attribute) is one byte between the frame's minimum and maximum, which the header carries
for the legend. Boids and other headed particles add three signed bytes, the unit heading.

Binary layout (little-endian; every section starts on a 4-byte boundary)::

    offset  size  type       field
    0       4     bytes      magic b"PSV1"
    4       4     uint32     header size in bytes (HEADER_SIZE = 96)
    8       4     uint32     n, particles in the frame
    12      4     uint32     flags: 1 colour, 2 heading, 4 collider, 8 paused, 16 playback
    16      8     float64    step
    24      8     float64    time (simulation units)
    32      12    float32x3  lo, quantisation box low corner
    44      12    float32x3  hi, quantisation box high corner
    56      8     float32x2  colour range: the values of bytes 0 and 255
    64      16    float32x4  collider centre (x, y, z) and radius (zeros when none)
    80      4     float32    particle radius (length units; 0 when unknown)
    84      4     uint32     serial, the snapshot's number (a page skips a frame it has)
    88      8     float64    steps per second of the run (0 when paused or playing back)
    96      6 n   uint16x3   positions, x y z per particle: x = lo + q / 65535 (hi - lo)
    ...     n     uint8      colour bytes (flag 1), then zero padding to 4 bytes
    ...     3 n   int8x3     heading * 127 (flag 2), then zero padding to 4 bytes

The page (static/viewer.js, ``parseFrame``) reads the same layout and hands the sections
to WebGL as they are (normalised integer vertex attributes: no per-particle work in
JavaScript).

A live run's frames are encoded by :func:`encode_soa` straight from the state's
structure-of-arrays copies ((3, n) positions): one compiled pass finds the bounding box and
the colour range, a second writes the positions and colour bytes (the colour value, a
height, a speed or an attribute, computed on the way), releasing the GIL, so the run's
thread steps on while a frame is encoded. NumPy would take a dozen passes over the data.
"""
import math
import struct

import numba
import numpy as np

MAGIC = b"PSV1"
HEADER = struct.Struct("<4sIII dd 3f 3f 2f 4f f I d")
HEADER_SIZE = HEADER.size
assert HEADER_SIZE == 96

FLAG_COLOR, FLAG_HEADING, FLAG_COLLIDER, FLAG_PAUSED, FLAG_PLAYBACK = 1, 2, 4, 8, 16
#: largest quantised coordinate
QMAX = 65535


def _pad4(k):
    return (-k) % 4


def dequantise_positions(q, lo, hi):
    """The positions the page draws (float64 (n, 3)) from the quantised ``q`` ((n, 3) uint16)."""
    lo = np.asarray(lo, np.float64)
    return lo + np.asarray(q, np.float64) / QMAX * (np.asarray(hi, np.float64) - lo)


def quantise_heading(h):
    """int8 (n, 3): unit vectors of ``h`` ((n, 3)) times 127 (a zero vector stays zero)."""
    h = np.asarray(h, np.float32)
    norm = np.sqrt(np.einsum("ij,ij->i", h, h))
    norm[~(norm > 0)] = 1.0
    u = h / norm[:, None] * np.float32(127.0)
    np.nan_to_num(u, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
    return np.rint(np.clip(u, -127, 127)).astype(np.int8)


#: colour modes of :func:`encode_soa`: none, height along ``up``, a scalar, a vector's magnitude
COLOR_NONE, COLOR_HEIGHT, COLOR_SCALAR, COLOR_MAGNITUDE = 0, 1, 2, 3


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _finite_range(row, lo, hi):
    """(min, max) of ``lo``, ``hi`` and the finite values of ``row`` (a NaN or Inf particle never
    widens the range). Selects, not branches: the loop vectorises."""
    a = lo
    b = hi
    for i in range(row.shape[0]):
        x = row[i]
        f = (x - x) == 0.0   # false for NaN and +-Inf
        lo_x = x if f else lo
        hi_x = x if f else hi
        a = lo_x if lo_x < a else a
        b = hi_x if hi_x > b else b
    return a, b


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _colour_values(mode, pos, vals, up, v):
    """v[i] = the colour value of particle i: height along ``up``, a scalar, or a vector's
    magnitude. One loop per mode, so the mode is not tested per particle."""
    n = pos.shape[1]
    if mode == COLOR_HEIGHT:
        u0 = up[0]
        u1 = up[1]
        u2 = up[2]
        for i in range(n):
            v[i] = pos[0, i] * u0 + pos[1, i] * u1 + pos[2, i] * u2
    elif mode == COLOR_SCALAR:
        for i in range(n):
            v[i] = vals[0, i]
    else:
        for i in range(n):
            a = vals[0, i]
            b = vals[1, i]
            c = vals[2, i]
            v[i] = math.sqrt(a * a + b * b + c * c)


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _quantise_row(row, lo, scale, top, out, stride, k):
    """out[stride i + k] = row[i] mapped from [lo, lo + top / scale] to [0, top], rounded; below
    the range or NaN: 0, above: top."""
    for i in range(row.shape[0]):
        t = (row[i] - lo) * scale
        t = t if t > 0.0 else 0.0   # a NaN compares false: 0
        t = t if t < top else top
        out[stride * i + k] = t + 0.5


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _quantise_soa(pos, box_lo, box_hi, mode, vals, up, q, cbytes, out):
    """Positions ``pos`` (3, n) -> ``q`` (3 n,) uint16 interleaved, colour values -> ``cbytes``
    (n,) uint8. ``out`` (8,) float64 gets the quantisation box (lo, hi) and the colour range.

    Row by row, with no test of the colour mode per particle: 1M positions coloured by height
    took 33-43 ms in one loop over the particles, 15 ms this way (measured beside a test run)."""
    n = pos.shape[1]
    lo = box_lo.copy()
    hi = box_hi.copy()
    for k in range(3):
        lo[k], hi[k] = _finite_range(pos[k], lo[k], hi[k])
        if not hi[k] - lo[k] > 0:
            hi[k] = lo[k] + 1.0
        _quantise_row(pos[k], lo[k], QMAX / (hi[k] - lo[k]), float(QMAX), q, 3, k)
    vmin, vmax = np.inf, -np.inf
    if mode != COLOR_NONE:
        v = np.empty(n, pos.dtype)
        _colour_values(mode, pos, vals, up, v)
        vmin, vmax = _finite_range(v, np.inf, -np.inf)
        cscale = 255.0 / (vmax - vmin) if vmax > vmin else 0.0
        _quantise_row(v, vmin, cscale, 255.0, cbytes, 1, 0)
    for k in range(3):
        out[k] = lo[k]
        out[3 + k] = hi[k]
    out[6] = vmin if vmax >= vmin else 0.0
    out[7] = vmax if vmax >= vmin else 0.0


def encode_soa(pos, lo, hi, *, color=COLOR_NONE, vals=None, up=(0.0, 1.0, 0.0), heading=None, step=0, time=0.0,
               collider=None, radius=0.0, serial=0, rate=0.0, paused=False, playback=False):
    """:func:`encode_frame` of structure-of-arrays data: ``pos`` (3, n), ``vals`` (k, n) for
    ``color`` :data:`COLOR_SCALAR` (k = 1) or :data:`COLOR_MAGNITUDE` (k = 3), ``up`` (3,) for
    :data:`COLOR_HEIGHT`, ``heading`` (n, 3) or None. Same bytes, one compiled pass."""
    pos = np.ascontiguousarray(pos)
    n = pos.shape[1]
    if color in (COLOR_SCALAR, COLOR_MAGNITUDE):
        vals = np.ascontiguousarray(np.asarray(vals).reshape(-1, n), dtype=pos.dtype)
    else:
        vals = np.zeros((1, 1), pos.dtype)
    size = HEADER_SIZE + 6 * n
    buf = bytearray(size + _pad4(size) + ((n + _pad4(n)) if color != COLOR_NONE else 0)
                    + ((3 * n + _pad4(3 * n)) if heading is not None else 0))
    q = np.frombuffer(buf, np.uint16, 3 * n, HEADER_SIZE)
    off = size + _pad4(size)
    cbytes = np.frombuffer(buf, np.uint8, n, off) if color != COLOR_NONE else np.zeros(1, np.uint8)
    out = np.zeros(8)
    _quantise_soa(pos, np.asarray(lo, np.float64), np.asarray(hi, np.float64), int(color), vals,
                  np.asarray(up, pos.dtype), q, cbytes, out)
    flags = (FLAG_PAUSED if paused else 0) | (FLAG_PLAYBACK if playback else 0)
    if color != COLOR_NONE:
        flags |= FLAG_COLOR
        off += n + _pad4(n)
    if heading is not None:
        buf[off:off + 3 * n] = quantise_heading(heading).tobytes()
        flags |= FLAG_HEADING
    c = (0.0, 0.0, 0.0, 0.0)
    if collider is not None:
        center, r = collider
        c = (*(float(x) for x in center), float(r))
        flags |= FLAG_COLLIDER
    HEADER.pack_into(buf, 0, MAGIC, HEADER_SIZE, n, flags, float(step), float(time), *out[:6],
                     *(out[6:8] if color != COLOR_NONE else (0.0, 0.0)), *c, float(radius),
                     int(serial) & 0xFFFFFFFF, float(rate))
    return buf


def encode_frame(pos, lo, hi, *, values=None, heading=None, step=0, time=0.0, collider=None, radius=0.0,
                 serial=0, rate=0.0, paused=False, playback=False):
    """The frame's bytes (layout in the module docstring; a ``bytearray``).

    Parameters
    ----------
    pos : (n, 3) float, positions (length units)
    lo, hi : (3,) float, the scene box; grown to the particles when they leave it
    values : (n,) float or None, the colour value of each particle
    heading : (n, 3) float or None, the direction a glyph points (any length)
    step, time : the frame's step and simulation time
    collider : ``(center (3,), radius)`` or None
    radius : float, particle radius (length units)
    serial : int, the snapshot number
    rate : float, steps per second of the run
    """
    pos = np.asarray(pos)
    if pos.dtype not in (np.float32, np.float64):
        pos = pos.astype(np.float64)
    return encode_soa(pos.T, lo, hi, color=COLOR_NONE if values is None else COLOR_SCALAR, vals=values,
                      heading=heading, step=step, time=time, collider=collider, radius=radius, serial=serial,
                      rate=rate, paused=paused, playback=playback)


def decode_frame(buf):
    """The frame of :func:`encode_frame` as a dict (for tests and tools; the page has its own
    reader): header fields, ``pos`` (n, 3) float64, ``color`` (n,) uint8 or None,
    ``heading`` (n, 3) int8 or None. Raises ValueError on a buffer that is not a frame."""
    buf = memoryview(buf)
    if len(buf) < HEADER_SIZE or bytes(buf[:4]) != MAGIC:
        raise ValueError("not a particlesim viewer frame (bad magic or short header)")
    (_, hsize, n, flags, step, time, *rest) = HEADER.unpack_from(buf, 0)
    lo, hi = np.array(rest[0:3]), np.array(rest[3:6])
    crange, coll, radius, serial, rate = tuple(rest[6:8]), rest[8:12], rest[12], rest[13], rest[14]
    off = hsize
    need = off + 6 * n
    if len(buf) < need:
        raise ValueError(f"frame of {n} particles is truncated ({len(buf)} bytes)")
    q = np.frombuffer(buf, np.uint16, 3 * n, off).reshape(n, 3)
    off = need + _pad4(need)
    out = {"n": n, "flags": flags, "step": step, "time": time, "lo": lo, "hi": hi, "color_range": crange,
           "radius": radius, "serial": serial, "rate": rate, "paused": bool(flags & FLAG_PAUSED),
           "pos": dequantise_positions(q, lo, hi), "color": None, "heading": None,
           "collider": (np.array(coll[:3]), coll[3]) if flags & FLAG_COLLIDER else None}
    if flags & FLAG_COLOR:
        out["color"] = np.frombuffer(buf, np.uint8, n, off).copy()
        off += n + _pad4(n)
    if flags & FLAG_HEADING:
        out["heading"] = np.frombuffer(buf, np.int8, 3 * n, off).reshape(n, 3).copy()
    return out
