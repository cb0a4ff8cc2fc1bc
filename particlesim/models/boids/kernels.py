"""Boids: Reynolds (1987) flocking and the Vicsek (1995) model, as per-boid kernels.

Both rule sets reuse the generic 27-cell loop :func:`neighbours.neighbour_sum`; this
module supplies only the pair accumulators (bound per scene as ``pair_init`` /
``pair_term``) and the per-boid kernels that turn the sums into motion.

Reynolds rules (``r = x_j - x_k`` minimum image, ``d = |r|``; sums over the neighbours
``j`` that boid ``k`` sees: inside the rule's radius and inside its field of view)::

    separation  a_sep = w_sep * sum_{d < R_sep} (-r / d^2)         (away, ~ 1/d)
    alignment   a_ali = w_ali * (mean_{d < R_ali} v_j - v_k)       (velocity matching)
    cohesion    a_coh = w_coh * mean_{d < R_coh} r                 (towards the centroid)

The field of view is a cone of full angle ``fov`` about the velocity: ``j`` is seen when
the angle between ``v_k`` and ``r`` is at most ``fov / 2`` (a boid at rest sees all).

Prioritised allocation: the urges, in the order obstacle avoidance, separation,
alignment, cohesion, goal/path seeking, are added one by one while an acceleration
budget ``A = max_force / mass`` lasts; an urge larger than what is left is scaled down to
the remainder and the later urges get nothing. So ``|a| <= A`` always, and opposing urges
of lower priority cannot cancel a higher one.

Model parameters ``mp`` (real): ``[R_sep^2, R_ali^2, R_coh^2, cos(fov/2)]`` (Reynolds),
``[R^2]`` (Vicsek), ``[d_min^2]`` (nearest-neighbour observables).
Boid parameters ``bp`` (real) and ``bi`` (int64): see the ``BOIDS_BP_*`` / ``BOIDS_BI_*``
constants. Neighbour data: ``data = (pos, vel)`` in the grid's iteration order.
"""
from ...backend.registry import device, kernel, reassociable

# bp: real boid parameters
BOIDS_BP_WSEP = 0
BOIDS_BP_WALI = 1
BOIDS_BP_WCOH = 2
BOIDS_BP_WOBS = 3
BOIDS_BP_WGOAL = 4
BOIDS_BP_FMAX = 5
BOIDS_BP_LOOK = 6
BOIDS_BP_VMAX = 7
BOIDS_BP_VMIN = 8
BOIDS_BP_PATHR = 9
BOIDS_BP_BANKG = 10
BOIDS_BP_BANKS = 11
BOIDS_BP_UPX = 12
BOIDS_BP_V0 = 15
BOIDS_BP_ETA = 16
BOIDS_BP_SIZE = 17
# bi: integer boid parameters
BOIDS_BI_NSPH = 0
BOIDS_BI_NPLANE = 1
BOIDS_BI_NPATH = 2
BOIDS_BI_DIMS = 3
BOIDS_BI_SEED = 4
BOIDS_BI_SIZE = 5
#: counter-based RNG purpose code of the Vicsek angular noise
BOIDS_RNG_NOISE = 11


# -- Reynolds pair accumulator -------------------------------------------------------------

@device
def boids_init(k, data, mp):
    """The sums start at zero; the boid's own velocity and ``c^2 |v|^2`` (``c = cos(fov/2)``)
    ride along in the accumulator (read once per boid, not once per candidate pair)."""
    z = real(0.0)  # noqa: F821
    vel = data[1]
    vkx = vel[0, k]
    vky = vel[1, k]
    vkz = vel[2, k]
    c = mp[3]
    return (z, z, z, z, z, z, z, z, z, z, z, z, vkx, vky, vkz, c * c * (vkx * vkx + vky * vky + vkz * vkz))


@device
def boids_term(acc, k, j, rx, ry, rz, r2, data, mp):
    """acc = (separation sum (3), n_sep, velocity sum (3), n_ali, offset sum (3), n_cohesion,
    then the boid's own v (3) and c^2 |v|^2, constant over the pairs).

    Field of view: ``j`` is seen when the angle between ``v_k`` and ``r`` is at most
    ``acos(c)``, i.e. ``v.r >= c |v| |r|``, tested without square roots: for ``c >= 0``,
    ``v.r >= 0 and (v.r)^2 >= c^2 |v|^2 r^2``; for ``c < 0``, ``v.r >= 0 or (v.r)^2 <=
    c^2 |v|^2 r^2``; ``c = -1`` (fov 360) sees all. A boid at rest sees all.

    Each rule applies its own radius (all within the list's cutoff), so this term may be
    offered every stored candidate. Written without branches on the pair: weights of 0 or 1
    multiply each rule's share, so the loop over a Verlet list vectorises. Coincident boids
    (``r2 = 0``) separate along x, in a direction fixed by index order.
    """
    vel = data[1]
    sx, sy, sz, sn, ax, ay, az, an, cx, cy, cz, cn, vkx, vky, vkz, c2v2 = acc
    zero = real(0.0)  # noqa: F821
    one = real(1.0)  # noqa: F821
    c = mp[3]
    seen = True
    if c > real(-1.0):  # noqa: F821 (a scene constant: the compiler unswitches it)
        vr = vkx * rx + vky * ry + vkz * rz
        front = vr >= zero
        if c >= zero:
            seen = front & (vr * vr >= c2v2 * r2)
        else:
            seen = front | (vr * vr <= c2v2 * r2)
    w_sep = one if seen & (r2 < mp[0]) else zero
    w_ali = one if seen & (r2 < mp[1]) else zero
    w_coh = one if seen & (r2 < mp[2]) else zero
    apart = r2 > zero
    inv = (w_sep / r2) if apart else zero
    sx -= rx * inv
    sy -= ry * inv
    sz -= rz * inv
    # coincident boids: a fixed, antisymmetric direction (by index order)
    sx += zero if apart else w_sep * (-one / mp[0] if j > k else one / mp[0])
    sn += w_sep
    ax += w_ali * vel[0, j]
    ay += w_ali * vel[1, j]
    az += w_ali * vel[2, j]
    an += w_ali
    cx += w_coh * rx
    cy += w_coh * ry
    cz += w_coh * rz
    cn += w_coh
    return (sx, sy, sz, sn, ax, ay, az, an, cx, cy, cz, cn, vkx, vky, vkz, c2v2)


# -- steering ------------------------------------------------------------------------------

@device
def boids_allot(ax, ay, az, ux, uy, uz, rem):
    """Add urge u to a while the budget ``rem`` lasts; returns (a, remaining budget)."""
    m = math.sqrt(ux * ux + uy * uy + uz * uz)  # noqa: F821
    if m <= real(0.0) or rem <= real(0.0):  # noqa: F821
        return ax, ay, az, rem
    if m <= rem:
        return ax + ux, ay + uy, az + uz, rem - m
    f = rem / m
    return ax + ux * f, ay + uy * f, az + uz * f, real(0.0)  # noqa: F821


@device
def boids_unit(x, y, z):
    m = math.sqrt(x * x + y * y + z * z)  # noqa: F821
    if m > real(0.0):  # noqa: F821
        return x / m, y / m, z / m, m
    return real(0.0), real(0.0), real(0.0), real(0.0)  # noqa: F821


@device
def boids_avoid(x, y, z, vx, vy, vz, body, gp, gi, bp, bi, spheres, planes, amax):
    """Obstacle-avoidance urge: steer away from spheres and planes met within the look-ahead.

    Look-ahead distance ``L = lookahead * |v|``. A sphere (radius grown by the body radius)
    that the ray ``x + s h`` (``0 < s < L``) hits gives a lateral urge away from its centre;
    a plane reached within ``L`` gives an urge along its normal, minus its component along
    the heading. Both scale as ``w_obs * A * (1 - s_hit / L)``. A boid already inside
    an obstacle is pushed straight out with ``w_obs * A``.
    """
    ux = real(0.0)  # noqa: F821
    uy = real(0.0)  # noqa: F821
    uz = real(0.0)  # noqa: F821
    one = real(1.0)  # noqa: F821
    k = bp[BOIDS_BP_WOBS] * amax
    hx, hy, hz, sp = boids_unit(vx, vy, vz)
    look = bp[BOIDS_BP_LOOK] * sp
    for s in range(bi[BOIDS_BI_NSPH]):
        dx = min_image(spheres[0, s] - x, gp[6], gi[3])  # noqa: F821
        dy = min_image(spheres[1, s] - y, gp[7], gi[4])  # noqa: F821
        dz = min_image(spheres[2, s] - z, gp[8], gi[5])  # noqa: F821
        rr = spheres[3, s] + body
        d2 = dx * dx + dy * dy + dz * dz
        if d2 < rr * rr:
            ex, ey, ez, dm = boids_unit(dx, dy, dz)
            ux -= k * ex
            uy -= k * ey
            uz -= k * ez
        elif look > real(0.0):  # noqa: F821
            t = dx * hx + dy * hy + dz * hz
            if t > real(0.0) and t - rr < look:  # noqa: F821
                px = dx - t * hx
                py = dy - t * hy
                pz = dz - t * hz
                p2 = px * px + py * py + pz * pz
                if p2 < rr * rr:
                    hit = t - math.sqrt(rr * rr - p2)  # noqa: F821
                    if hit < look:
                        ex, ey, ez, pm = boids_unit(px, py, pz)
                        if pm <= real(0.0):  # noqa: F821
                            # dead centre: turn towards any direction perpendicular to h
                            if abs(hx) < real(0.9):  # noqa: F821
                                ex, ey, ez, pm = boids_unit(real(0.0), hz, -hy)  # noqa: F821
                            else:
                                ex, ey, ez, pm = boids_unit(-hz, real(0.0), hx)  # noqa: F821
                        f = k * (one - hit / look)
                        ux -= f * ex
                        uy -= f * ey
                        uz -= f * ez
    for s in range(bi[BOIDS_BI_NPLANE]):
        nx = planes[0, s]
        ny = planes[1, s]
        nz = planes[2, s]
        gap = nx * x + ny * y + nz * z - planes[3, s] - body
        if gap < real(0.0):  # noqa: F821
            ux += k * nx
            uy += k * ny
            uz += k * nz
        elif look > real(0.0):  # noqa: F821
            closing = -(nx * hx + ny * hy + nz * hz)
            if closing > real(0.0) and gap < look * closing:  # noqa: F821
                hit = gap / closing
                qx = nx + closing * hx
                qy = ny + closing * hy
                qz = nz + closing * hz
                ex, ey, ez, qm = boids_unit(qx, qy, qz)
                if qm < real(1e-3):  # noqa: F821  (heading straight at the plane)
                    ex = nx
                    ey = ny
                    ez = nz
                f = k * (one - hit / look)
                ux += f * ex
                uy += f * ey
                uz += f * ez
    return ux, uy, uz


@reassociable  # the sums over a Verlet list vectorise
@kernel
def k_boids_steer(i, gp, gi, grid, order, data, mp, bp, bi, spheres, planes, path, waypoint,
                  inv_mass, radius, force):
    """force[:, owner(i)] = mass * the prioritised steering acceleration of entry i."""
    acc = pair_sum(i, gp, gi, grid, data, mp)  # noqa: F821
    sx, sy, sz, sn, avx, avy, avz, an, cx, cy, cz, cn, vkx, vky, vkz, v2 = acc
    o = grid_owner(order, i)  # noqa: F821
    pos = data[0]
    vel = data[1]
    x = pos[0, i]
    y = pos[1, i]
    z = pos[2, i]
    vx = vel[0, i]
    vy = vel[1, i]
    vz = vel[2, i]
    zero = real(0.0)  # noqa: F821
    amax = bp[BOIDS_BP_FMAX] * inv_mass[o]
    rem = amax
    ax = zero
    ay = zero
    az = zero
    # 1. obstacles
    ux, uy, uz = boids_avoid(x, y, z, vx, vy, vz, radius[o], gp, gi, bp, bi, spheres, planes, amax)
    ax, ay, az, rem = boids_allot(ax, ay, az, ux, uy, uz, rem)
    # 2. separation
    w = bp[BOIDS_BP_WSEP]
    ax, ay, az, rem = boids_allot(ax, ay, az, w * sx, w * sy, w * sz, rem)
    # 3. alignment
    if an > zero:
        w = bp[BOIDS_BP_WALI] / an
        ax, ay, az, rem = boids_allot(ax, ay, az, w * avx - bp[BOIDS_BP_WALI] * vx,
                                      w * avy - bp[BOIDS_BP_WALI] * vy,
                                      w * avz - bp[BOIDS_BP_WALI] * vz, rem)
    # 4. cohesion
    if cn > zero:
        w = bp[BOIDS_BP_WCOH] / cn
        ax, ay, az, rem = boids_allot(ax, ay, az, w * cx, w * cy, w * cz, rem)
    # 5. goal / path: seek the current waypoint at full speed
    if bi[BOIDS_BI_NPATH] > 0:
        p = waypoint[o]
        dx = min_image(path[0, p] - x, gp[6], gi[3])  # noqa: F821
        dy = min_image(path[1, p] - y, gp[7], gi[4])  # noqa: F821
        dz = min_image(path[2, p] - z, gp[8], gi[5])  # noqa: F821
        ex, ey, ez, dm = boids_unit(dx, dy, dz)
        if dm > zero:
            vm = bp[BOIDS_BP_VMAX]
            w = bp[BOIDS_BP_WGOAL]
            ax, ay, az, rem = boids_allot(ax, ay, az, w * (vm * ex - vx), w * (vm * ey - vy),
                                          w * (vm * ez - vz), rem)
    m = real(1.0) / inv_mass[o]  # noqa: F821
    force[0, o] = ax * m
    force[1, o] = ay * m
    force[2, o] = az * m


# -- frames --------------------------------------------------------------------------------

@device
def boids_frame(i, vel, ax, ay, az, heading, up, side, bp, gain):
    """Update the local frame of boid i from its velocity and acceleration.

    heading = v/|v| (kept when the boid is at rest); the banked up vector leans into the
    turn like a coordinated turn, ``up* = normalize(g W + a_lat)`` with ``W`` the world up,
    ``g`` the banking gravity and ``a_lat`` the acceleration component perpendicular to the
    heading; ``up`` relaxes towards ``up*`` by the factor ``gain`` per step and is
    re-orthogonalised against the heading; ``side = heading x up``.
    """
    hx, hy, hz, sp = boids_unit(vel[0, i], vel[1, i], vel[2, i])
    if sp <= real(0.0):  # noqa: F821
        hx = heading[0, i]
        hy = heading[1, i]
        hz = heading[2, i]
    ah = ax * hx + ay * hy + az * hz
    g = bp[BOIDS_BP_BANKG]
    tx = g * bp[BOIDS_BP_UPX] + (ax - ah * hx)
    ty = g * bp[BOIDS_BP_UPX + 1] + (ay - ah * hy)
    tz = g * bp[BOIDS_BP_UPX + 2] + (az - ah * hz)
    tx, ty, tz, tm = boids_unit(tx, ty, tz)
    one = real(1.0)  # noqa: F821
    ux = (one - gain) * up[0, i] + gain * tx
    uy = (one - gain) * up[1, i] + gain * ty
    uz = (one - gain) * up[2, i] + gain * tz
    uh = ux * hx + uy * hy + uz * hz
    ux, uy, uz, um = boids_unit(ux - uh * hx, uy - uh * hy, uz - uh * hz)
    if um < real(1e-6):  # noqa: F821  (up along the heading: any perpendicular)
        if abs(hz) < real(0.9):  # noqa: F821
            ux, uy, uz, um = boids_unit(-hx * hz, -hy * hz, one - hz * hz)
        else:
            ux, uy, uz, um = boids_unit(one - hx * hx, -hx * hy, -hx * hz)
    heading[0, i] = hx
    heading[1, i] = hy
    heading[2, i] = hz
    up[0, i] = ux
    up[1, i] = uy
    up[2, i] = uz
    side[0, i] = hy * uz - hz * uy
    side[1, i] = hz * ux - hx * uz
    side[2, i] = hx * uy - hy * ux


@device
def boids_push_out(i, pos, vel, body, gp, gi, bi, spheres):
    """Hard constraint behind the steering: a boid inside a sphere obstacle is put back on
    its surface and loses its inward radial velocity (like the box's reflecting walls)."""
    for s in range(bi[BOIDS_BI_NSPH]):
        dx = min_image(pos[0, i] - spheres[0, s], gp[6], gi[3])  # noqa: F821
        dy = min_image(pos[1, i] - spheres[1, s], gp[7], gi[4])  # noqa: F821
        dz = min_image(pos[2, i] - spheres[2, s], gp[8], gi[5])  # noqa: F821
        rr = spheres[3, s] + body
        d2 = dx * dx + dy * dy + dz * dz
        if d2 < rr * rr:
            ex, ey, ez, dm = boids_unit(dx, dy, dz)
            if dm <= real(0.0):  # noqa: F821
                ex = real(1.0)  # noqa: F821
            pos[0, i] += (rr - dm) * ex
            pos[1, i] += (rr - dm) * ey
            pos[2, i] += (rr - dm) * ez
            vr = vel[0, i] * ex + vel[1, i] * ey + vel[2, i] * ez
            if vr < real(0.0):  # noqa: F821
                vel[0, i] -= vr * ex
                vel[1, i] -= vr * ey
                vel[2, i] -= vr * ez


@kernel
def k_boids_integrate(i, pos, vel, force, inv_mass, radius, heading, up, side, waypoint, spheres,
                      path, bp, bi, gp, gi, ip, bc):
    """Symplectic Euler with speed limits: v += a dt, |v| clamped to [v_min, v_max],
    x += v dt; walls, sphere constraints, frame update and waypoint advance."""
    dt = ip[0]
    ax = force[0, i] * inv_mass[i]
    ay = force[1, i] * inv_mass[i]
    az = force[2, i] * inv_mass[i]
    if bi[BOIDS_BI_DIMS] == 2:
        az = real(0.0)  # noqa: F821
    vx = vel[0, i] + ax * dt
    vy = vel[1, i] + ay * dt
    vz = vel[2, i] + az * dt
    if bi[BOIDS_BI_DIMS] == 2:
        vz = real(0.0)  # noqa: F821
    ex, ey, ez, sp = boids_unit(vx, vy, vz)
    vmax = bp[BOIDS_BP_VMAX]
    vmin = bp[BOIDS_BP_VMIN]
    if sp > vmax:
        vx = ex * vmax
        vy = ey * vmax
        vz = ez * vmax
    elif sp < vmin:
        if sp <= real(0.0):  # noqa: F821  (at rest: set off along the heading)
            ex = heading[0, i]
            ey = heading[1, i]
            ez = heading[2, i]
        vx = ex * vmin
        vy = ey * vmin
        vz = ez * vmin
    vel[0, i] = vx
    vel[1, i] = vy
    vel[2, i] = vz
    pos[0, i] += vx * dt
    pos[1, i] += vy * dt
    pos[2, i] += vz * dt
    body = radius[i]
    boids_push_out(i, pos, vel, body, gp, gi, bi, spheres)
    apply_boundaries(i, pos, vel, radius, ip, bc)  # noqa: F821
    boids_frame(i, vel, ax, ay, az, heading, up, side, bp, bp[BOIDS_BP_BANKS])
    n_path = bi[BOIDS_BI_NPATH]
    if n_path > 0:
        p = waypoint[i]
        dx = min_image(path[0, p] - pos[0, i], gp[6], gi[3])  # noqa: F821
        dy = min_image(path[1, p] - pos[1, i], gp[7], gi[4])  # noqa: F821
        dz = min_image(path[2, p] - pos[2, i], gp[8], gi[5])  # noqa: F821
        r = bp[BOIDS_BP_PATHR]
        if dx * dx + dy * dy + dz * dz < r * r:
            waypoint[i] = (p + 1) % n_path


# -- Vicsek -------------------------------------------------------------------------------

@device
def vicsek_init(k, data, mp):
    """The boid's own velocity: Vicsek's average includes the boid itself."""
    vel = data[1]
    return (vel[0, k], vel[1, k], vel[2, k])


@device
def vicsek_term(acc, k, j, rx, ry, rz, r2, data, mp):
    if r2 >= mp[0]:
        return acc
    vel = data[1]
    return (acc[0] + vel[0, j], acc[1] + vel[1, j], acc[2] + vel[2, j])


@kernel
def k_vicsek_heading(i, gp, gi, grid, order, data, mp, bp, bi, ids, step, newvel):
    """newvel[:, owner(i)] = v0 * (mean heading of the neighbours within R, self included,
    turned by uniform noise).

    2-D: theta = atan2(sum v_y, sum v_x) + eta (u - 1/2), u uniform in [0, 1).
    3-D: the new heading is uniform on the spherical cap of half-angle eta/2 about the
    mean heading (cos(angle) uniform in [cos(eta/2), 1], azimuth uniform); at eta = 2 pi
    it is uniform on the sphere. A zero mean heading counts as +x (2-D: atan2(0, 0) = 0).
    Noise: rand_uniform(seed, id, BOIDS_RNG_NOISE, step, lane) - the same on every target.
    """
    acc = neighbour_sum(i, gp, gi, grid, data, mp)  # noqa: F821
    o = grid_owner(order, i)  # noqa: F821
    seed = bi[BOIDS_BI_SEED]
    pid = ids[o]
    v0 = bp[BOIDS_BP_V0]
    eta = bp[BOIDS_BP_ETA]
    u = rand_uniform(seed, pid, BOIDS_RNG_NOISE, step, 0)  # noqa: F821
    if bi[BOIDS_BI_DIMS] == 2:
        th = math.atan2(acc[1], acc[0]) + eta * (u - real(0.5))  # noqa: F821
        newvel[0, o] = v0 * math.cos(th)  # noqa: F821
        newvel[1, o] = v0 * math.sin(th)  # noqa: F821
        newvel[2, o] = real(0.0)  # noqa: F821
        return
    mx, my, mz, mm = boids_unit(acc[0], acc[1], acc[2])
    if mm <= real(0.0):  # noqa: F821
        mx = real(1.0)  # noqa: F821
    one = real(1.0)  # noqa: F821
    # orthonormal basis (e1, e2) perpendicular to m
    if abs(mx) < real(0.9):  # noqa: F821
        e1x, e1y, e1z, e1m = boids_unit(real(0.0), mz, -my)  # noqa: F821
    else:
        e1x, e1y, e1z, e1m = boids_unit(-mz, real(0.0), mx)  # noqa: F821
    e2x = my * e1z - mz * e1y
    e2y = mz * e1x - mx * e1z
    e2z = mx * e1y - my * e1x
    u2 = rand_uniform(seed, pid, BOIDS_RNG_NOISE, step, 1)  # noqa: F821
    ct = one - u * (one - math.cos(real(0.5) * eta))  # noqa: F821
    st = math.sqrt(max(one - ct * ct, real(0.0)))  # noqa: F821
    ph = real(6.283185307179586) * u2  # noqa: F821
    cp = math.cos(ph)  # noqa: F821
    sp = math.sin(ph)  # noqa: F821
    newvel[0, o] = v0 * (ct * mx + st * (cp * e1x + sp * e2x))
    newvel[1, o] = v0 * (ct * my + st * (cp * e1y + sp * e2y))
    newvel[2, o] = v0 * (ct * mz + st * (cp * e1z + sp * e2z))


@kernel
def k_vicsek_move(i, pos, vel, newvel, radius, heading, up, side, bp, ip, bc):
    """v = new velocity, x += v dt (Vicsek moves with the updated velocity), boundaries, frame."""
    dt = ip[0]
    zero = real(0.0)  # noqa: F821
    for a in range(3):
        vel[a, i] = newvel[a, i]
        pos[a, i] += newvel[a, i] * dt
    apply_boundaries(i, pos, vel, radius, ip, bc)  # noqa: F821
    boids_frame(i, vel, zero, zero, zero, heading, up, side, bp, real(1.0))  # noqa: F821


# -- observables ---------------------------------------------------------------------------

@device
def boids_nn_init(k, data, mp):
    """(nearest r^2, found so far, capped at the grid cutoff^2; pairs closer than d_min)."""
    return (mp[1], real(0.0))  # noqa: F821


@device
def boids_nn_term(acc, k, j, rx, ry, rz, r2, data, mp):
    m = acc[0]
    if r2 < m:
        m = r2
    c = acc[1]
    if r2 < mp[0]:
        c += real(1.0)  # noqa: F821
    return (m, c)


@kernel
def k_boids_nn(i, gp, gi, grid, order, data, mp, nn2, close):
    """nn2[owner] = squared nearest-neighbour distance (cutoff^2 if none within the cutoff);
    close[owner] = neighbours closer than d_min."""
    acc = pair_sum(i, gp, gi, grid, data, mp)  # noqa: F821
    o = grid_owner(order, i)  # noqa: F821
    nn2[o] = acc[0]
    close[o] = acc[1]


@kernel
def k_boids_tile_obs(i, pos, vel, nn2, close, cut2, n, tile, out):
    """Per tile: sums of x (rows 0-2), of v/|v| (3-5), of v (6-8); min nn^2 (9); sum of nn
    and count over boids with a neighbour within the cutoff (10, 11); sum of close (12)."""
    for r in range(13):
        out[r, i] = real(0.0)  # noqa: F821
    out[9, i] = cut2
    b = i * tile
    e = min(b + tile, n)
    for k in range(b, e):
        ex, ey, ez, sp = boids_unit(vel[0, k], vel[1, k], vel[2, k])
        out[0, i] += pos[0, k]
        out[1, i] += pos[1, k]
        out[2, i] += pos[2, k]
        out[3, i] += ex
        out[4, i] += ey
        out[5, i] += ez
        out[6, i] += vel[0, k]
        out[7, i] += vel[1, k]
        out[8, i] += vel[2, k]
        d2 = nn2[k]
        if d2 < out[9, i]:
            out[9, i] = d2
        if d2 < cut2:
            out[10, i] += math.sqrt(d2)  # noqa: F821
            out[11, i] += real(1.0)  # noqa: F821
        out[12, i] += close[k]


@kernel
def k_boids_tile_mill(i, pos, vel, com, n, tile, out):
    """Per tile: sum of (v/|v|) x (r/|r|) with r = x - com (the milling order parameter)."""
    sx = real(0.0)  # noqa: F821
    sy = real(0.0)  # noqa: F821
    sz = real(0.0)  # noqa: F821
    b = i * tile
    e = min(b + tile, n)
    for k in range(b, e):
        ux, uy, uz, sp = boids_unit(vel[0, k], vel[1, k], vel[2, k])
        rx, ry, rz, rm = boids_unit(pos[0, k] - com[0], pos[1, k] - com[1], pos[2, k] - com[2])
        sx += uy * rz - uz * ry
        sy += uz * rx - ux * rz
        sz += ux * ry - uy * rx
    out[0, i] = sx
    out[1, i] = sy
    out[2, i] = sz


@kernel
def k_boids_frame_init(i, vel, heading, up, side, bp):
    """Initial frame from the velocity and the world up (no banking)."""
    zero = real(0.0)  # noqa: F821
    boids_frame(i, vel, zero, zero, zero, heading, up, side, bp, real(1.0))  # noqa: F821
