"""Reeves (1983) emission: generation shapes, stochastic initial attributes, division children.

Every draw comes from the counter-based generator (:mod:`particlesim.kernels.random`) keyed
on counters that do not depend on the thread or rank that makes it:

* emission: ``ident = emitter << 40 | k`` (``k`` the emission index within the step),
  ``step`` the step number, ``purpose = RV_PR_* `` (``pbase = 0``);
* division: ``ident`` = the parent's id, ``step`` = the child's index ``c`` within its
  parent, ``purpose = pbase + RV_PR_*`` with ``pbase = 64 (1 + rule)``.

Ids do not depend on the rank either (so an MPI run makes the serial particles):

* emission: birth ``k`` of a step gets ``id0 + k``, ``id0`` a global emission counter that
  every rank advances by the step's (deterministic) count; a rank may create any sub-range
  ``k0 .. k0 + m - 1`` of the births (``k0`` argument);
* division: a child's id is its parent's id with the child's index written into the
  parent's first free ``cb``-bit chunk above bit ``RV_ID_EMIT_BITS`` (:func:`reeves_child_shift`):
  ``child = pid + ((c + 1) << shift)``, unique for every (parent, child) without any counter.
  Emission ids stay below ``2**RV_ID_EMIT_BITS``; a child that would not fit in 63 bits
  sets the error flag the host raises on.

Emitter parameters are one row of ``ep`` (real, ``RV_EP_N`` columns) and ``ei`` (int64,
``RV_EI_N`` columns) per emitter; the host packs them (keyframes interpolated) each step.
Attributes a scene does not allocate are passed as 1-element dummies and skipped
(``flags = [has_color, has_alpha, has_size, has_shape]``).
"""
from ...backend.registry import device, kernel

# -- emitter real parameters (columns of ep) -----------------------------------------------
RV_EP_CX = 0          # centre (3)
RV_EP_NX = 3          # shape normal / cone axis (3, unit)
RV_EP_EX = 6          # box extent (3, full side lengths) or line end point (3)
RV_EP_RADIUS = 9
RV_EP_HEIGHT = 10
RV_EP_DX = 11         # emission direction (3, unit)
RV_EP_COSCONE = 14    # cos of the half angle of the direction cone
RV_EP_SPEED = 15      # mean, spread, min, max
RV_EP_LIFE = 19       # mean, spread, min, max
RV_EP_COLOR = 23      # mean (3), spread (3), min, max
RV_EP_ALPHA = 31      # mean, spread, min, max
RV_EP_SIZE = 35       # mean, spread, min, max
RV_EP_INHERIT_V = 39  # fraction of the parent's velocity a child keeps
RV_EP_VEL = 40        # emitter velocity (3), added to every birth's velocity
RV_EP_N = 43

# -- emitter integer parameters (columns of ei) --------------------------------------------
RV_EI_SHAPE = 0       # generation shape, RV_GEN_*
RV_EI_SURFACE = 1     # sphere: 1 surface, 0 volume
RV_EI_USE_NORMAL = 2  # 1: direction cone around the shape normal at the birth point
RV_EI_DIST = 3        # distributions: speed, life, color, alpha, size (RV_DIST_*)
RV_EI_PSHAPE = 8      # particle shape: 0 point, 1 blob, 2 streak
RV_EI_GROUP = 9       # group index the particles get (= emitter index)
RV_EI_INHERIT = 10    # children: inherit colour, alpha, size (3 flags)
RV_EI_N = 13

RV_GEN_POINT = 0
RV_GEN_SPHERE = 1
RV_GEN_BOX = 2
RV_GEN_DISC = 3
RV_GEN_CONE = 4
RV_GEN_LINE = 5

RV_DIST_UNIFORM = 0
RV_DIST_NORMAL = 1

# -- random-stream purposes ---------------------------------------------------------------
RV_PR_POS = 1
RV_PR_DIR = 2
RV_PR_SPEED = 3
RV_PR_LIFE = 4
RV_PR_COLOR = 5
RV_PR_ALPHA = 6
RV_PR_SIZE = 7
RV_PR_NCHILD = 8
RV_PR_COUNT = 9       # per-step emitted count (host draw, same generator)
RV_PR_USER = 16       # + user attribute index
RV_PURPOSE_STRIDE = 64

# -- ids ----------------------------------------------------------------------------------
RV_ID_EMIT_BITS = 32  # emission ids are 0 .. 2**32 - 1 (with division rules); children above
RV_ID_BITS = 63


@device
def reeves_draw(dist, mean, spread, lo, hi, seed, ident, purpose, step, lane):
    """mean + spread * (2u - 1) (uniform) or mean + spread * z (normal), clipped to [lo, hi]."""
    if dist == RV_DIST_NORMAL:
        v = mean + spread * rand_normal(seed, ident, purpose, step, lane)  # noqa: F821
    else:
        v = mean + spread * (real(2.0) * rand_uniform(seed, ident, purpose, step, lane) - real(1.0))  # noqa: F821
    if v < lo:
        v = lo
    if v > hi:
        v = hi
    return v


@device
def reeves_basis(nx, ny, nz):
    """Two unit vectors perpendicular to the unit vector n (and to each other)."""
    ax = real(0.0)  # noqa: F821
    ay = real(0.0)  # noqa: F821
    az = real(0.0)  # noqa: F821
    if math.fabs(nx) < real(0.9):  # noqa: F821
        ax = real(1.0)  # noqa: F821
    else:
        ay = real(1.0)  # noqa: F821
    # t1 = normalise(a x n), t2 = n x t1
    t1x = ay * nz - az * ny
    t1y = az * nx - ax * nz
    t1z = ax * ny - ay * nx
    inv = real(1.0) / math.sqrt(t1x * t1x + t1y * t1y + t1z * t1z)  # noqa: F821
    t1x *= inv
    t1y *= inv
    t1z *= inv
    t2x = ny * t1z - nz * t1y
    t2y = nz * t1x - nx * t1z
    t2z = nx * t1y - ny * t1x
    return t1x, t1y, t1z, t2x, t2y, t2z


@device
def reeves_sample_shape(ep, e, ei, seed, ident, purpose, step):
    """Offset (from the emitter centre) of a birth point and the shape normal there."""
    kind = ei[e, RV_EI_SHAPE]
    nx = ep[e, RV_EP_NX]
    ny = ep[e, RV_EP_NX + 1]
    nz = ep[e, RV_EP_NX + 2]
    ox = real(0.0)  # noqa: F821
    oy = real(0.0)  # noqa: F821
    oz = real(0.0)  # noqa: F821
    u0 = rand_uniform(seed, ident, purpose, step, 0)  # noqa: F821
    u1 = rand_uniform(seed, ident, purpose, step, 1)  # noqa: F821
    u2 = rand_uniform(seed, ident, purpose, step, 2)  # noqa: F821
    r = ep[e, RV_EP_RADIUS]
    two_pi = real(6.283185307179586)  # noqa: F821
    if kind == RV_GEN_SPHERE:
        cz = real(2.0) * u0 - real(1.0)  # noqa: F821
        sz = math.sqrt(max(real(0.0), real(1.0) - cz * cz))  # noqa: F821
        ph = two_pi * u1
        dx = sz * math.cos(ph)  # noqa: F821
        dy = sz * math.sin(ph)  # noqa: F821
        rr = r
        if ei[e, RV_EI_SURFACE] == 0:
            rr = r * math.pow(u2, real(1.0) / real(3.0))  # noqa: F821
        ox = rr * dx
        oy = rr * dy
        oz = rr * cz
        nx, ny, nz = dx, dy, cz
    elif kind == RV_GEN_BOX:
        ox = (u0 - real(0.5)) * ep[e, RV_EP_EX]  # noqa: F821
        oy = (u1 - real(0.5)) * ep[e, RV_EP_EX + 1]  # noqa: F821
        oz = (u2 - real(0.5)) * ep[e, RV_EP_EX + 2]  # noqa: F821
    elif kind == RV_GEN_DISC:
        t1x, t1y, t1z, t2x, t2y, t2z = reeves_basis(nx, ny, nz)  # noqa: F821
        rr = r * math.sqrt(u0)  # noqa: F821
        ph = two_pi * u1
        c = rr * math.cos(ph)  # noqa: F821
        s = rr * math.sin(ph)  # noqa: F821
        ox = c * t1x + s * t2x
        oy = c * t1y + s * t2y
        oz = c * t1z + s * t2z
    elif kind == RV_GEN_CONE:
        # solid cone, apex at the centre, axis n, height h, base radius r; the normal at a
        # point is the unit vector from the apex through it (a nozzle's spray)
        t1x, t1y, t1z, t2x, t2y, t2z = reeves_basis(nx, ny, nz)  # noqa: F821
        t = math.pow(u0, real(1.0) / real(3.0))  # noqa: F821
        h = ep[e, RV_EP_HEIGHT] * t
        rr = r * t * math.sqrt(u1)  # noqa: F821
        ph = two_pi * u2
        c = rr * math.cos(ph)  # noqa: F821
        s = rr * math.sin(ph)  # noqa: F821
        ox = h * nx + c * t1x + s * t2x
        oy = h * ny + c * t1y + s * t2y
        oz = h * nz + c * t1z + s * t2z
        ln = math.sqrt(ox * ox + oy * oy + oz * oz)  # noqa: F821
        if ln > real(0.0):  # noqa: F821
            nx = ox / ln
            ny = oy / ln
            nz = oz / ln
    elif kind == RV_GEN_LINE:
        ox = u0 * (ep[e, RV_EP_EX] - ep[e, RV_EP_CX])
        oy = u0 * (ep[e, RV_EP_EX + 1] - ep[e, RV_EP_CX + 1])
        oz = u0 * (ep[e, RV_EP_EX + 2] - ep[e, RV_EP_CX + 2])
    return ox, oy, oz, nx, ny, nz


@device
def reeves_direction(cosmax, ax, ay, az, seed, ident, purpose, step):
    """Unit vector uniform on the spherical cap of half angle acos(cosmax) around unit a."""
    u0 = rand_uniform(seed, ident, purpose, step, 0)  # noqa: F821
    u1 = rand_uniform(seed, ident, purpose, step, 1)  # noqa: F821
    ct = real(1.0) - u0 * (real(1.0) - cosmax)  # noqa: F821
    st = math.sqrt(max(real(0.0), real(1.0) - ct * ct))  # noqa: F821
    ph = real(6.283185307179586) * u1  # noqa: F821
    t1x, t1y, t1z, t2x, t2y, t2z = reeves_basis(ax, ay, az)  # noqa: F821
    c = st * math.cos(ph)  # noqa: F821
    s = st * math.sin(ph)  # noqa: F821
    return (ct * ax + c * t1x + s * t2x, ct * ay + c * t1y + s * t2y, ct * az + c * t1z + s * t2z)


@device
def reeves_init(slot, seed, ident, kstep, pbase, cx, cy, cz, bvx, bvy, bvz, mr, mg, mb, ma, ms,
                ep, e, ei, pos, vel, life, age, grp, color, alpha, size, shape, flags):
    """Initialise particle ``slot`` from emitter ``e``: birth point around (cx, cy, cz),
    velocity = (bvx, bvy, bvz) + speed * direction, attribute means (mr, mg, mb), ma, ms."""
    ox, oy, oz, nx, ny, nz = reeves_sample_shape(ep, e, ei, seed, ident, pbase + RV_PR_POS, kstep)  # noqa: F821
    pos[0, slot] = cx + ox
    pos[1, slot] = cy + oy
    pos[2, slot] = cz + oz
    if ei[e, RV_EI_USE_NORMAL] != 0:
        ax, ay, az = nx, ny, nz
    else:
        ax = ep[e, RV_EP_DX]
        ay = ep[e, RV_EP_DX + 1]
        az = ep[e, RV_EP_DX + 2]
    dx, dy, dz = reeves_direction(ep[e, RV_EP_COSCONE], ax, ay, az, seed, ident,  # noqa: F821
                                  pbase + RV_PR_DIR, kstep)
    sp = reeves_draw(ei[e, RV_EI_DIST], ep[e, RV_EP_SPEED], ep[e, RV_EP_SPEED + 1],  # noqa: F821
                     ep[e, RV_EP_SPEED + 2], ep[e, RV_EP_SPEED + 3], seed, ident, pbase + RV_PR_SPEED, kstep, 0)
    vel[0, slot] = bvx + sp * dx
    vel[1, slot] = bvy + sp * dy
    vel[2, slot] = bvz + sp * dz
    life[slot] = reeves_draw(ei[e, RV_EI_DIST + 1], ep[e, RV_EP_LIFE], ep[e, RV_EP_LIFE + 1],  # noqa: F821
                             ep[e, RV_EP_LIFE + 2], ep[e, RV_EP_LIFE + 3], seed, ident, pbase + RV_PR_LIFE,
                             kstep, 0)
    age[slot] = real(0.0)  # noqa: F821
    grp[slot] = ei[e, RV_EI_GROUP]
    if flags[0] != 0:
        lo = ep[e, RV_EP_COLOR + 6]
        hi = ep[e, RV_EP_COLOR + 7]
        d = ei[e, RV_EI_DIST + 2]
        pc = pbase + RV_PR_COLOR
        color[0, slot] = reeves_draw(d, mr, ep[e, RV_EP_COLOR + 3], lo, hi, seed, ident, pc, kstep, 0)  # noqa: F821
        color[1, slot] = reeves_draw(d, mg, ep[e, RV_EP_COLOR + 4], lo, hi, seed, ident, pc, kstep, 1)  # noqa: F821
        color[2, slot] = reeves_draw(d, mb, ep[e, RV_EP_COLOR + 5], lo, hi, seed, ident, pc, kstep, 2)  # noqa: F821
    if flags[1] != 0:
        alpha[slot] = reeves_draw(ei[e, RV_EI_DIST + 3], ma, ep[e, RV_EP_ALPHA + 1],  # noqa: F821
                                  ep[e, RV_EP_ALPHA + 2], ep[e, RV_EP_ALPHA + 3], seed, ident,
                                  pbase + RV_PR_ALPHA, kstep, 0)
    if flags[2] != 0:
        size[slot] = reeves_draw(ei[e, RV_EI_DIST + 4], ms, ep[e, RV_EP_SIZE + 1],  # noqa: F821
                                 ep[e, RV_EP_SIZE + 2], ep[e, RV_EP_SIZE + 3], seed, ident,
                                 pbase + RV_PR_SIZE, kstep, 0)
    if flags[3] != 0:
        shape[slot] = ei[e, RV_EI_PSHAPE]


@kernel
def k_reeves_emit(i, count, n0, k0, id0, seed, step, e, pbase, ep, ei, pos, vel, ids, life, age, grp, color,
                  alpha, size, shape, flags, keep):
    """Birth ``k = k0 + i`` of emitter ``e`` this step goes to slot ``count[0] + n0 + i`` with id
    ``id0 + k`` (``count``: the live count on the device, so the host need not know it).

    A run on one rank launches all births (``k0 = 0``); under MPI a rank launches its share
    ``k0 .. k0 + m - 1``: the birth, its id and its random numbers depend on ``k`` only.
    (``pbase`` is 0; it is an argument because literal arguments to the inlined helper
    trip numba's parfor array analysis.)"""
    slot = count[0] + n0 + i
    k = k0 + i
    ident = (e << 40) + k
    reeves_init(slot, seed, ident, step, pbase,  # noqa: F821
                ep[e, RV_EP_CX], ep[e, RV_EP_CX + 1], ep[e, RV_EP_CX + 2],
                ep[e, RV_EP_VEL], ep[e, RV_EP_VEL + 1], ep[e, RV_EP_VEL + 2],
                ep[e, RV_EP_COLOR], ep[e, RV_EP_COLOR + 1], ep[e, RV_EP_COLOR + 2],
                ep[e, RV_EP_ALPHA], ep[e, RV_EP_SIZE],
                ep, e, ei, pos, vel, life, age, grp, color, alpha, size, shape, flags)
    ids[slot] = id0 + k
    keep[slot] = 1


@device
def reeves_child_shift(pid, cb):
    """Bit position of parent ``pid``'s first free ``cb``-bit child chunk (above the emission bits)."""
    mask = (1 << cb) - 1
    sh = RV_ID_EMIT_BITS
    while sh < RV_ID_BITS and ((pid >> sh) & mask) != 0:
        sh += cb
    return sh


@kernel
def k_reeves_child_count(i, count, seed, div, ids, dv, cnt, cb, once, divided, err):
    """cnt[i] = number of children parent i spawns this step (0 unless div[i] names a rule;
    0 past the live count ``count[0]``: the launch may be sized by a bound of it).

    ``dv[r] = [count_mean, count_variance]``: N = floor(mean + variance (2u - 1) + u'),
    Reeves' rule with stochastic rounding, so E[N] = mean. With ``once`` (rules whose event
    can recur), a particle divides at most once (``divided[i]`` records it). ``err[0]`` is
    set when a child's id would not fit (index >= 2**cb or no free chunk in 63 bits).
    """
    r = div[i] - 1 if i < count[0] else -1
    c = 0
    if r >= 0 and once != 0:
        if divided[i] != 0:
            r = -1
        else:
            divided[i] = 1
    if r >= 0:
        pid = ids[i]
        pb = RV_PURPOSE_STRIDE * (1 + r) + RV_PR_NCHILD
        u0 = rand_uniform(seed, pid, pb, 0, 0)  # noqa: F821
        u1 = rand_uniform(seed, pid, pb, 0, 1)  # noqa: F821
        x = dv[r, 0] + dv[r, 1] * (real(2.0) * u0 - real(1.0)) + u1  # noqa: F821
        if x > real(0.0):  # noqa: F821
            c = int(math.floor(x))  # noqa: F821
        if c > 0:
            sh = reeves_child_shift(pid, cb)  # noqa: F821
            if c >= (1 << cb) or sh + cb > RV_ID_BITS:
                atomic_max(err, 0, 1)  # noqa: F821
                c = 0
    cnt[i] = c


@kernel
def k_reeves_children(i, n0, cb, seed, div, cnt, off, dvi, ep, ei, pos, vel, ids, life, age, grp, color,
                      alpha, size, shape, flags, keep):
    """Parent i writes its cnt[i] children to slots n0 + off[i] + c, ids
    ``pid + ((c + 1) << reeves_child_shift(pid, cb))`` (derived from the parent, not from a counter).

    The child emitter ``e = dvi[rule]`` supplies the shape (centred on the parent), speed,
    direction cone, lifetime and spreads; velocity adds ``inherit_velocity`` times the parent's,
    and colour/alpha/size are drawn around the parent's value when the emitter inherits them.
    """
    m = cnt[i]
    if m <= 0:
        return
    r = div[i] - 1
    e = dvi[r]
    pb = RV_PURPOSE_STRIDE * (1 + r)
    f = ep[e, RV_EP_INHERIT_V]
    mr = ep[e, RV_EP_COLOR]
    mg = ep[e, RV_EP_COLOR + 1]
    mb = ep[e, RV_EP_COLOR + 2]
    ma = ep[e, RV_EP_ALPHA]
    ms = ep[e, RV_EP_SIZE]
    if flags[0] != 0 and ei[e, RV_EI_INHERIT] != 0:
        mr = color[0, i]
        mg = color[1, i]
        mb = color[2, i]
    if flags[1] != 0 and ei[e, RV_EI_INHERIT + 1] != 0:
        ma = alpha[i]
    if flags[2] != 0 and ei[e, RV_EI_INHERIT + 2] != 0:
        ms = size[i]
    cx = pos[0, i] + ep[e, RV_EP_CX]
    cy = pos[1, i] + ep[e, RV_EP_CX + 1]
    cz = pos[2, i] + ep[e, RV_EP_CX + 2]
    bvx = f * vel[0, i] + ep[e, RV_EP_VEL]
    bvy = f * vel[1, i] + ep[e, RV_EP_VEL + 1]
    bvz = f * vel[2, i] + ep[e, RV_EP_VEL + 2]
    pid = ids[i]
    sh = reeves_child_shift(pid, cb)  # noqa: F821
    o = n0 + off[i]
    for c in range(m):
        slot = o + c
        reeves_init(slot, seed, pid, c, pb, cx, cy, cz, bvx, bvy, bvz, mr, mg, mb, ma, ms,  # noqa: F821
                    ep, e, ei, pos, vel, life, age, grp, color, alpha, size, shape, flags)
        ids[slot] = pid + ((c + 1) << sh)
        keep[slot] = 1


@kernel
def k_reeves_user_emit(i, count, n0, k0, seed, step, e, pbase, u, up, ud, arr):
    """User attribute ``u`` of birth k0 + i of emitter e (slot count[0] + n0 + i): up[e, u] = [mean,
    spread, min, max]."""
    ident = (e << 40) + k0 + i
    arr[count[0] + n0 + i] = reeves_draw(ud[e, u], up[e, u, 0], up[e, u, 1], up[e, u, 2], up[e, u, 3],  # noqa: F821
                              seed, ident, pbase + RV_PR_USER + u, step, 0)


@kernel
def k_reeves_user_children(i, n0, seed, div, cnt, off, dvi, ids, u, up, ud, uinherit, arr):
    """User attribute ``u`` of parent i's children (drawn around the parent's value when inherited)."""
    m = cnt[i]
    if m <= 0:
        return
    r = div[i] - 1
    e = dvi[r]
    pb = RV_PURPOSE_STRIDE * (1 + r) + RV_PR_USER + u
    mean = up[e, u, 0]
    if uinherit[e] != 0:
        mean = arr[i]
    pid = ids[i]
    o = n0 + off[i]
    for c in range(m):
        arr[o + c] = reeves_draw(ud[e, u], mean, up[e, u, 1], up[e, u, 2], up[e, u, 3],  # noqa: F821
                                 seed, pid, pb, c, 0)
