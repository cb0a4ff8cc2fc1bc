"""Position-based dynamics kernels: prediction, the id lookup, Jacobi projection, velocities.

One step (Mueller et al. 2007, with XPBD compliance, Macklin et al. 2016) over the rows
``0 .. n-1`` of the state (under MPI: owned particles and ghosts)::

    k_pbd_predict     v <- damp v + dt g, p = x + dt v          (inverse mass 0: pinned, p = x)
    k_pbd_id_keys     (id, row) pairs, radix-sorted by id on the host driver's sorter
    k_pbd_resolve     each bond slot's partner id -> its row (binary search in the sorted ids);
                      bonds with no partner row, or longer than the halo, are flagged
    repeat `iterations` times:
        k_pbd_contacts    pair pass (the shared grid): particle-particle non-penetration
        k_pbd_bonds       the distance constraints of every slot, XPBD multipliers
        k_pbd_apply       p += dp, then walls, planes and spheres
    k_pbd_finish      v = (p - x) / dt, x = p

Jacobi projection. Every constraint is projected from the positions of the previous
iteration and the corrections are summed (no write races, no order dependence: the same
numbers on CPU and CUDA, serially and under MPI). A bond ``(a, b)`` lives at both ends: each
end keeps a copy of the bond's rest length and multiplier and applies only its own half. Both
copies compute bitwise the same update (``|p_a - p_b|`` and ``|p_b - p_a|`` round alike, as do
``w_a + w_b`` and ``w_b + w_a``), so the two multipliers stay equal without communication.

Constraint averaging with over-relaxation ``omega`` enters the multiplier's denominator::

    d lambda = (-C - alpha~ lambda) / ((w_a + w_b) max(n_a, n_b) / omega + alpha~),
    alpha~ = alpha / dt^2,

with ``n`` a particle's bond count (its topology: the same at both ends and on every rank).
With alpha = 0 a particle's correction is ``omega / n`` times the sum of the plain PBD
corrections of its bonds (Macklin et al. 2014's averaging). Because the multiplier and the
positions take the same ``d lambda``, ``p - p~ = W grad C^T lambda`` holds exactly; at the
iteration's fixed point ``C + alpha~ lambda = 0``: the implicit-Euler step of springs of
stiffness 1 / alpha, whatever ``dt``, ``omega`` or the iteration count.

Contacts (particle-particle, radius sum, bonded pairs excluded) are hard inequality
constraints averaged over the particle's own contact count, ``omega / n_c``. Walls, planes
and spheres are projected exactly after each iteration (a particle's own constraint, no
coupling), so the positions a step ends with satisfy them.

Model parameters ``mp`` (real): the PBD_* columns below; per slot s, ``mp[PBD_ATILDE + s]`` is
that slot class's alpha~ (structural and shear slots 0-7, bending slots 8-11).
"""
from ...backend.registry import device, kernel

PBD_SLOTS = 12      # bond slots per particle: 0-3 structural, 4-7 shear, 8-11 bending
PBD_OMEGA = 0       # over-relaxation factor (0 < omega < 2)
PBD_DT = 1          # time step
PBD_DAMP = 2        # velocity factor per step, exp(-global_damping dt)
PBD_GX = 3          # gravity (3)
PBD_HALO2 = 6       # the halo width squared: a longer bond is an error
PBD_NSPH = 7        # number of spheres
PBD_NPLANE = 8      # number of planes
PBD_LO = 9          # box lo (3) and hi (3)
PBD_HI = 12
PBD_ATILDE = 15     # alpha / dt^2 per slot (PBD_SLOTS values)
PBD_MU = 27         # friction coefficient of planes and spheres
PBD_N = 28

PBD_REFLECT = 0      # the integrators' reflect code (particlesim.kernels.integrate.REFLECT)
PBD_BAD_MISSING = 1   # a bond's partner is neither owned nor a ghost here
PBD_BAD_LONG = 2      # a bond is longer than the halo width


# -- prediction -------------------------------------------------------------------------------

@kernel
def k_pbd_predict(i, pos, vel, inv_mass, mp, p):
    """v <- damp v + dt g and p = x + dt v for a free particle; a pinned one (inverse mass
    0) keeps v = 0 and p = x."""
    dt = mp[PBD_DT]
    if inv_mass[i] > real(0.0):  # noqa: F821
        for a in range(3):
            # damping before gravity: a particle at rest feels all of g (the static sag
            # does not depend on the damping)
            v = vel[a, i] * mp[PBD_DAMP] + dt * mp[PBD_GX + a]
            vel[a, i] = v
            p[a, i] = pos[a, i] + dt * v
    else:
        for a in range(3):
            vel[a, i] = real(0.0)  # noqa: F821
            p[a, i] = pos[a, i]


# -- the id lookup: built once per step over owned + ghost rows --------------------------------

@kernel
def k_pbd_id_keys(i, ids, keys, vals):
    """keys[i] = id of row i (ids below 2^31, checked at set-up), vals[i] = i."""
    keys[i] = ids[i]
    vals[i] = i


@device
def pbd_find(keys, vals, n, key):
    """The row of id ``key`` in the sorted ``keys[:n]`` (its first: owned rows come before
    ghosts, and the sort is stable), or -1."""
    lo = 0
    hi = n
    while lo < hi:
        mid = (lo + hi) // 2
        if keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    if lo < n and keys[lo] == key:
        return vals[lo]
    return -1


@kernel
def k_pbd_resolve(i, bond, keys, vals, n, n_owned, pos, mp, rows, nb, bad):
    """rows[s, i] = the row of bond slot s's partner (-1 for an empty slot or, at a ghost, a
    partner beyond the halo); nb[i] = the row's bond count (its topology, the same at every
    rank). An owned row whose partner is missing, or as far as the halo or farther, raises
    ``bad[0]`` to the problem's code (PBD_BAD_*) and ``bad[1]`` to its row (the largest such)."""
    c = 0
    for s in range(PBD_SLOTS):
        pid = bond[s, i]
        r = -1
        if pid >= 0:
            c += 1
            r = pbd_find(keys, vals, n, pid)
            if r >= 0:
                dx = pos[0, r] - pos[0, i]
                dy = pos[1, r] - pos[1, i]
                dz = pos[2, r] - pos[2, i]
                if i < n_owned and dx * dx + dy * dy + dz * dz >= mp[PBD_HALO2]:
                    atomic_max(bad, 0, PBD_BAD_LONG)  # noqa: F821
                    atomic_max(bad, 1, i)  # noqa: F821
            elif i < n_owned:
                atomic_max(bad, 0, PBD_BAD_MISSING)  # noqa: F821
                atomic_max(bad, 1, i)  # noqa: F821
        rows[s, i] = r
    nb[i] = c


@kernel
def k_pbd_zero_lambda(i, lam):
    for s in range(PBD_SLOTS):
        lam[s, i] = real(0.0)  # noqa: F821


# -- particle-particle non-penetration (the pair pass) ------------------------------------------
#
# Neighbour data ``(p, inv_mass, radius, id, bond, order)``: the first four in the grid's order
# (gathered), then the state's bond ids and the grid's order (to read the row's own slots).

@device
def pbd_contact_init(k, data, mp):
    z = real(0.0)  # noqa: F821
    return (z, z, z, z)


@device
def pbd_contact_term(acc, k, j, rx, ry, rz, r2, data, mp):
    """Push entry k out of entry j's radius sum, by its share ``w_k / (w_k + w_j)`` of the
    overlap (bonded pairs and pairs of pinned particles excluded)."""
    w = data[1]
    rad = data[2]
    ids = data[3]
    bond = data[4]
    wk = w[k]
    ws = wk + w[j]
    target = rad[k] + rad[j]
    if ws <= real(0.0) or r2 >= target * target or r2 <= real(0.0):  # noqa: F821
        return acc
    o = grid_owner(data[5], k)  # noqa: F821
    jid = ids[j]
    for s in range(PBD_SLOTS):
        if bond[s, o] == jid:
            return acc
    r = math.sqrt(r2)
    f = wk / ws * (target - r) / r
    return (acc[0] - f * rx, acc[1] - f * ry, acc[2] - f * rz, acc[3] + real(1.0))  # noqa: F821


@kernel
def k_pbd_contacts(i, gp, gi, grid, order, data, mp, dc):
    """dc[:, o] = omega / n_c times the summed contact corrections of the particle o of entry i
    (its n_c contacts), or 0."""
    o = grid_owner(order, i)  # noqa: F821
    acc = pair_sum(i, gp, gi, grid, data, mp)  # noqa: F821
    if acc[3] > real(0.0):  # noqa: F821
        s = mp[PBD_OMEGA] / acc[3]
        dc[0, o] = s * acc[0]
        dc[1, o] = s * acc[1]
        dc[2, o] = s * acc[2]
    else:
        dc[0, o] = real(0.0)  # noqa: F821
        dc[1, o] = real(0.0)  # noqa: F821
        dc[2, o] = real(0.0)  # noqa: F821


@kernel
def k_pbd_zero3(i, a):
    a[0, i] = real(0.0)  # noqa: F821
    a[1, i] = real(0.0)  # noqa: F821
    a[2, i] = real(0.0)  # noqa: F821


# -- bonds: the distance constraints, XPBD, Jacobi ------------------------------------------------

@kernel
def k_pbd_bonds(i, p, inv_mass, rows, rest, lam, nb, mp, dc, dp):
    """dp[:, i] = row i's half of every bond's XPBD correction (module docstring) plus its contact
    correction ``dc``; lam[s, i] advances by the bond's d lambda. Reads only ``p`` of the
    previous iteration (Jacobi)."""
    wi = inv_mass[i]
    dx = real(0.0)  # noqa: F821
    dy = real(0.0)  # noqa: F821
    dz = real(0.0)  # noqa: F821
    omega = mp[PBD_OMEGA]
    for s in range(PBD_SLOTS):
        j = rows[s, i]
        if j < 0:
            continue
        ws = wi + inv_mass[j]
        at = mp[PBD_ATILDE + s]
        ex = p[0, i] - p[0, j]
        ey = p[1, i] - p[1, j]
        ez = p[2, i] - p[2, j]
        d = math.sqrt(ex * ex + ey * ey + ez * ez)
        den = ws * real(max(nb[i], nb[j])) / omega + at  # noqa: F821
        if d <= real(0.0) or den <= real(0.0):  # noqa: F821
            continue
        dl = (-(d - rest[s, i]) - at * lam[s, i]) / den
        lam[s, i] += dl
        g = wi * dl / d
        dx += g * ex
        dy += g * ey
        dz += g * ez
    dp[0, i] = dx + dc[0, i]
    dp[1, i] = dy + dc[1, i]
    dp[2, i] = dz + dc[2, i]


# -- walls, planes and spheres, then the new positions ---------------------------------------------

@device
def pbd_friction(x, y, z, nx, ny, nz, depth, ox, oy, oz, mu):
    """Position-based Coulomb friction at a contact pushed ``depth`` along the unit normal n
    (Macklin et al. 2014): the tangential part t of the step's displacement from ``o`` (the
    step's start) is removed when |t| < mu depth (sticking), else shortened by mu depth."""
    tx = x - ox
    ty = y - oy
    tz = z - oz
    tn = tx * nx + ty * ny + tz * nz
    tx -= tn * nx
    ty -= tn * ny
    tz -= tn * nz
    t = math.sqrt(tx * tx + ty * ty + tz * tz)
    lim = mu * depth
    f = real(1.0)  # noqa: F821
    if t > lim:
        f = lim / t
    return x - f * tx, y - f * ty, z - f * tz


@kernel
def k_pbd_apply(i, p, dp, pos, inv_mass, radius, mp, bc, planes, spheres):
    """p += dp for a free particle, then its own constraints, projected exactly: each plane
    ``n . x >= d`` (unit n: centre at least r above it), each sphere (centre at least R + r from
    its centre), both with friction ``mu`` against the displacement from ``pos`` (the step's
    start), then the box walls on reflecting axes (centre within ``[lo + r, hi - r]``)."""
    if inv_mass[i] <= real(0.0):  # noqa: F821
        return
    x = p[0, i] + dp[0, i]
    y = p[1, i] + dp[1, i]
    z = p[2, i] + dp[2, i]
    r = radius[i]
    mu = mp[PBD_MU]
    for q in range(int(mp[PBD_NPLANE])):
        h = planes[q, 0] * x + planes[q, 1] * y + planes[q, 2] * z - planes[q, 3] - r
        if h < real(0.0):  # noqa: F821
            x -= h * planes[q, 0]
            y -= h * planes[q, 1]
            z -= h * planes[q, 2]
            if mu > real(0.0):  # noqa: F821
                x, y, z = pbd_friction(x, y, z, planes[q, 0], planes[q, 1], planes[q, 2], -h,
                                       pos[0, i], pos[1, i], pos[2, i], mu)
    for q in range(int(mp[PBD_NSPH])):
        ex = x - spheres[q, 0]
        ey = y - spheres[q, 1]
        ez = z - spheres[q, 2]
        d2 = ex * ex + ey * ey + ez * ez
        reach = spheres[q, 3] + r
        if d2 < reach * reach:
            d = math.sqrt(d2)
            if d > real(0.0):  # noqa: F821
                nx = ex / d
                ny = ey / d
                nz = ez / d
            else:
                # at the very centre: out against gravity (any direction is as near)
                gx = mp[PBD_GX]
                gy = mp[PBD_GX + 1]
                gz = mp[PBD_GX + 2]
                gl = math.sqrt(gx * gx + gy * gy + gz * gz)
                nx = real(0.0)  # noqa: F821
                ny = real(0.0)  # noqa: F821
                nz = real(1.0)  # noqa: F821
                if gl > real(0.0):  # noqa: F821
                    nx = -gx / gl
                    ny = -gy / gl
                    nz = -gz / gl
            x = spheres[q, 0] + nx * reach
            y = spheres[q, 1] + ny * reach
            z = spheres[q, 2] + nz * reach
            if mu > real(0.0):  # noqa: F821
                x, y, z = pbd_friction(x, y, z, nx, ny, nz, reach - d, pos[0, i], pos[1, i], pos[2, i], mu)
                # friction moves along the tangent plane, off the sphere's curved surface: back
                # onto it (never inside)
                ex = x - spheres[q, 0]
                ey = y - spheres[q, 1]
                ez = z - spheres[q, 2]
                d2 = ex * ex + ey * ey + ez * ez
                if d2 < reach * reach and d2 > real(0.0):  # noqa: F821
                    f = reach / math.sqrt(d2)
                    x = spheres[q, 0] + ex * f
                    y = spheres[q, 1] + ey * f
                    z = spheres[q, 2] + ez * f
    # walls last: a particle never ends a step outside the box
    if bc[0] == PBD_REFLECT:
        x = min(max(x, mp[PBD_LO] + r), mp[PBD_HI] - r)
    if bc[1] == PBD_REFLECT:
        y = min(max(y, mp[PBD_LO + 1] + r), mp[PBD_HI + 1] - r)
    if bc[2] == PBD_REFLECT:
        z = min(max(z, mp[PBD_LO + 2] + r), mp[PBD_HI + 2] - r)
    p[0, i] = x
    p[1, i] = y
    p[2, i] = z


@kernel
def k_pbd_finish(i, pos, vel, p, mp):
    """v = (p - x) / dt and x = p: the velocity the constraints left."""
    inv = real(1.0) / mp[PBD_DT]  # noqa: F821
    for a in range(3):
        vel[a, i] = (p[a, i] - pos[a, i]) * inv
        pos[a, i] = p[a, i]
