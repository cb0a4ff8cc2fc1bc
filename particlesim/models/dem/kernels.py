"""Discrete-element sphere contacts: the force terms of the CUDA particles sample, in physical units.

For a pair closer than ``D = r_k + r_j``, with ``r = x_j - x_k``, ``d = |r|``, ``n = r/d``,
``v_rel = v_j - v_k`` and ``v_t = v_rel - (v_rel . n) n``, the force on ``k`` is::

    F = -k_n (D - d) n + eta v_rel + k_t v_t + k_att r

(newtons if lengths are metres, masses kilograms, times seconds). ``eta`` is the given
damping coefficient plus ``2 zeta sqrt(m_eff k_n)`` where ``zeta`` comes from a requested
restitution (``m_eff`` per pair, so polydisperse masses get the right restitution).

Model parameters ``mp`` (real array): ``[k_n, eta, zeta, k_t, k_att, D, m_eff, eta_eff]``
with ``eta_eff = eta + 2 zeta sqrt(m_eff k_n)`` for equal spheres.
Neighbour data: ``data = (pos, vel, radius, inv_mass)`` in the grid's iteration order, or
``(pos, vel)`` when every sphere has the same radius and mass: then ``pair_contact_distance``
and ``pair_damping`` are bound to versions that read ``D`` and ``eta_eff`` from ``mp``,
and the grid neither gathers nor reads the per-particle arrays.

The force is evaluated as ``F = (spring - k_t v_n) n + (eta + k_t) v_rel + k_att r``, the
same expression regrouped: one square root and one division per contact.
"""
from ...backend.registry import approximate, device, kernel, reassociable


@device
def contact_distance_each(data, mp, k, j):
    rad = data[2]
    return rad[k] + rad[j]


@device
def contact_distance_uniform(data, mp, k, j):
    return mp[5]


@device
def damping_each(data, mp, k, j):
    """Dashpot coefficient of the pair: ``eta + 2 zeta sqrt(m_eff k_n)``, m_eff per pair."""
    inv_m = data[3]
    m_eff = real(1.0) / (inv_m[k] + inv_m[j])  # noqa: F821
    return mp[1] + mp[2] * real(2.0) * math.sqrt(m_eff * mp[0])  # noqa: F821


@device
def damping_uniform(data, mp, k, j):
    return mp[7]


@device
def dem_init(k, data, mp):
    z = real(0.0)  # noqa: F821
    return (z, z, z)


@device
def contact_law(rx, ry, rz, r2, dd, vx, vy, vz, kn, kt, eta, ux, uy, uz):
    """The spring-dashpot-shear law of one touching contact (the module docstring), shared by
    the sphere pairs and the collider: ``(nx, ny, nz, a, b)`` with the force ``a n + b v_rel``.
    ``r``: centre to centre (r2 = |r|^2 < dd^2), ``v``: relative velocity, ``u``: the normal
    used when the centres coincide (d = 0), so that the pair still separates deterministically."""
    # 1/sqrt then d = r2/sqrt(r2): in an @approximate build one reciprocal-square-root
    # estimate and a Newton step instead of a square root and a division
    d = real(0.0)  # noqa: F821
    if r2 > real(0.0):  # noqa: F821
        inv_d = real(1.0) / math.sqrt(r2)  # noqa: F821
        d = r2 * inv_d
        nx = rx * inv_d
        ny = ry * inv_d
        nz = rz * inv_d
    else:
        nx = ux
        ny = uy
        nz = uz
    vn = vx * nx + vy * ny + vz * nz
    # spring and the normal part of the shear along n; dashpot and shear along v_rel
    a = -kn * (dd - d) - kt * vn
    b = eta + kt
    return nx, ny, nz, a, b


@device
def dem_term(acc, k, j, rx, ry, rz, r2, data, mp):
    """The contact force on k from j, added to ``acc``; ``acc`` itself unless r2 < D^2.

    Branch-free where it matters: the law is evaluated for every candidate and weighted by 0 or 1.
    Candidates sit at about the contact distance (a resting pile: ``r2 < D^2`` decided by
    round-off), so a branch on it was mispredicted about every other pair. A touching pair's sum
    has the bits the branch gave (x 1.0); a pair apart adds exact zeros. A NaN distance (a sphere
    gone non-finite; its velocity makes its position NaN at the next drift) returns ``acc``
    before the law (a test that is always true in a healthy run, so predicted), or the zero
    weight would spread the NaN (0 x NaN) to every candidate, and the step's check would name a
    neighbour instead of the sphere that failed."""
    if not (r2 == r2):
        return acc
    dd = pair_contact_distance(data, mp, k, j)  # noqa: F821
    w = real(1.0) if r2 < dd * dd else real(0.0)  # noqa: F821
    vel = data[1]
    vx = vel[0, j] - vel[0, k]
    vy = vel[1, j] - vel[1, k]
    vz = vel[2, j] - vel[2, k]
    z = real(0.0)  # noqa: F821
    # coincident centres: a fixed, antisymmetric normal (by index order)
    nx, ny, nz, a, b = contact_law(rx, ry, rz, r2, dd, vx, vy, vz, mp[0], mp[3],  # noqa: F821
                                   pair_damping(data, mp, k, j), real(1.0) if j > k else real(-1.0), z, z)  # noqa: F821
    a *= w
    b *= w
    c = mp[4] * w
    return (acc[0] + a * nx + b * vx + c * rx,
            acc[1] + a * ny + b * vy + c * ry,
            acc[2] + a * nz + b * vz + c * rz)


@kernel
def k_pair_force(i, gp, gi, grid, order, data, mp, force):
    """force[:, owner(i)] = sum of pair_term over entry i's neighbours (a 3-vector model);
    ``pair_sum`` is the 27-cell loop or a Verlet list's."""
    acc = pair_sum(i, gp, gi, grid, data, mp)  # noqa: F821
    o = grid_owner(order, i)  # noqa: F821
    force[0, o] = acc[0]
    force[1, o] = acc[1]
    force[2, o] = acc[2]


@device
def dem_energy_init(k, data, mp):
    return real(0.0)  # noqa: F821


@device
def dem_energy_term(acc, k, j, rx, ry, rz, r2, data, mp):
    """Half of the pair's spring energy k (D - d)^2 / 2 (each pair is visited from both sides)."""
    dd = pair_contact_distance(data, mp, k, j)  # noqa: F821
    if r2 >= dd * dd:
        return acc
    ov = dd - math.sqrt(r2)  # noqa: F821
    return acc + real(0.25) * mp[0] * ov * ov  # noqa: F821


@device
def dem_overlap_init(k, data, mp):
    return real(0.0)  # noqa: F821


@device
def dem_overlap_term(acc, k, j, rx, ry, rz, r2, data, mp):
    """The largest overlap D - d of entry k with any neighbour (0 without contact)."""
    dd = pair_contact_distance(data, mp, k, j)  # noqa: F821
    if r2 >= dd * dd:
        return acc
    return max(acc, dd - math.sqrt(r2))  # noqa: F821


@kernel
def k_pair_scalar(i, gp, gi, grid, order, data, mp, out):
    """out[owner(i)] = sum of a scalar pair_term over entry i's neighbours."""
    out[grid_owner(order, i)] = pair_sum(i, gp, gi, grid, data, mp)  # noqa: F821


# -- the half Verlet list (CPU): each contact evaluated once, Newton's third law ----------------
#
# The list build keeps the pair (k, j) in one row only: in k's if j is ahead of k by less than
# half the entries, cyclically (``0 < (j - k) mod n < n/2``, ties at exactly n/2 to the lower
# entry), so on a periodic axis the pairs across the wrap stay close in that cyclic sense.
# The pass walks the entries in blocks of consecutive entries at least as long as the farthest
# kept distance (``span``): block ``b`` writes only to itself and to block ``b + 1``, so the
# even blocks run in parallel, then the odd ones. No atomics, and each sum runs in an order
# fixed by the list alone: the same bits for any thread count. The force term must be
# antisymmetric (F_jk = -F_kj, exactly so in floating point for dem_term: r, n and v_rel
# change sign, v_rel . n does not), and the result equals the full pass to round-off.

@device
def scan_store_half(acc, k, b, e, h, grid, xk, yk, zk, lx, ly, lz, px, py, pz, cut2, data, mp):
    """``grid_scan`` of the half list build: :func:`scan_store` keeping only the candidates
    ``j`` ahead of ``k`` (cyclically, over ``data[2][0]`` entries)."""
    pos = data[0]
    nbr = data[1]
    nn = data[2][0]
    last = list_capacity(nbr)  # noqa: F821  (the spare slot)
    for s in range(b, e):
        j = grid_item(grid, h, s)  # noqa: F821
        rx = grid_min_image(pos[0, j] - xk, lx, px)  # noqa: F821
        ry = grid_min_image(pos[1, j] - yk, ly, py)  # noqa: F821
        rz = grid_min_image(pos[2, j] - zk, lz, pz)  # noqa: F821
        r2 = rx * rx + ry * ry + rz * rz
        d = j - k
        if d < 0:
            d += nn
        ahead = ((d > 0) & (2 * d < nn)) | ((2 * d == nn) & (k < j))
        list_store(nbr, k, min(acc, last), j)  # noqa: F821
        acc += 1 if (r2 < cut2) & ahead else 0
    return acc


@kernel
def k_list_build_half(i, gp, gi, grid, data, mp, cnt, need):
    """As ``k_list_build`` for a half list; ``need[1]`` = the largest cyclic distance from an
    entry to a kept candidate (the colouring's shortest block)."""
    # pair_sum: the 27-cell scan with the cyclic rule of scan_store_half, or (no periodic
    # axis) forward_sum, the cells ahead only (neighbour_list.py: VerletList._build_set)
    c = pair_sum(i, gp, gi, grid, data, mp)  # noqa: F821
    nbr = data[1]
    cap = list_capacity(nbr)  # noqa: F821
    if c > cap:
        atomic_max(need, 0, c)  # noqa: F821
        c = cap
    cnt[i] = c
    nn = data[2][0]
    far = 0
    for s in range(c):
        d = nbr[i, s] - i
        if d < 0:
            d += nn
        far = max(far, d)
    if far > 0:
        atomic_max(need, 1, far)  # noqa: F821


@device
def half_block(b, nb, n):
    """Entries [k0, k1) of block ``b`` of ``nb`` (near-equal consecutive blocks of ``n``)."""
    return b * n // nb, (b + 1) * n // nb


@approximate
@reassociable
@kernel
def k_pair_force_half(i, colour, nb, n, gp, gi, lists, data, mp, fs):
    """Block ``2 i + colour`` of the half list: for each entry k of the block and each kept
    candidate j within the cutoff, F = pair_term(0, k, j); fs[:, k] += F, fs[:, j] -= F
    (``fs``: (3, cap) in entry order, zero before the first colour)."""
    k0, k1 = half_block(2 * i + colour, nb, n)
    cnt = lists[1]
    pos = data[0]
    px = gi[3]
    py = gi[4]
    pz = gi[5]
    lx = gp[6]
    ly = gp[7]
    lz = gp[8]
    for k in range(k0, k1):
        xk = pos[0, k]
        yk = pos[1, k]
        zk = pos[2, k]
        ax = fs[0, k]
        ay = fs[1, k]
        az = fs[2, k]
        for s in range(cnt[k]):
            j = list_item(lists, k, s)  # noqa: F821
            rx = grid_min_image(pos[0, j] - xk, lx, px)  # noqa: F821
            ry = grid_min_image(pos[1, j] - yk, ly, py)  # noqa: F821
            rz = grid_min_image(pos[2, j] - zk, lz, pz)  # noqa: F821
            r2 = rx * rx + ry * ry + rz * rz
            # no cutoff test: pair_term (dem_term) is zero past the contact distance itself,
            # without a branch (see dem_term); the kept candidates are all near contact
            f = pair_term(pair_init(k, data, mp), k, j, rx, ry, rz, r2, data, mp)  # noqa: F821
            ax += f[0]
            ay += f[1]
            az += f[2]
            fs[0, j] -= f[0]
            fs[1, j] -= f[1]
            fs[2, j] -= f[2]
        fs[0, k] = ax
        fs[1, k] = ay
        fs[2, k] = az


@kernel
def k_half_scatter_vec(i, order, fs, force):
    """force[:, owner(i)] = fs[:, i], and fs[:, i] = 0 for the next pass."""
    o = grid_owner(order, i)  # noqa: F821
    force[0, o] = fs[0, i]
    force[1, o] = fs[1, i]
    force[2, o] = fs[2, i]
    z = real(0.0)  # noqa: F821
    fs[0, i] = z
    fs[1, i] = z
    fs[2, i] = z


@device
def combine_add(a, b):
    return a + b


@device
def combine_max(a, b):
    return max(a, b)


@kernel
def k_pair_scalar_half(i, colour, nb, n, gp, gi, lists, data, mp, buf):
    """The scalar pass of the half list (``pair_combine``: add or max): both entries of a pair
    take the pair's value, so ``buf`` (entry order, zero before the first colour) holds what
    the full pass's ``k_pair_scalar`` gives each entry."""
    k0, k1 = half_block(2 * i + colour, nb, n)
    cnt = lists[1]
    pos = data[0]
    px = gi[3]
    py = gi[4]
    pz = gi[5]
    lx = gp[6]
    ly = gp[7]
    lz = gp[8]
    cut2 = gp[9]
    for k in range(k0, k1):
        xk = pos[0, k]
        yk = pos[1, k]
        zk = pos[2, k]
        acc = buf[k]
        for s in range(cnt[k]):
            j = list_item(lists, k, s)  # noqa: F821
            rx = grid_min_image(pos[0, j] - xk, lx, px)  # noqa: F821
            ry = grid_min_image(pos[1, j] - yk, ly, py)  # noqa: F821
            rz = grid_min_image(pos[2, j] - zk, lz, pz)  # noqa: F821
            r2 = rx * rx + ry * ry + rz * rz
            if r2 < cut2:
                t = pair_term(pair_init(k, data, mp), k, j, rx, ry, rz, r2, data, mp)  # noqa: F821
                acc = pair_combine(acc, t)  # noqa: F821
                buf[j] = pair_combine(buf[j], t)  # noqa: F821
        buf[k] = acc


@kernel
def k_half_scatter_scalar(i, order, buf, out):
    """out[owner(i)] = buf[i], and buf[i] = 0 for the next pass."""
    out[grid_owner(order, i)] = buf[i]  # noqa: F821
    buf[i] = real(0.0)  # noqa: F821
