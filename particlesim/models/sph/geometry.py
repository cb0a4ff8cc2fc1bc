"""Where the SPH particles start (host, NumPy): fluid blocks on a lattice, boundary particles in
layers behind the box walls and inside obstacles, the inflow's lattice layers, and the test of
a fluid particle that got through a wall (a leak).

Everything sits on one lattice, ``box.lo + (i + 1/2) dx`` (the box walls' layers continue it
outwards), so a fluid block and the walls around it meet at the spacing they have inside.
"""
import math

import numpy as np


def up_vector(gravity):
    """The unit vector against gravity (y when there is none)."""
    g = np.asarray(gravity, float)
    n = float(np.linalg.norm(g))
    return -g / n if n > 0 else np.array([0.0, 1.0, 0.0])


def _axis_sites(lo, hi, dx):
    """Lattice coordinates lo + (i + 1/2) dx inside [lo, hi]."""
    m = int(math.floor((hi - lo) / dx * (1 + 1e-12) + 1e-9))
    return lo + (np.arange(m) + 0.5) * dx


def mid_z(box):
    return 0.5 * (float(box["lo"][2]) + float(box["hi"][2]))


def fluid_block(block, box, dims, dx):
    """Sites of one ``[[fluid]]`` block: the box lattice inside [lo, hi] (z = the box's middle in 2-D)."""
    lo = np.maximum(np.asarray(block["lo"], float), box["lo"])
    hi = np.minimum(np.asarray(block["hi"], float), box["hi"])
    axes = []
    for a in range(dims):
        # the box lattice, restricted to the block
        s = _axis_sites(box["lo"][a], box["hi"][a], dx)
        axes.append(s[(s > lo[a]) & (s < hi[a])])
    if dims == 2:
        axes.append(np.array([mid_z(box)]))
    g = np.meshgrid(*axes, indexing="ij")
    return np.stack([x.ravel() for x in g], axis=1)


def walled_axes(box, dims):
    """Axes (of the first ``dims``) whose box faces are walls ('reflect')."""
    return [a for a in range(dims) if box["boundary"][a] == "reflect"]


def wall_particles(box, dims, dx, layers, lid_axis=None, lid_side=None):
    """Boundary particles behind the box walls: ``layers`` lattice layers outside each
    reflecting face, the corners filled. ``lid_axis``/``lid_side`` (+1 hi, -1 lo): the face
    against gravity, left open (no particles) unless None."""
    walls = walled_axes(box, dims)
    if not walls:
        return np.zeros((0, 3))
    axes = []
    for a in range(dims):
        s = _axis_sites(box["lo"][a], box["hi"][a], dx)
        if a in walls:
            k = (np.arange(layers) + 0.5) * dx
            lo_side = box["lo"][a] - k[::-1]
            hi_side = box["hi"][a] + k
            if a == lid_axis and lid_side == 1:
                hi_side = hi_side[:0]
            if a == lid_axis and lid_side == -1:
                lo_side = lo_side[:0]
            s = np.concatenate([lo_side, s, hi_side])
        axes.append(s)
    g = np.meshgrid(*axes, indexing="ij")
    pts = np.stack([x.ravel() for x in g], axis=1)
    out = np.zeros(len(pts), bool)
    for a in walls:
        out |= (pts[:, a] < box["lo"][a]) | (pts[:, a] > box["hi"][a])
    pts = pts[out]
    if dims == 2:
        pts = np.concatenate([pts, np.full((len(pts), 1), mid_z(box))], axis=1)
    return pts


def _lattice_around(box, dims, dx, lo, hi):
    """Box-lattice sites (continued past the box) inside the bounding box [lo, hi]."""
    axes = []
    for a in range(dims):
        o = box["lo"][a]
        i0 = int(math.floor((lo[a] - o) / dx - 0.5)) - 1
        i1 = int(math.ceil((hi[a] - o) / dx - 0.5)) + 1
        axes.append(o + (np.arange(i0, i1 + 1) + 0.5) * dx)
    if dims == 2:
        axes.append(np.array([mid_z(box)]))
    g = np.meshgrid(*axes, indexing="ij")
    return np.stack([x.ravel() for x in g], axis=1)


def _planar(d, dims):
    """Displacements restricted to the simulated plane in 2-D."""
    if dims == 2:
        d = d.copy()
        d[..., 2] = 0.0
    return d


def in_sphere(pts, sphere, dims, shrink=0.0):
    c, r = np.asarray(sphere[:3], float), float(sphere[3])
    d = _planar(pts - c, dims)
    return np.einsum("ij,ij->i", d, d) < (r - shrink) ** 2


def sphere_particles(box, dims, dx, layers, sphere):
    """A solid sphere (a disc in 2-D): the box-lattice sites in its outer shell of ``layers``
    spacings (the inside is never reached by the fluid's kernel)."""
    c, r = np.asarray(sphere[:3], float), float(sphere[3])
    pts = _lattice_around(box, dims, dx, c - r, c + r)
    d = _planar(pts - c, dims)
    rr = np.sqrt(np.einsum("ij,ij->i", d, d))
    return pts[(rr < r) & (rr >= r - layers * dx)]


def _glass_coords(pts, glass, dims, up):
    c = np.asarray(glass[:3], float)
    d = _planar(pts - c, dims)
    s = d @ up
    radial = d - np.outer(s, up)
    rho = np.sqrt(np.einsum("ij,ij->i", radial, radial))
    return s, rho


def in_glass(pts, glass, dims, up, margin=0.0):
    """Inside the solid of a glass: its wall (inner radius r, thickness t, from the base's
    underside -t to the rim at height) or its base; ``margin`` deeper than its surface."""
    _, _, _, r, height, t = (float(x) for x in glass)
    s, rho = _glass_coords(pts, glass, dims, up)
    e = margin
    return (s >= -t + e) & (s < height - e) & (rho < r + t - e) & ((rho >= r + e) | (s < -e))


def glass_particles(box, dims, dx, glass, up):
    """The box-lattice sites inside a glass's wall and base."""
    c = np.asarray(glass[:3], float)
    _, _, _, r, height, t = (float(x) for x in glass)
    reach = max(r + t, height + t)
    pts = _lattice_around(box, dims, dx, c - reach, c + reach)
    return pts[in_glass(pts, glass, dims, up)]


def disc_offsets(direction, radius, dx, dims):
    """The lattice sites of a nozzle's cross-section: a disc (a line in 2-D) of radius
    ``radius`` across ``direction``, spacing ``dx``, centred on the axis."""
    d = np.asarray(direction, float)
    if dims == 2:
        t1 = np.array([-d[1], d[0], 0.0])
        t1 /= np.linalg.norm(t1)
        m = int(math.floor(radius / dx))
        k = np.arange(-m, m + 1)
        return np.outer(k * dx, t1)
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = np.cross(a, d)
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(d, t1)
    m = int(math.floor(radius / dx))
    k = np.arange(-m, m + 1) * dx
    u, v = np.meshgrid(k, k, indexing="ij")
    keep = u ** 2 + v ** 2 <= radius ** 2 * (1 + 1e-9)
    return np.outer(u[keep], t1) + np.outer(v[keep], t2)


def leaked(pts, scene, dims, up):
    """A boolean per fluid particle: in a wall, deeper than half a spacing past the surface of
    the box (a reflecting face that has boundary particles) or of an obstacle's solid, i.e. past
    the centres of the first layer of boundary particles (a splash may press a fluid particle a
    little into the half spacing in front of them, as it would against another fluid particle)."""
    box, sph = scene["box"], scene["sph"]
    e = 0.5 * float(sph["spacing"])
    bad = np.zeros(len(pts), bool)
    lid_axis, lid_side = lid_face(scene, dims)
    for a in walled_axes(box, dims):
        lo_out = pts[:, a] < box["lo"][a] - e
        hi_out = pts[:, a] > box["hi"][a] + e
        if a == lid_axis and lid_side == 1:
            hi_out[:] = False
        if a == lid_axis and lid_side == -1:
            lo_out[:] = False
        bad |= lo_out | hi_out
    for s in (sph["spheres"] if sph["spheres"] is not None else ()):
        bad |= in_sphere(pts, s, dims, shrink=e)
    for g in (sph["glasses"] if sph["glasses"] is not None else ()):
        bad |= in_glass(pts, g, dims, up, margin=e)
    return bad


def lid_face(scene, dims):
    """``(axis, side)`` of the face against gravity that is left open (``[sph] lid = false``),
    or ``(None, None)`` (a lid, or no gravity along an axis)."""
    if scene["sph"]["lid"]:
        return None, None
    g = np.asarray(scene["scene"]["gravity"], float)[:dims]
    if not np.any(g):
        return None, None
    a = int(np.argmax(np.abs(g)))
    if np.count_nonzero(g) != 1:
        return None, None
    return a, (1 if g[a] < 0 else -1)
