"""Reeves (1983) life cycle: forces, attribute changes over age, death tests, division flags.

One pass per particle (:func:`k_reeves_step`) integrates the motion (symplectic Euler),
ages the particle, changes its colour, transparency and size, and writes

* ``keep[i]``: 1 if it lives on, 0 if it died this step (compaction removes it);
* ``div[i]``: 1 + the division rule it triggers this step, or 0.

Parameters are small arrays the host packs once:

* forces ``fi[f]`` (kind ``RV_F_*``) and ``fp[f, 0:8]``;
* per group (one group per emitter) ``gi[g, RV_GI_*]`` and ``gp[g, RV_GP_*]``;
* death ``di[RV_DI_*]`` and ``dp[RV_DP_*]``.

Births (emission, division) are placed by the shared prefix sums (:mod:`particlesim.scan`):
deterministic, no atomics.
"""
from ...backend.registry import device, kernel

# -- forces -------------------------------------------------------------------------------
RV_F_GRAVITY = 0   # fp = [gx, gy, gz]
RV_F_WIND = 1      # fp = [wx, wy, wz, k]: a = k (w - v); drag is wind with w = 0
RV_F_ATTRACT = 2   # fp = [cx, cy, cz, s, eps]: a = s d / (|d|^2 + eps^2)^1.5, d = c - x (s < 0 repels)
RV_F_VORTEX = 3    # fp = [cx, cy, cz, ax, ay, az, s, core]: a = s (a x d) / (|d_perp|^2 + core^2)
RV_FP_N = 8

# -- per-group attribute dynamics ---------------------------------------------------------
RV_RAMP_MAX = 8
RV_GP_CRATE = 0                       # colour change per unit time (3)
RV_GP_ARATE = 3                       # alpha change per unit time
RV_GP_SRATE = 4                       # size change per unit time
RV_GP_CRAMP = 5                       # colour ramp: x (8), r (8), g (8), b (8)
RV_GP_ARAMP = 37                      # alpha ramp: x (8), y (8)
RV_GP_SRAMP = 53                      # size ramp: x (8), y (8)
RV_GP_DIST = 69                       # colour by distance: centre (3), radius, near (3), far (3)
RV_GP_DIV_T = 79                      # division threshold (age, alpha or brightness)
RV_GP_N = 80

RV_GI_CMODE = 0    # colour: 0 constant, 1 rate, 2 ramp over normalised age, 3 by distance
RV_GI_AMODE = 1    # alpha: 0 constant, 1 rate, 2 ramp
RV_GI_SMODE = 2    # size: 0 constant, 1 rate, 2 ramp
RV_GI_CN = 3       # ramp point counts
RV_GI_AN = 4
RV_GI_SN = 5
RV_GI_DIV_EVENT = 6  # RV_EV_*
RV_GI_DIV_RULE = 7
RV_GI_N = 8

RV_MODE_CONST = 0
RV_MODE_RATE = 1
RV_MODE_RAMP = 2
RV_MODE_DIST = 3

RV_EV_NONE = 0
RV_EV_DEATH = 1
RV_EV_AGE = 2
RV_EV_ALPHA = 3
RV_EV_BRIGHT = 4

# -- death ---------------------------------------------------------------------------------
RV_DI_LIFETIME = 0
RV_DI_ROI = 1
RV_DI_GROUND = 2     # 0 none, 1 die, 2 bounce
RV_DI_ALPHA = 3
RV_DI_BRIGHT = 4
RV_DI_N = 5

RV_DP_ROI_LO = 0
RV_DP_ROI_HI = 3
RV_DP_GPOINT = 6
RV_DP_GNORMAL = 9
RV_DP_REST = 12
RV_DP_FRICTION = 13
RV_DP_ALPHA = 14
RV_DP_BRIGHT = 15
RV_DP_N = 16

RV_GROUND_DIE = 1
RV_GROUND_BOUNCE = 2


@device
def reeves_ramp(gp, g, xo, yo, npts, x):
    """Piecewise-linear ramp through (gp[g, xo + k], gp[g, yo + k]), k < npts; held outside."""
    if x <= gp[g, xo]:
        return gp[g, yo]
    for k in range(1, npts):
        x1 = gp[g, xo + k]
        if x <= x1:
            x0 = gp[g, xo + k - 1]
            y0 = gp[g, yo + k - 1]
            w = x1 - x0
            if w <= real(0.0):  # noqa: F821
                return gp[g, yo + k]
            return y0 + (gp[g, yo + k] - y0) * (x - x0) / w
    return gp[g, yo + npts - 1]


@device
def reeves_luminance(r, g, b):
    """Rec. 709 luminance of linear RGB."""
    return real(0.2126) * r + real(0.7152) * g + real(0.0722) * b  # noqa: F821


@device
def reeves_accel(x, y, z, vx, vy, vz, nf, fi, fp):
    ax = real(0.0)  # noqa: F821
    ay = real(0.0)  # noqa: F821
    az = real(0.0)  # noqa: F821
    for f in range(nf):
        kind = fi[f]
        if kind == RV_F_GRAVITY:
            ax += fp[f, 0]
            ay += fp[f, 1]
            az += fp[f, 2]
        elif kind == RV_F_WIND:
            k = fp[f, 3]
            ax += k * (fp[f, 0] - vx)
            ay += k * (fp[f, 1] - vy)
            az += k * (fp[f, 2] - vz)
        elif kind == RV_F_ATTRACT:
            dx = fp[f, 0] - x
            dy = fp[f, 1] - y
            dz = fp[f, 2] - z
            r2 = dx * dx + dy * dy + dz * dz + fp[f, 4] * fp[f, 4]
            if r2 > real(0.0):  # noqa: F821
                s = fp[f, 3] / (r2 * math.sqrt(r2))  # noqa: F821
                ax += s * dx
                ay += s * dy
                az += s * dz
        elif kind == RV_F_VORTEX:
            dx = x - fp[f, 0]
            dy = y - fp[f, 1]
            dz = z - fp[f, 2]
            a0 = fp[f, 3]
            a1 = fp[f, 4]
            a2 = fp[f, 5]
            dpar = dx * a0 + dy * a1 + dz * a2
            px = dx - dpar * a0
            py = dy - dpar * a1
            pz = dz - dpar * a2
            den = px * px + py * py + pz * pz + fp[f, 7] * fp[f, 7]
            if den > real(0.0):  # noqa: F821
                s = fp[f, 6] / den
                ax += s * (a1 * dz - a2 * dy)
                ay += s * (a2 * dx - a0 * dz)
                az += s * (a0 * dy - a1 * dx)
    return ax, ay, az


@kernel
def k_reeves_step(i, count, dt, nf, fi, fp, gi, gp, di, dp, pos, vel, age, life, grp, color, alpha, size,
                  flags, keep, div):
    """Advance particle i one step; write its keep and division flags. Slots past the live count
    ``count[0]`` are skipped (the launch may be sized by a bound of it)."""
    if i >= count[0]:
        return
    x = pos[0, i]
    y = pos[1, i]
    z = pos[2, i]
    vx = vel[0, i]
    vy = vel[1, i]
    vz = vel[2, i]
    ax, ay, az = reeves_accel(x, y, z, vx, vy, vz, nf, fi, fp)  # noqa: F821
    vx += ax * dt
    vy += ay * dt
    vz += az * dt
    x += vx * dt
    y += vy * dt
    z += vz * dt
    dead = False
    gmode = di[RV_DI_GROUND]
    if gmode != 0:
        nx = dp[RV_DP_GNORMAL]
        ny = dp[RV_DP_GNORMAL + 1]
        nz = dp[RV_DP_GNORMAL + 2]
        h = (x - dp[RV_DP_GPOINT]) * nx + (y - dp[RV_DP_GPOINT + 1]) * ny + (z - dp[RV_DP_GPOINT + 2]) * nz
        if h < real(0.0):  # noqa: F821
            if gmode == RV_GROUND_DIE:
                dead = True
            else:
                e = dp[RV_DP_REST]
                # mirror the penetration, scaled by the restitution
                x -= (real(1.0) + e) * h * nx  # noqa: F821
                y -= (real(1.0) + e) * h * ny  # noqa: F821
                z -= (real(1.0) + e) * h * nz  # noqa: F821
                vn = vx * nx + vy * ny + vz * nz
                if vn < real(0.0):  # noqa: F821
                    tf = real(1.0) - dp[RV_DP_FRICTION]  # noqa: F821
                    tx = vx - vn * nx
                    ty = vy - vn * ny
                    tz = vz - vn * nz
                    vx = tf * tx - e * vn * nx
                    vy = tf * ty - e * vn * ny
                    vz = tf * tz - e * vn * nz
    pos[0, i] = x
    pos[1, i] = y
    pos[2, i] = z
    vel[0, i] = vx
    vel[1, i] = vy
    vel[2, i] = vz
    a_old = age[i]
    a_new = a_old + dt
    age[i] = a_new
    lt = life[i]
    g = grp[i]
    na = real(1.0)  # noqa: F821
    if lt > real(0.0):  # noqa: F821
        na = a_new / lt
    if na > real(1.0):  # noqa: F821
        na = real(1.0)  # noqa: F821
    bright_old = real(0.0)  # noqa: F821
    bright_new = real(0.0)  # noqa: F821
    if flags[0] != 0:
        cr = color[0, i]
        cg = color[1, i]
        cb = color[2, i]
        bright_old = reeves_luminance(cr, cg, cb)  # noqa: F821
        cm = gi[g, RV_GI_CMODE]
        if cm == RV_MODE_RATE:
            cr += gp[g, RV_GP_CRATE] * dt
            cg += gp[g, RV_GP_CRATE + 1] * dt
            cb += gp[g, RV_GP_CRATE + 2] * dt
        elif cm == RV_MODE_RAMP:
            m = gi[g, RV_GI_CN]
            cr = reeves_ramp(gp, g, RV_GP_CRAMP, RV_GP_CRAMP + RV_RAMP_MAX, m, na)  # noqa: F821
            cg = reeves_ramp(gp, g, RV_GP_CRAMP, RV_GP_CRAMP + 2 * RV_RAMP_MAX, m, na)  # noqa: F821
            cb = reeves_ramp(gp, g, RV_GP_CRAMP, RV_GP_CRAMP + 3 * RV_RAMP_MAX, m, na)  # noqa: F821
        elif cm == RV_MODE_DIST:
            dx = x - gp[g, RV_GP_DIST]
            dy = y - gp[g, RV_GP_DIST + 1]
            dz = z - gp[g, RV_GP_DIST + 2]
            s = math.sqrt(dx * dx + dy * dy + dz * dz) / gp[g, RV_GP_DIST + 3]  # noqa: F821
            if s > real(1.0):  # noqa: F821
                s = real(1.0)  # noqa: F821
            cr = gp[g, RV_GP_DIST + 4] + (gp[g, RV_GP_DIST + 7] - gp[g, RV_GP_DIST + 4]) * s
            cg = gp[g, RV_GP_DIST + 5] + (gp[g, RV_GP_DIST + 8] - gp[g, RV_GP_DIST + 5]) * s
            cb = gp[g, RV_GP_DIST + 6] + (gp[g, RV_GP_DIST + 9] - gp[g, RV_GP_DIST + 6]) * s
        cr = min(max(cr, real(0.0)), real(1.0))  # noqa: F821
        cg = min(max(cg, real(0.0)), real(1.0))  # noqa: F821
        cb = min(max(cb, real(0.0)), real(1.0))  # noqa: F821
        color[0, i] = cr
        color[1, i] = cg
        color[2, i] = cb
        bright_new = reeves_luminance(cr, cg, cb)  # noqa: F821
        if di[RV_DI_BRIGHT] != 0 and bright_new < dp[RV_DP_BRIGHT]:
            dead = True
    al_old = real(1.0)  # noqa: F821
    al_new = real(1.0)  # noqa: F821
    if flags[1] != 0:
        al_old = alpha[i]
        al_new = al_old
        am = gi[g, RV_GI_AMODE]
        if am == RV_MODE_RATE:
            al_new = al_old + gp[g, RV_GP_ARATE] * dt
        elif am == RV_MODE_RAMP:
            al_new = reeves_ramp(gp, g, RV_GP_ARAMP, RV_GP_ARAMP + RV_RAMP_MAX, gi[g, RV_GI_AN], na)  # noqa: F821
        al_new = min(max(al_new, real(0.0)), real(1.0))  # noqa: F821
        alpha[i] = al_new
        if di[RV_DI_ALPHA] != 0 and al_new <= dp[RV_DP_ALPHA]:
            dead = True
    if flags[2] != 0:
        sm = gi[g, RV_GI_SMODE]
        if sm == RV_MODE_RATE:
            size[i] = max(size[i] + gp[g, RV_GP_SRATE] * dt, real(0.0))  # noqa: F821
        elif sm == RV_MODE_RAMP:
            size[i] = max(reeves_ramp(gp, g, RV_GP_SRAMP, RV_GP_SRAMP + RV_RAMP_MAX,  # noqa: F821
                                      gi[g, RV_GI_SN], na), real(0.0))  # noqa: F821
    if di[RV_DI_LIFETIME] != 0 and a_new >= lt:
        dead = True
    if di[RV_DI_ROI] != 0:
        for a in range(3):
            p = pos[a, i]
            v = vel[a, i]
            if (p > dp[RV_DP_ROI_HI + a] and v > real(0.0)) or (p < dp[RV_DP_ROI_LO + a] and v < real(0.0)):  # noqa: F821,E501
                dead = True
    ev = gi[g, RV_GI_DIV_EVENT]
    d = 0
    if ev == RV_EV_DEATH:
        if dead:
            d = 1
    elif ev == RV_EV_AGE:
        t = gp[g, RV_GP_DIV_T]
        if a_old < t and a_new >= t:
            d = 1
    elif ev == RV_EV_ALPHA:
        t = gp[g, RV_GP_DIV_T]
        if al_old > t and al_new <= t:
            d = 1
    elif ev == RV_EV_BRIGHT:
        t = gp[g, RV_GP_DIV_T]
        if bright_old >= t and bright_new < t:
            d = 1
    div[i] = d * (1 + gi[g, RV_GI_DIV_RULE])
    keep[i] = 0 if dead else 1


@kernel
def k_reeves_user_rate(i, count, dt, grp, urate, arr):
    """User attribute: arr += urate[group] * dt (slots below the live count ``count[0]``)."""
    if i < count[0]:
        arr[i] += urate[grp[i]] * dt
