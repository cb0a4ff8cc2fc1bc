"""SPH passes: density, pressure and forces, for the Mueller (2003) and the weakly compressible solvers.

One pair loop (:mod:`particlesim.kernels.neighbours`) serves every pass; which smoothing
kernel a pass uses is a binding (``sph_w``: the density kernel, ``sph_dw``: the gradient
kernel's ``W'(r)/r``, :mod:`particlesim.kernels.sph`), and so is the equation of state
(``sph_eos``). ``r = x_j - x_k`` as everywhere, so ``grad_k W_kj = -dw r``.

Neighbour data, in the grid's order:

* density pass: ``(pos, mass, kind)``;
* force passes: ``(pos, vel, rho, p, mass, kind)``.

``kind`` is 0 for fluid and 1 for boundary particles (walls and obstacles, Akinci et al.
2012): a boundary particle's ``mass`` is its volume weight ``psi_b = rho0 V_b``; in the
density sum it counts like a fluid particle, and in the forces its density and pressure
mirror the fluid particle's own (``rho_b = rho_k``, ``p_b = p_k``: pressure mirroring) and its
velocity is zero. The mirroring is branch-free: ``f = kind[j]`` blends the two values.
The mirrored pressure carries the hydrostatic difference to the boundary particle (Adami et
al. 2012): ``p_b = p_k + rho_k g . (x_b - x_k)``, so a resting fluid feels the wall hold the
pressure it would feel from more fluid.

Model parameters ``mp`` (real): the SPH_* columns below.
"""
from ...backend.registry import device, kernel, reassociable

SPH_H = 0        # kernel length of sph_w / sph_dw (support for Mueller kernels, smoothing length otherwise)
SPH_SW = 1       # normalisation of the density kernel
SPH_SDW = 2      # normalisation of the gradient kernel
SPH_SLAP = 3     # normalisation of the viscosity Laplacian (Mueller)
SPH_RHO0 = 4     # rest density
SPH_B = 5        # equation-of-state stiffness: k (Mueller) or B = c0^2 rho0 / gamma (Tait)
SPH_GAMMA = 6    # Tait exponent
SPH_C0 = 7       # speed of sound
SPH_ALPHA = 8    # artificial viscosity alpha (WCSPH)
SPH_DELTA = 9    # delta-SPH density diffusion coefficient (WCSPH, continuity density)
SPH_MU = 10      # dynamic viscosity (Mueller)
SPH_ST = 11      # surface tension coefficient sigma (Mueller)
SPH_STTH = 12    # colour-field gradient threshold of the surface tension (Mueller)
SPH_SPOLY = 13   # poly6 normalisation for the colour field (Mueller)
SPH_DIM = 14     # the dimension (2.0 or 3.0)
SPH_ETA2 = 15    # 0.01 h^2, the artificial viscosity's regulariser
SPH_HAV = 16     # smoothing length in the artificial viscosity and delta terms
SPH_WALLV = 17   # viscosity with the boundary: 0 free slip, 1 no slip
SPH_CLAMP = 18   # 1: negative pressures are clamped to 0
SPH_GX = 19      # gravity (3): the hydrostatic term of the boundary's mirrored pressure
SPH_REP = 22     # strength D of the boundary's short-range repulsion (0: none)
SPH_R02 = 23     # its range squared, r0^2 (r0 = the spacing)
SPH_N = 24


# -- equations of state -------------------------------------------------------------------

@device
def eos_linear(rho, mp):
    """Mueller 2003 (after Desbrun): p = k (rho - rho0)."""
    p = mp[SPH_B] * (rho - mp[SPH_RHO0])
    if mp[SPH_CLAMP] != real(0.0) and p < real(0.0):  # noqa: F821
        p = real(0.0)  # noqa: F821
    return p


@device
def eos_tait(rho, mp):
    """Tait (Monaghan 1994, Becker & Teschner 2007): p = B ((rho/rho0)^gamma - 1)."""
    p = mp[SPH_B] * (math.pow(rho / mp[SPH_RHO0], mp[SPH_GAMMA]) - real(1.0))  # noqa: F821
    if mp[SPH_CLAMP] != real(0.0) and p < real(0.0):  # noqa: F821
        p = real(0.0)  # noqa: F821
    return p


# -- pass 1: density by summation ------------------------------------------------------------

@device
def sph_density_init(k, data, mp):
    mass = data[1]
    return mass[k] * sph_w(real(0.0), mp[SPH_H], mp[SPH_SW])  # noqa: F821


@device
def sph_density_term(acc, k, j, rx, ry, rz, r2, data, mp):
    mass = data[1]
    return acc + mass[j] * sph_w(r2, mp[SPH_H], mp[SPH_SW])  # noqa: F821


@reassociable
@kernel
def k_sph_density(i, gp, gi, grid, order, data, mp, rho, prs):
    """rho[o] = sum_j m_j W_oj (fluid and boundary neighbours, itself included) and p[o] from
    the equation of state, for the fluid particle o of entry i (boundary: rho0 and 0)."""
    o = grid_owner(order, i)  # noqa: F821
    kind = data[2]
    if kind[i] != 0:
        rho[o] = mp[SPH_RHO0]
        prs[o] = real(0.0)  # noqa: F821
        return
    r = pair_sum(i, gp, gi, grid, data, mp)  # noqa: F821
    rho[o] = r
    prs[o] = sph_eos(r, mp)  # noqa: F821


@device
def sph_continuity_init(k, data, mp):
    return real(0.0)  # noqa: F821


@device
def sph_continuity_term(acc, k, j, rx, ry, rz, r2, data, mp):
    """The continuity equation's ``m_j v_kj . grad W`` and the delta-SPH diffusion
    ``delta h c0 2 (rho_j - rho_k) (-dw) V_j`` (Molteni & Colagrossi 2009); data
    ``(pos, vel, rho, mass, kind)``, boundary particles at rest with the density mirrored."""
    vel = data[1]
    rho = data[2]
    mass = data[3]
    kind = data[4]
    f = real(kind[j])  # noqa: F821
    g = real(1.0) - f  # noqa: F821
    rk = rho[k]
    rj = g * rho[j] + f * rk
    mj = mass[j]
    dw = sph_dw(r2, mp[SPH_H], mp[SPH_SDW])  # noqa: F821
    vx = -((vel[0, k] - g * vel[0, j]) * rx + (vel[1, k] - g * vel[1, j]) * ry + (vel[2, k] - g * vel[2, j]) * rz)
    diffusion = mp[SPH_DELTA] * mp[SPH_HAV] * mp[SPH_C0] * real(2.0) * (rj - rk) * dw * mj / rj  # noqa: F821
    return acc + mj * dw * vx - diffusion


@reassociable
@kernel
def k_sph_continuity(i, gp, gi, grid, order, data, mp, drho):
    """drho[o] = d rho / dt of the fluid particle o of entry i (0 for boundary particles)."""
    o = grid_owner(order, i)  # noqa: F821
    kind = data[4]
    if kind[i] != 0:
        drho[o] = real(0.0)  # noqa: F821
        return
    drho[o] = pair_sum(i, gp, gi, grid, data, mp)  # noqa: F821


@kernel
def k_sph_advance_density(i, rho, drho, kind, ip, mp, prs):
    """rho[i] += dt drho[i] and its pressure (the symplectic step's density first: the velocities
    then see the new pressures, so density and velocity take turns, as positions and momenta do)."""
    if kind[i] != 0:
        prs[i] = real(0.0)  # noqa: F821
        return
    r = rho[i] + ip[0] * drho[i]
    rho[i] = r
    prs[i] = sph_eos(r, mp)  # noqa: F821


@kernel
def k_sph_pressure(i, rho, kind, mp, prs):
    """p[i] from the equation of state (continuity density: rho is a state variable)."""
    if kind[i] != 0:
        prs[i] = real(0.0)  # noqa: F821
    else:
        prs[i] = sph_eos(rho[i], mp)  # noqa: F821


# -- the boundary particles' volumes (Akinci et al. 2012) ---------------------------------------

@device
def sph_bvol_init(k, data, mp):
    return sph_w(real(0.0), mp[SPH_H], mp[SPH_SW])  # noqa: F821


@device
def sph_bvol_term(acc, k, j, rx, ry, rz, r2, data, mp):
    kind = data[2]
    return acc + real(kind[j]) * sph_w(r2, mp[SPH_H], mp[SPH_SW])  # noqa: F821


@kernel
def k_sph_boundary_mass(i, gp, gi, grid, order, data, mp, mass):
    """mass[o] = psi_b = rho0 / sum_{b'} W_bb' for the boundary particle o of entry i (its
    neighbours on the boundary, itself included); fluid particles keep theirs."""
    kind = data[2]
    if kind[i] == 0:
        return
    o = grid_owner(order, i)  # noqa: F821
    mass[o] = mp[SPH_RHO0] / pair_sum(i, gp, gi, grid, data, mp)  # noqa: F821


@device
def sph_mirror_pressure(pk, rk, rx, ry, rz, mp):
    """The pressure a boundary particle at ``r`` from fluid particle k shows it: p_k plus the
    hydrostatic difference rho_k g . r (never below 0 when the pressure is clamped)."""
    p = pk + rk * (mp[SPH_GX] * rx + mp[SPH_GX + 1] * ry + mp[SPH_GX + 2] * rz)
    if mp[SPH_CLAMP] != real(0.0) and p < real(0.0):  # noqa: F821
        p = real(0.0)  # noqa: F821
    return p


@device
def sph_wall_repulsion(f, r2, mp):
    """Monaghan's (1994) boundary force over r: ``f D ((r0/r)^12 - (r0/r)^4) / r^2`` when closer
    than r0 = the spacing (zero beyond, and zero at r0: a fluid at rest on the lattice feels
    nothing). Only where pressures are clamped at 0: an under-dense splash then has no pressure
    for the wall to mirror, and would walk into it."""
    q = mp[SPH_R02] / (r2 + real(1e-30) * mp[SPH_R02])  # noqa: F821
    q2 = q * q
    return f * mp[SPH_REP] * max(q2 * q2 * q2 - q2, real(0.0)) / r2  # noqa: F821


# -- pass 2: forces ------------------------------------------------------------------------------

@device
def sph_mueller_init(k, data, mp):
    z = real(0.0)  # noqa: F821
    return (z, z, z, z, z, z, z)


@device
def sph_mueller_term(acc, k, j, rx, ry, rz, r2, data, mp):
    """Mueller et al. 2003: symmetric pressure force (spiky gradient), viscosity (viscosity
    Laplacian) and the colour field's gradient and Laplacian (poly6), as force densities
    (divided by rho_k in the kernel)."""
    vel = data[1]
    rho = data[2]
    prs = data[3]
    mass = data[4]
    kind = data[5]
    f = real(kind[j])  # noqa: F821
    g = real(1.0) - f  # noqa: F821
    rk = rho[k]
    pk = prs[k]
    rj = g * rho[j] + f * rk
    pj = g * prs[j] + f * sph_mirror_pressure(pk, rk, rx, ry, rz, mp)  # noqa: F821
    mj = mass[j]
    h = mp[SPH_H]
    dw = sph_dw(r2, h, mp[SPH_SDW])  # noqa: F821
    cp = mj * (pk + pj) / (real(2.0) * rj) * dw  # noqa: F821  (f_p = -cp (x_k - x_j) = cp r)
    cv = mp[SPH_MU] * mj / rj * viscosity_lap(r2, h, mp[SPH_SLAP]) * (g + f * mp[SPH_WALLV])  # noqa: F821
    vx = g * vel[0, j] - vel[0, k]
    vy = g * vel[1, j] - vel[1, k]
    vz = g * vel[2, j] - vel[2, k]
    cp -= rk * sph_wall_repulsion(f, r2, mp)  # noqa: F821  (divided by rho_k in the kernel)
    wc = g * mj / rj
    g6 = -wc * poly6_dw(r2, h, mp[SPH_SPOLY])  # noqa: F821  (grad c = -g6' r)
    l6 = wc * poly6_lap(r2, h, mp[SPH_SPOLY], mp[SPH_DIM])  # noqa: F821
    return (acc[0] + cp * rx + cv * vx, acc[1] + cp * ry + cv * vy, acc[2] + cp * rz + cv * vz,
            acc[3] + g6 * rx, acc[4] + g6 * ry, acc[5] + g6 * rz, acc[6] + l6)


@reassociable
@kernel
def k_sph_forces_mueller(i, gp, gi, grid, order, data, mp, acc, drho):
    """acc[:, o] = the acceleration of fluid particle o (entry i) less gravity: pressure,
    viscosity and surface tension ``-sigma lap(c) n/|n|`` where ``|n|`` exceeds the threshold."""
    o = grid_owner(order, i)  # noqa: F821
    kind = data[5]
    drho[o] = real(0.0)  # noqa: F821
    if kind[i] != 0:
        acc[0, o] = real(0.0)  # noqa: F821
        acc[1, o] = real(0.0)  # noqa: F821
        acc[2, o] = real(0.0)  # noqa: F821
        return
    s = pair_sum(i, gp, gi, grid, data, mp)  # noqa: F821
    rho = data[2]
    mass = data[4]
    inv = real(1.0) / rho[i]  # noqa: F821
    ax = s[0]
    ay = s[1]
    az = s[2]
    if mp[SPH_ST] > real(0.0):  # noqa: F821
        nx = s[3]
        ny = s[4]
        nz = s[5]
        # the particle's own term of the colour-field Laplacian (its gradient is zero)
        lap = s[6] + mass[i] * inv * poly6_lap(real(0.0), mp[SPH_H], mp[SPH_SPOLY], mp[SPH_DIM])  # noqa: F821
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)  # noqa: F821
        if nn > mp[SPH_STTH]:
            c = -mp[SPH_ST] * lap / nn
            ax += c * nx
            ay += c * ny
            az += c * nz
    acc[0, o] = ax * inv
    acc[1, o] = ay * inv
    acc[2, o] = az * inv


@device
def sph_wcsph_init(k, data, mp):
    z = real(0.0)  # noqa: F821
    return (z, z, z, z)


@device
def sph_wcsph_term(acc, k, j, rx, ry, rz, r2, data, mp):
    """Monaghan 1994 / Becker & Teschner 2007: the symmetric pressure acceleration
    ``-m_j (p_k/rho_k^2 + p_j/rho_j^2) grad W``, Monaghan's artificial viscosity
    ``Pi = -alpha c0 mu / rho_bar`` (approaching pairs), the continuity equation's
    ``m_j v_kj . grad W`` and the delta-SPH diffusion ``delta h c0 2 (rho_j - rho_k) (-dw) V_j``
    (Molteni & Colagrossi 2009)."""
    vel = data[1]
    rho = data[2]
    prs = data[3]
    mass = data[4]
    kind = data[5]
    f = real(kind[j])  # noqa: F821
    g = real(1.0) - f  # noqa: F821
    rk = rho[k]
    pk = prs[k]
    rj = g * rho[j] + f * rk
    pj = g * prs[j] + f * sph_mirror_pressure(pk, rk, rx, ry, rz, mp)  # noqa: F821
    mj = mass[j]
    dw = sph_dw(r2, mp[SPH_H], mp[SPH_SDW])  # noqa: F821
    # v_kj . x_kj with x_kj = -r (boundary particles do not move)
    vkx = vel[0, k] - g * vel[0, j]
    vky = vel[1, k] - g * vel[1, j]
    vkz = vel[2, k] - g * vel[2, j]
    vx = -(vkx * rx + vky * ry + vkz * rz)
    pij = pk / (rk * rk) + pj / (rj * rj)
    piv = real(0.0)  # noqa: F821
    if vx < real(0.0):  # noqa: F821
        hav = mp[SPH_HAV]
        mu = hav * vx / (r2 + mp[SPH_ETA2])
        piv = -mp[SPH_ALPHA] * mp[SPH_C0] * mu / (real(0.5) * (rk + rj)) * (g + f * mp[SPH_WALLV])  # noqa: F821
    c = mj * (pij + piv) * dw - sph_wall_repulsion(f, r2, mp)  # noqa: F821
    d = mj * dw * vx - mp[SPH_DELTA] * mp[SPH_HAV] * mp[SPH_C0] * real(2.0) * (rj - rk) * dw * mj / rj  # noqa: F821
    return (acc[0] + c * rx, acc[1] + c * ry, acc[2] + c * rz, acc[3] + d)


@reassociable
@kernel
def k_sph_forces_wcsph(i, gp, gi, grid, order, data, mp, acc, drho):
    """acc[:, o] (less gravity) and drho[o] = d rho / dt of fluid particle o (entry i)."""
    o = grid_owner(order, i)  # noqa: F821
    kind = data[5]
    if kind[i] != 0:
        acc[0, o] = real(0.0)  # noqa: F821
        acc[1, o] = real(0.0)  # noqa: F821
        acc[2, o] = real(0.0)  # noqa: F821
        drho[o] = real(0.0)  # noqa: F821
        return
    s = pair_sum(i, gp, gi, grid, data, mp)  # noqa: F821
    acc[0, o] = s[0]
    acc[1, o] = s[1]
    acc[2, o] = s[2]
    drho[o] = s[3]


# -- time integration ------------------------------------------------------------------------------
#
# ``ip = [dt, gx, gy, gz, 1, wall_e, lo (3), hi (3)]`` as in kernels/integrate.py, with lo/hi
# the outer faces of the boundary layers on walled axes (the last line of defence: a fluid
# particle that got past the wall surface is counted as a leak, never hidden by a clamp).

@kernel
def k_sph_symplectic(i, pos, vel, acc, kind, rho, drho, cont, ip, bc):
    """Symplectic Euler: v += dt (a + g), x += dt v (the new v). The density (continuity) was
    advanced before the force pass (``k_sph_advance_density``), so ``cont`` is 0 there."""
    if kind[i] != 0:
        return
    dt = ip[0]
    for a in range(3):
        v = vel[a, i] + dt * (acc[a, i] + ip[1 + a])
        x = pos[a, i] + dt * v
        x, v = boundary_axis(x, v, real(0.0), ip[6 + a], ip[9 + a], bc[a], ip[5])  # noqa: F821
        vel[a, i] = v
        pos[a, i] = x
    if cont != 0:
        rho[i] += dt * drho[i]


@kernel
def k_sph_predict(i, pos, vel, acc, kind, rho, drho, cont, ip, bc, x0, v0, r0):
    """Predictor-corrector, first half: keep (x, v, rho) and move to the midpoint with the
    rates at the start of the step."""
    if kind[i] != 0:
        return
    half = ip[0] * real(0.5)  # noqa: F821
    for a in range(3):
        x0[a, i] = pos[a, i]
        v0[a, i] = vel[a, i]
        x = pos[a, i] + half * vel[a, i]
        v = vel[a, i] + half * (acc[a, i] + ip[1 + a])
        x, v = boundary_axis(x, v, real(0.0), ip[6 + a], ip[9 + a], bc[a], ip[5])  # noqa: F821
        pos[a, i] = x
        vel[a, i] = v
    r0[i] = rho[i]
    if cont != 0:
        rho[i] += half * drho[i]


@kernel
def k_sph_correct(i, pos, vel, acc, kind, rho, drho, cont, ip, bc, x0, v0, r0):
    """Predictor-corrector, second half: v = v0 + dt a(mid), x = x0 + dt (v0 + v) / 2,
    rho = rho0 + dt drho(mid)."""
    if kind[i] != 0:
        return
    dt = ip[0]
    for a in range(3):
        v = v0[a, i] + dt * (acc[a, i] + ip[1 + a])
        x = x0[a, i] + dt * real(0.5) * (v0[a, i] + v)  # noqa: F821
        x, v = boundary_axis(x, v, real(0.0), ip[6 + a], ip[9 + a], bc[a], ip[5])  # noqa: F821
        pos[a, i] = x
        vel[a, i] = v
    if cont != 0:
        rho[i] = r0[i] + dt * drho[i]
