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
from ...backend.registry import device, kernel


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
def dem_term(acc, k, j, rx, ry, rz, r2, data, mp):
    dd = pair_contact_distance(data, mp, k, j)  # noqa: F821
    if r2 >= dd * dd:
        return acc
    d = math.sqrt(r2)  # noqa: F821
    if d > real(0.0):  # noqa: F821
        inv_d = real(1.0) / d  # noqa: F821
        nx = rx * inv_d
        ny = ry * inv_d
        nz = rz * inv_d
    else:
        # coincident centres: a fixed, antisymmetric normal (by index order) separates
        # the pair deterministically instead of dividing by zero
        nx = real(1.0) if j > k else real(-1.0)  # noqa: F821
        ny = real(0.0)  # noqa: F821
        nz = real(0.0)  # noqa: F821
    vel = data[1]
    vx = vel[0, j] - vel[0, k]
    vy = vel[1, j] - vel[1, k]
    vz = vel[2, j] - vel[2, k]
    vn = vx * nx + vy * ny + vz * nz
    kt = mp[3]
    # spring and the normal part of the shear along n; dashpot and shear along v_rel
    a = -mp[0] * (dd - d) - kt * vn
    b = pair_damping(data, mp, k, j) + kt  # noqa: F821
    c = mp[4]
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
