"""Position-based fluids (Macklin & Mueller 2013): the constraint passes and the per-particle steps.

One pair loop (:mod:`particlesim.kernels.neighbours`) serves every pass, as for SPH; the
smoothing kernels are the SPH model's (:mod:`particlesim.kernels.sph`): poly6 for the density
and spiky for its gradient, both with support ``h``. ``r = x_j - x_k`` as everywhere, so
``grad_k W_kj = -dw r`` with ``dw = W'(r)/r``.

The density constraint of fluid particle ``i`` is ``C_i = rho_i / rho0 - 1`` with
``rho_i = sum_j m_j W(p_i - p_j)`` (fluid and boundary neighbours, itself included); with
``[pbf] unilateral`` (the default) only compression is corrected, ``C_i = max(C_i, 0)``, so the
under-dense free surface is not pulled together. Its gradients are
``grad_i C_i = (1/rho0) sum_j m_j grad_i W_ij`` and ``grad_j C_i = -(m_j/rho0) grad_i W_ij``
(fluid j only: boundary particles do not move), and

    lambda_i = -C_i / (sum_k |grad_k C_i|^2 + eps)                           (pass 1)
    dp_i = (1/rho0) sum_j (lambda_i m_j + lambda_j m_i + s_corr m_j) grad_i W_ij   (pass 2)

with the artificial pressure ``s_corr = -k (W(r)/W(dq))^n / (N0 D0)`` between fluid pairs (``D0``
the ``sum_k |grad_k C|^2`` of a particle in the rest lattice, ``N0`` its neighbour count:
model.rest_denominator; Macklin & Mueller add the
dimensionless ``-k (W/W(dq))^n`` to multipliers of units length^2, which holds only in their
units) (a boundary
particle has no constraint: its lambda is 0). After the iterations, ``v = (p - x)/dt``, then
one pass gives the density at the new positions, the XSPH viscosity
``dv_i = c sum_j (m_j/rho0) (v_j - v_i) W_ij`` and the vorticity
``omega_i = sum_j (m_j/rho0) (v_j - v_i) x grad_j W_ij``; a last pass (only with vorticity
confinement) the confinement acceleration ``eps_v (N x omega_i)``, ``N = eta/|eta|``,
``eta = grad |omega|`` (the SPH difference gradient).

Neighbour data, in the grid's order:

* lambda pass: ``(pos, mass, kind)``;
* position pass: ``(pos, lambda, mass, kind)``;
* velocity pass: ``(pos, vel, mass, kind)``;
* vorticity pass: ``(pos, omega, mass, kind)``.

``kind`` is the SPH model's: 0 fluid, 1 boundary (``sph_kind``); ``mass`` is ``sph_mass``
(``rho0 dx^d`` for both: boundary particles are sites of the fluid lattice behind the walls).

Model parameters ``mp`` (real): the PBF_* columns below.
"""
from ...backend.registry import device, kernel, reassociable

PBF_H = 0        # support radius of poly6 and spiky (length)
PBF_SW = 1       # poly6 normalisation (1/length^(2 d + d))
PBF_SDW = 2      # spiky normalisation
PBF_RHO0 = 3     # rest density
PBF_EPS = 4      # the constraint's relaxation eps (1/length^2: relaxation x D0)
PBF_UNI = 5      # 1: unilateral constraint (C >= 0)
PBF_SK = 6       # s_corr strength k / (N0 D0) (length^2)
PBF_SN = 7       # s_corr exponent n
PBF_IWDQ = 8     # 1 / W(dq)
PBF_XSPH = 9     # XSPH coefficient c
PBF_VORT = 10    # vorticity confinement eps_v (length/time)
PBF_N = 11
#: the periodic boundary code of kernels/integrate.py (a constant of this module's kernels)
PBF_PERIODIC = 1


# -- pass 1: the constraint's multiplier ------------------------------------------------------

@device
def pbf_lambda_init(k, data, mp):
    mass = data[1]
    z = real(0.0)  # noqa: F821
    return (mass[k] * poly6_w(z, mp[PBF_H], mp[PBF_SW]), z, z, z, z)  # noqa: F821


@device
def pbf_lambda_term(acc, k, j, rx, ry, rz, r2, data, mp):
    """``(rho, sum_j m_j dw r (3), sum_fluid j (m_j dw)^2 r^2)``: the density, rho0 grad_k C_k up
    to its sign (grad_k W_kj = -dw r), and rho0^2 sum_j |grad_j C_k|^2."""
    mass = data[1]
    kind = data[2]
    g = real(1.0) - real(kind[j])  # noqa: F821
    mj = mass[j]
    h = mp[PBF_H]
    c = mj * spiky_dw(r2, h, mp[PBF_SDW])  # noqa: F821
    return (acc[0] + mj * poly6_w(r2, h, mp[PBF_SW]),  # noqa: F821
            acc[1] + c * rx, acc[2] + c * ry, acc[3] + c * rz, acc[4] + g * c * c * r2)


@reassociable
@kernel
def k_pbf_lambda(i, gp, gi, grid, order, data, mp, rho, lam):
    """rho[o] and lambda[o] = -C / (sum_k |grad_k C|^2 + eps) of the fluid particle o of entry i
    (boundary particles: rho0 and 0)."""
    o = grid_owner(order, i)  # noqa: F821
    kind = data[2]
    if kind[i] != 0:
        rho[o] = mp[PBF_RHO0]
        lam[o] = real(0.0)  # noqa: F821
        return
    s = pair_sum(i, gp, gi, grid, data, mp)  # noqa: F821
    r0 = mp[PBF_RHO0]
    c = s[0] / r0 - real(1.0)  # noqa: F821
    if mp[PBF_UNI] != real(0.0) and c < real(0.0):  # noqa: F821
        c = real(0.0)  # noqa: F821
    g2 = (s[1] * s[1] + s[2] * s[2] + s[3] * s[3] + s[4]) / (r0 * r0)
    rho[o] = s[0]
    lam[o] = -c / (g2 + mp[PBF_EPS])


# -- pass 2: the position correction ----------------------------------------------------------
#
# ``pbf_scorr_power`` is a binding: ``(W/W(dq))^n`` as two products for the paper's n = 4
# (``pbf_power4``), else ``pow`` (``pbf_power_n``). pow() in the pair loop stops the loop
# vectorising (the pass ran 5x slower), so the scene chooses the function, not a branch.

@device
def pbf_power4(t, mp):
    t2 = t * t
    return t2 * t2


@device
def pbf_power_n(t, mp):
    return math.pow(t, mp[PBF_SN])


@device
def pbf_delta_init(k, data, mp):
    z = real(0.0)  # noqa: F821
    return (z, z, z)


@device
def pbf_delta_term(acc, k, j, rx, ry, rz, r2, data, mp):
    """rho0 dp_k += (lambda_k m_j + lambda_j m_k + s_corr m_j) grad_k W_kj, grad_k W_kj = -dw r."""
    lam = data[1]
    mass = data[2]
    kind = data[3]
    g = real(1.0) - real(kind[j])  # noqa: F821
    h = mp[PBF_H]
    mj = mass[j]
    t = poly6_w(r2, h, mp[PBF_SW]) * mp[PBF_IWDQ]  # noqa: F821
    scorr = -g * mp[PBF_SK] * pbf_scorr_power(t, mp)  # noqa: F821
    c = -(lam[k] * mj + lam[j] * mass[k] + scorr * mj) * spiky_dw(r2, h, mp[PBF_SDW])  # noqa: F821
    return (acc[0] + c * rx, acc[1] + c * ry, acc[2] + c * rz)


@reassociable
@kernel
def k_pbf_delta(i, gp, gi, grid, order, data, mp, dp):
    """dp[:, o] = the position correction of the fluid particle o of entry i (boundary: 0)."""
    o = grid_owner(order, i)  # noqa: F821
    kind = data[3]
    if kind[i] != 0:
        dp[0, o] = real(0.0)  # noqa: F821
        dp[1, o] = real(0.0)  # noqa: F821
        dp[2, o] = real(0.0)  # noqa: F821
        return
    s = pair_sum(i, gp, gi, grid, data, mp)  # noqa: F821
    inv = real(1.0) / mp[PBF_RHO0]  # noqa: F821
    dp[0, o] = s[0] * inv
    dp[1, o] = s[1] * inv
    dp[2, o] = s[2] * inv


# -- pass 3: density at the new positions, XSPH viscosity, vorticity --------------------------

@device
def pbf_velocity_init(k, data, mp):
    mass = data[2]
    z = real(0.0)  # noqa: F821
    return (mass[k] * poly6_w(z, mp[PBF_H], mp[PBF_SW]), z, z, z, z, z, z)  # noqa: F821


@device
def pbf_velocity_term(acc, k, j, rx, ry, rz, r2, data, mp):
    """``(rho, sum V_j (v_j - v_k) W (3), sum V_j (v_j - v_k) x grad_j W_kj (3))`` over fluid j
    (the density over all), ``V_j = m_j / rho0``, ``grad_j W_kj = dw r``."""
    vel = data[1]
    mass = data[2]
    kind = data[3]
    g = real(1.0) - real(kind[j])  # noqa: F821
    h = mp[PBF_H]
    mj = mass[j]
    w = poly6_w(r2, h, mp[PBF_SW])  # noqa: F821
    vj = g * mj / mp[PBF_RHO0]
    ux = vel[0, j] - vel[0, k]
    uy = vel[1, j] - vel[1, k]
    uz = vel[2, j] - vel[2, k]
    a = vj * w
    b = vj * spiky_dw(r2, h, mp[PBF_SDW])  # noqa: F821
    return (acc[0] + mj * w, acc[1] + a * ux, acc[2] + a * uy, acc[3] + a * uz,
            acc[4] + b * (uy * rz - uz * ry), acc[5] + b * (uz * rx - ux * rz), acc[6] + b * (ux * ry - uy * rx))


@reassociable
@kernel
def k_pbf_velocity(i, gp, gi, grid, order, data, mp, rho, dv, omega):
    """rho[o], the XSPH change dv[:, o] = c sum V_j v_kj W and the vorticity omega[:, o] of the
    fluid particle o of entry i (boundary: rho0, 0, 0)."""
    o = grid_owner(order, i)  # noqa: F821
    kind = data[3]
    if kind[i] != 0:
        rho[o] = mp[PBF_RHO0]
        for a in range(3):
            dv[a, o] = real(0.0)  # noqa: F821
            omega[a, o] = real(0.0)  # noqa: F821
        return
    s = pair_sum(i, gp, gi, grid, data, mp)  # noqa: F821
    rho[o] = s[0]
    c = mp[PBF_XSPH]
    dv[0, o] = c * s[1]
    dv[1, o] = c * s[2]
    dv[2, o] = c * s[3]
    omega[0, o] = s[4]
    omega[1, o] = s[5]
    omega[2, o] = s[6]


# -- pass 4: vorticity confinement --------------------------------------------------------------

@device
def pbf_vorticity_init(k, data, mp):
    z = real(0.0)  # noqa: F821
    return (z, z, z)


@device
def pbf_vorticity_term(acc, k, j, rx, ry, rz, r2, data, mp):
    """eta_k = grad |omega|_k = sum_j V_j (|omega_j| - |omega_k|) grad_k W_kj (fluid j)."""
    om = data[1]
    mass = data[2]
    kind = data[3]
    g = real(1.0) - real(kind[j])  # noqa: F821
    wj = math.sqrt(om[0, j] * om[0, j] + om[1, j] * om[1, j] + om[2, j] * om[2, j])
    wk = math.sqrt(om[0, k] * om[0, k] + om[1, k] * om[1, k] + om[2, k] * om[2, k])
    c = -g * mass[j] / mp[PBF_RHO0] * (wj - wk) * spiky_dw(r2, mp[PBF_H], mp[PBF_SDW])  # noqa: F821
    return (acc[0] + c * rx, acc[1] + c * ry, acc[2] + c * rz)


@reassociable
@kernel
def k_pbf_vorticity(i, gp, gi, grid, order, data, mp, dv, vel, ip):
    """vel[:, o] += dv[:, o] (XSPH) + dt eps_v (N x omega_o), N = eta / |eta|, for the fluid
    particle o of entry i (no confinement where eta vanishes)."""
    o = grid_owner(order, i)  # noqa: F821
    kind = data[3]
    if kind[i] != 0:
        return
    om = data[1]
    s = pair_sum(i, gp, gi, grid, data, mp)  # noqa: F821
    en = math.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2])
    fx = real(0.0)  # noqa: F821
    fy = real(0.0)  # noqa: F821
    fz = real(0.0)  # noqa: F821
    if en > real(0.0):  # noqa: F821
        c = ip[0] * mp[PBF_VORT] / en
        nx = s[0]
        ny = s[1]
        nz = s[2]
        fx = c * (ny * om[2, i] - nz * om[1, i])
        fy = c * (nz * om[0, i] - nx * om[2, i])
        fz = c * (nx * om[1, i] - ny * om[0, i])
    vel[0, o] += dv[0, o] + fx
    vel[1, o] += dv[1, o] + fy
    vel[2, o] += dv[2, o] + fz


# -- per-particle steps ---------------------------------------------------------------------------
#
# ``ip = [dt, gx, gy, gz, 1, wall_e, lo (3), hi (3)]`` as in kernels/integrate.py, lo/hi the
# outer faces of the boundary layers on walled axes (as the SPH model's), the box on the others.

@kernel
def k_pbf_predict(i, pos, vel, x0, kind, ip, bc):
    """x0 = x; v += dt g; p = x + dt v (the predicted position, in ``pos``), kept in the box."""
    if kind[i] != 0:
        return
    dt = ip[0]
    for a in range(3):
        x0[a, i] = pos[a, i]
        v = vel[a, i] + dt * ip[1 + a]
        x, v = boundary_axis(pos[a, i] + dt * v, v, real(0.0), ip[6 + a], ip[9 + a], bc[a], ip[5])  # noqa: F821
        pos[a, i] = x
        vel[a, i] = v


@kernel
def k_pbf_apply(i, pos, vel, dp, kind, ip, bc):
    """p += dp (the Jacobi step: every dp from the same positions), kept in the box."""
    if kind[i] != 0:
        return
    for a in range(3):
        x, v = boundary_axis(pos[a, i] + dp[a, i], vel[a, i], real(0.0),  # noqa: F821
                             ip[6 + a], ip[9 + a], bc[a], ip[5])
        pos[a, i] = x


@kernel
def k_pbf_update_velocity(i, pos, vel, x0, kind, ip, bc):
    """v = (p - x) / dt, the displacement taken as the minimum image on periodic axes (the
    prediction may have wrapped the particle)."""
    if kind[i] != 0:
        return
    inv = real(1.0) / ip[0]  # noqa: F821
    for a in range(3):
        d = pos[a, i] - x0[a, i]
        if bc[a] == PBF_PERIODIC:
            length = ip[9 + a] - ip[6 + a]
            d -= length * math.floor(d / length + real(0.5))  # noqa: F821
        vel[a, i] = d * inv


@kernel
def k_pbf_xsph(i, vel, dv, kind):
    """v += dv (the XSPH change, when there is no vorticity pass to add it)."""
    if kind[i] != 0:
        return
    for a in range(3):
        vel[a, i] += dv[a, i]
