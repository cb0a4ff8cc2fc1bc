"""Rendering: additive splatting of particles into a floating-point image, and tone mapping.

One thread per particle projects it with the camera, then adds its footprint into a
flattened ``(height * width * 3,)`` float32 image with ``atomic_add``. Particles that
land on the same pixel add, so nothing is sorted; because float atomics add in thread
order, the low bits of a pixel depend on the schedule (sums are equal to a tolerance,
not bitwise, between runs, thread counts and backends).

Every footprint is normalised over its pixels, so a particle always deposits exactly
``colour * alpha * gain`` (per channel) into the image, less what falls outside it.

Camera ``cam`` (real array, see :class:`particlesim.render.Camera`)::

    [kind, eye(3), right(3), up(3), forward(3), scale, width, height, near, far]

``kind`` 0 is orthographic (``scale`` = pixels per length unit), 1 perspective
(``scale`` = focal length in pixels); pixel ``(px, py)`` covers ``[px, px+1) x [py, py+1)``
with ``py`` growing downwards.

Render parameters ``rp`` (real array)::

    [footprint, shutter, gain, blur_all, max_radius_px, glyph_min_px, skip_points]

Per-particle attributes come as arrays whose last axis is either the particle count or 1
(one value for all): ``pos, vel, heading`` ``(3, n)``, ``color`` ``(3, n)``, ``alpha, size``
``(n,)`` real, ``shape`` ``(n,)`` int (0 point, 1 blob, 2 streak, 3 oriented glyph).
"""
from ..backend.registry import device, kernel, outlined

RENDER_SHAPE_POINT = 0
RENDER_SHAPE_BLOB = 1
RENDER_SHAPE_STREAK = 2
RENDER_SHAPE_GLYPH = 3
RENDER_FOOT_GAUSSIAN = 0
RENDER_FOOT_DISC = 1
RENDER_FOOT_SPHERE = 2
#: most samples along one motion-blur streak
RENDER_MAX_SAMPLES = 4096
#: screen coordinates beyond this many pixels outside the image are not drawn
RENDER_GUARD_PX = 100000


@device
def render_project(x, y, z, cam):
    """Screen position ``(sx, sy)``, camera depth and pixels per length unit at that depth.

    The scale is negative when the point is not between the near and far planes (or NaN).
    """
    dx = x - cam[1]
    dy = y - cam[2]
    dz = z - cam[3]
    xc = dx * cam[4] + dy * cam[5] + dz * cam[6]
    yc = dx * cam[7] + dy * cam[8] + dz * cam[9]
    zc = dx * cam[10] + dy * cam[11] + dz * cam[12]
    s = real(-1.0)  # noqa: F821
    if zc >= cam[16] and zc <= cam[17]:
        if cam[0] > real(0.5):  # noqa: F821
            s = cam[13] / zc
        else:
            s = cam[13]
    sx = real(0.5) * cam[14] + s * xc  # noqa: F821
    sy = real(0.5) * cam[15] - s * yc  # noqa: F821
    return sx, sy, zc, s


@device
def render_on_screen(sx, sy, w, h):
    """False for NaN and for coordinates far outside the image (safe to convert to int)."""
    g = real(RENDER_GUARD_PX)  # noqa: F821
    return sx > -g and sx < w + g and sy > -g and sy < h + g


@device
def render_deposit(img, off, excl, w, h, px, py, r, g, b):
    """Add (r, g, b) to pixel (px, py) of the image at ``img[off:]`` (nothing off the image).

    ``excl``: this image copy belongs to the calling thread alone (privatised
    accumulation), so plain adds are safe; otherwise atomic adds.
    """
    if px >= 0 and px < w and py >= 0 and py < h:
        j = off + (py * w + px) * 3
        if excl:
            img[j] += r
            img[j + 1] += g
            img[j + 2] += b
        else:
            atomic_add(img, j, r)  # noqa: F821
            atomic_add(img, j + 1, g)  # noqa: F821
            atomic_add(img, j + 2, b)  # noqa: F821


@device
def render_weight(d2, rad, foot):
    """Unnormalised footprint weight at squared pixel distance ``d2`` from the centre.

    Gaussian: sigma = rad / 2, cut at 3 sigma; disc: 1 inside ``rad``; sphere: the chord
    length through a ball of radius ``rad``, sqrt(1 - d^2/rad^2) (an emissive translucent ball).
    """
    r2 = rad * rad
    if foot == RENDER_FOOT_GAUSSIAN:
        if d2 <= real(2.25) * r2:  # noqa: F821
            return math.exp(real(-2.0) * d2 / r2)  # noqa: F821
        return real(0.0)  # noqa: F821
    if d2 < r2:
        if foot == RENDER_FOOT_DISC:
            return real(1.0)  # noqa: F821
        return math.sqrt(real(1.0) - d2 / r2)  # noqa: F821
    return real(0.0)  # noqa: F821


@outlined
@device
def render_blob(img, off, excl, w, h, sx, sy, rad, foot, r, g, b):
    """A round footprint of radius ``rad`` pixels, normalised to deposit (r, g, b) in total.

    Returns False (drawing nothing) when the footprint covers no pixel centre: the caller
    then draws a point, so small blobs conserve intensity too.
    """
    if rad < real(0.5):  # noqa: F821
        return False
    ext = rad
    if foot == RENDER_FOOT_GAUSSIAN:
        ext = real(1.5) * rad  # noqa: F821
    x0 = int(math.floor(sx - ext))  # noqa: F821
    x1 = int(math.floor(sx + ext))  # noqa: F821
    y0 = int(math.floor(sy - ext))  # noqa: F821
    y1 = int(math.floor(sy + ext))  # noqa: F821
    if x1 < 0 or x0 >= w or y1 < 0 or y0 >= h:
        return True  # entirely outside the image
    tot = real(0.0)  # noqa: F821
    for py in range(y0, y1 + 1):
        dy = real(py) + real(0.5) - sy  # noqa: F821
        for px in range(x0, x1 + 1):
            dx = real(px) + real(0.5) - sx  # noqa: F821
            tot += render_weight(dx * dx + dy * dy, rad, foot)  # noqa: F821
    if not tot > real(0.0):  # noqa: F821
        return False
    inv = real(1.0) / tot  # noqa: F821
    for py in range(max(y0, 0), min(y1, h - 1) + 1):
        dy = real(py) + real(0.5) - sy  # noqa: F821
        for px in range(max(x0, 0), min(x1, w - 1) + 1):
            dx = real(px) + real(0.5) - sx  # noqa: F821
            wt = render_weight(dx * dx + dy * dy, rad, foot) * inv  # noqa: F821
            if wt > real(0.0):  # noqa: F821
                render_deposit(img, off, excl, w, h, px, py, r * wt, g * wt, b * wt)  # noqa: F821
    return True


@device
def render_edge(ax, ay, bx, by, px, py):
    return (bx - ax) * (py - ay) - (by - ay) * (px - ax)


@device
def render_in_triangle(ax, ay, bx, by, cx, cy, px, py):
    e0 = render_edge(ax, ay, bx, by, px, py)  # noqa: F821
    e1 = render_edge(bx, by, cx, cy, px, py)  # noqa: F821
    e2 = render_edge(cx, cy, ax, ay, px, py)  # noqa: F821
    z = real(0.0)  # noqa: F821
    return (e0 >= z and e1 >= z and e2 >= z) or (e0 <= z and e1 <= z and e2 <= z)


@outlined
@device
def render_glyph(img, off, excl, w, h, sx, sy, ux, uy, half, r, g, b):
    """A filled triangle pointing along the unit screen direction (ux, uy), ``half`` pixels
    from centre to tip; every covered pixel gets the same share of (r, g, b).
    Returns False (drawing nothing) when it covers no pixel centre."""
    nx = -uy
    ny = ux
    ax = sx + ux * half
    ay = sy + uy * half
    bx = sx - ux * half * real(0.6) + nx * half * real(0.5)  # noqa: F821
    by = sy - uy * half * real(0.6) + ny * half * real(0.5)  # noqa: F821
    cx = sx - ux * half * real(0.6) - nx * half * real(0.5)  # noqa: F821
    cy = sy - uy * half * real(0.6) - ny * half * real(0.5)  # noqa: F821
    x0 = int(math.floor(min(ax, min(bx, cx))))  # noqa: F821
    x1 = int(math.floor(max(ax, max(bx, cx))))  # noqa: F821
    y0 = int(math.floor(min(ay, min(by, cy))))  # noqa: F821
    y1 = int(math.floor(max(ay, max(by, cy))))  # noqa: F821
    if x1 < 0 or x0 >= w or y1 < 0 or y0 >= h:
        return True  # entirely outside the image
    cnt = 0
    for py in range(y0, y1 + 1):
        qy = real(py) + real(0.5)  # noqa: F821
        for px in range(x0, x1 + 1):
            if render_in_triangle(ax, ay, bx, by, cx, cy, real(px) + real(0.5), qy):  # noqa: F821
                cnt += 1
    if cnt == 0:
        return False
    inv = real(1.0) / real(cnt)  # noqa: F821
    for py in range(max(y0, 0), min(y1, h - 1) + 1):
        qy = real(py) + real(0.5)  # noqa: F821
        for px in range(max(x0, 0), min(x1, w - 1) + 1):
            if render_in_triangle(ax, ay, bx, by, cx, cy, real(px) + real(0.5), qy):  # noqa: F821
                render_deposit(img, off, excl, w, h, px, py, r * inv, g * inv, b * inv)  # noqa: F821
    return True


@device
def render_footprint(img, off, excl, w, h, sx, sy, rad, shp, ux, uy, glyph, rp, r, g, b):
    """Draw one sample: a point, a glyph or a blob (falling back to a point)."""
    if not render_on_screen(sx, sy, w, h):  # noqa: F821
        return
    drawn = False
    if shp != RENDER_SHAPE_POINT:
        if glyph:
            drawn = render_glyph(img, off, excl, w, h, sx, sy, ux, uy, max(rad, rp[5]), r, g, b)  # noqa: F821
        else:
            drawn = render_blob(img, off, excl, w, h, sx, sy, min(rad, rp[4]), int(rp[0]), r, g, b)  # noqa: F821
    if not drawn:
        render_deposit(img, off, excl, w, h, int(math.floor(sx)), int(math.floor(sy)), r, g, b)  # noqa: F821


@device
def render_colour(i, color, alpha, rp):
    """Particle ``i``'s total intensity per channel: colour * alpha * gain."""
    ci = i if color.shape[1] > 1 else i - i
    ai = i if alpha.shape[0] > 1 else i - i
    a = alpha[ai] * rp[2]
    return color[0, ci] * a, color[1, ci] * a, color[2, ci] * a


@device
def render_splat_one(i, pos, vel, color, alpha, size, shape, heading, cam, rp, w, h, img, off, excl):
    """Add particle ``i`` to the image at ``img[off:]`` (see the module docstring).

    With ``rp[6]`` set, plain points (no streak) are skipped: k_render_point_pixels and
    k_render_point_scatter draw those.
    """
    shp = shape[i if shape.shape[0] > 1 else i - i]
    blur = rp[1] > real(0.0) and (shp == RENDER_SHAPE_STREAK or rp[3] > real(0.5))  # noqa: F821
    if shp == RENDER_SHAPE_POINT and not blur and rp[6] > real(0.5):  # noqa: F821
        return
    sx, sy, zc, s = render_project(pos[0, i], pos[1, i], pos[2, i], cam)  # noqa: F821
    if not s > real(0.0):  # noqa: F821
        return
    r, g, b = render_colour(i, color, alpha, rp)  # noqa: F821
    if shp == RENDER_SHAPE_POINT and not blur:
        # the fast path: one pixel
        if render_on_screen(sx, sy, w, h):  # noqa: F821
            render_deposit(img, off, excl, w, h, int(math.floor(sx)), int(math.floor(sy)), r, g, b)  # noqa: F821
        return
    rad = size[i if size.shape[0] > 1 else i - i] * s
    if not (rad > real(0.0) and rad < real(RENDER_GUARD_PX)):  # noqa: F821  (also NaN)
        rad = real(0.0)  # noqa: F821
    # screen direction of the heading, for glyphs
    glyph = False
    ux = real(1.0)  # noqa: F821
    uy = real(0.0)  # noqa: F821
    if shp == RENDER_SHAPE_GLYPH:
        hi = i if heading.shape[1] > 1 else i - i
        hx = heading[0, hi]
        hy = heading[1, hi]
        hz = heading[2, hi]
        hn = math.sqrt(hx * hx + hy * hy + hz * hz)  # noqa: F821
        if hn > real(0.0):  # noqa: F821
            # a step along the heading, small against the distance to the camera
            eps = (real(1e-3) * abs(zc) + real(1e-6)) / hn  # noqa: F821
            tx, ty, tz, ts = render_project(pos[0, i] + hx * eps, pos[1, i] + hy * eps,  # noqa: F821
                                            pos[2, i] + hz * eps, cam)
            ddx = tx - sx
            ddy = ty - sy
            dl = math.sqrt(ddx * ddx + ddy * ddy)  # noqa: F821
            if ts > real(0.0) and dl > real(1e-4) * (ts * eps * hn):  # noqa: F821
                glyph = True
                ux = ddx / dl
                uy = ddy / dl
        if not glyph:
            shp = RENDER_SHAPE_BLOB
    # motion blur: a streak of samples over [t - shutter/2, t + shutter/2]
    ns = 1
    ax = sx
    ay = sy
    ex = real(0.0)  # noqa: F821
    ey = real(0.0)  # noqa: F821
    if blur:
        vi = i if vel.shape[1] > 1 else i - i
        hs = real(0.5) * rp[1]  # noqa: F821
        vx = vel[0, vi] * hs
        vy = vel[1, vi] * hs
        vz = vel[2, vi] * hs
        px0, py0, z0, s0 = render_project(pos[0, i] - vx, pos[1, i] - vy, pos[2, i] - vz, cam)  # noqa: F821
        px1, py1, z1, s1 = render_project(pos[0, i] + vx, pos[1, i] + vy, pos[2, i] + vz, cam)  # noqa: F821
        if s0 > real(0.0) and s1 > real(0.0) and render_on_screen(px0, py0, w, h) \
                and render_on_screen(px1, py1, w, h):  # noqa: F821
            dx = px1 - px0
            dy = py1 - py0
            length = math.sqrt(dx * dx + dy * dy)  # noqa: F821
            spacing = real(1.0)  # noqa: F821
            if shp != RENDER_SHAPE_POINT and not glyph:
                spacing = max(real(1.0), real(0.5) * min(rad, rp[4]))  # noqa: F821
            ns = min(int(math.ceil(length / spacing)) + 1, RENDER_MAX_SAMPLES)  # noqa: F821
            if ns > 1:
                ax = px0
                ay = py0
                ex = dx / real(ns - 1)  # noqa: F821
                ey = dy / real(ns - 1)  # noqa: F821
                inv = real(1.0) / real(ns)  # noqa: F821
                r = r * inv
                g = g * inv
                b = b * inv
    for k in range(ns):
        render_footprint(img, off, excl, w, h, ax + ex * real(k), ay + ey * real(k), rad, shp, ux, uy,  # noqa: F821
                         glyph, rp, r, g, b)


@kernel
def k_render_splat(i, pos, vel, color, alpha, size, shape, heading, cam, rp, w, h, img):
    """Add particle ``i`` to ``img`` with atomic adds (any number of threads share the image)."""
    render_splat_one(i, pos, vel, color, alpha, size, shape, heading, cam, rp, w, h, img, 0, False)  # noqa: F821


@kernel
def k_render_splat_private(i, chunk, n, pos, vel, color, alpha, size, shape, heading, cam, rp, w, h, copies):
    """Privatised accumulation: element ``i`` draws particles ``[i*chunk, (i+1)*chunk)`` into its
    own image copy ``copies[i*w*h*3 : (i+1)*w*h*3]`` with plain adds (no atomics, no races, a
    fixed summation order); :func:`k_render_sum_copies` then adds the copies up. For a few
    elements (one per CPU thread); on a GPU the atomic :func:`k_render_splat` is the one to use.
    """
    c = int(i)  # the CPU launcher's index may be unsigned
    off = c * w * h * 3
    e = min(n, (c + 1) * chunk)
    for k in range(c * chunk, e):
        render_splat_one(k, pos, vel, color, alpha, size, shape, heading, cam, rp, w, h, copies, off, True)  # noqa: F821


@kernel
def k_render_point_pixels(i, pos, vel, color, alpha, shape, cam, rp, w, h, pix, val):
    """Points, pass 1 (privatised accumulation): pix[i] = image offset of plain point i's pixel
    (-1 if particle i is no plain point or misses the image), val[:, i] = its colour.

    Splitting projection from the scatter leaves a scatter loop so short that the CPU keeps
    many of its cache misses in flight at once.
    """
    pix[i] = -1
    shp = shape[i if shape.shape[0] > 1 else i - i]
    blur = rp[1] > real(0.0) and (shp == RENDER_SHAPE_STREAK or rp[3] > real(0.5))  # noqa: F821
    if shp != RENDER_SHAPE_POINT or blur:
        return
    sx, sy, zc, s = render_project(pos[0, i], pos[1, i], pos[2, i], cam)  # noqa: F821
    if not (s > real(0.0) and render_on_screen(sx, sy, w, h)):  # noqa: F821
        return
    px = int(math.floor(sx))  # noqa: F821
    py = int(math.floor(sy))  # noqa: F821
    if px >= 0 and px < w and py >= 0 and py < h:
        r, g, b = render_colour(i, color, alpha, rp)  # noqa: F821
        pix[i] = (py * w + px) * 3
        val[0, i] = r
        val[1, i] = g
        val[2, i] = b


@kernel
def k_render_point_scatter(i, chunk, n, pix, val, m, copies):
    """Points, pass 2: element ``i`` adds the points ``[i*chunk, (i+1)*chunk)`` into its own
    image copy ``copies[i*m : (i+1)*m]`` with plain adds."""
    c = int(i)  # the CPU launcher's index may be unsigned
    off = c * m
    e = min(n, (c + 1) * chunk)
    for k in range(c * chunk, e):
        j = pix[k]
        if j >= 0:
            copies[off + j] += val[0, k]
            copies[off + j + 1] += val[1, k]
            copies[off + j + 2] += val[2, k]


@kernel
def k_render_sum_copies(i, copies, ncopies, m, img):
    """img[i] += sum over the ``ncopies`` image copies (each ``m`` long) of element i, in copy
    order; the copies are zeroed on the way, ready for the next frame."""
    s = real(0.0)  # noqa: F821
    for c in range(ncopies):
        s += copies[c * m + i]
        copies[c * m + i] = real(0.0)  # noqa: F821
    img[i] += s


@kernel
def k_render_clear(i, img):
    img[i] = real(0.0)  # noqa: F821


@kernel
def k_render_tonemap(i, img, tp, out):
    """out[i] = 8-bit sRGB of exposure-scaled image value ``img[i]``.

    ``tp`` = [operator, exposure]: operator 0 is ``1 - exp(-exposure x)``, 1 is Reinhard
    ``y / (1 + y)`` with ``y = exposure x``; then the sRGB transfer curve.
    """
    y = img[i] * tp[1]
    if not y > real(0.0):  # noqa: F821  (also NaN)
        out[i] = 0
        return
    if tp[0] > real(0.5):  # noqa: F821
        m = y / (real(1.0) + y)  # noqa: F821
    else:
        m = real(1.0) - math.exp(-y)  # noqa: F821
    if m > real(1.0):  # noqa: F821
        m = real(1.0)  # noqa: F821
    if m <= real(0.0031308):  # noqa: F821
        m = real(12.92) * m  # noqa: F821
    else:
        m = real(1.055) * math.pow(m, real(1.0) / real(2.4)) - real(0.055)  # noqa: F821
    q = int(m * real(255.0) + real(0.5))  # noqa: F821
    if q > 255:
        q = 255
    out[i] = q
