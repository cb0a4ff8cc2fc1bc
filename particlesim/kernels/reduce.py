"""Deterministic reductions: one thread per tile writes a partial; further levels reduce the
partials on the device until few are left, and the host adds those.

Float atomics would make sums depend on thread timing; fixed tiles summed in a fixed
order give the same bits on every run and thread count. The tiling and the levels are
chosen by :class:`particlesim.reduction.TileReduction` (the CPU: 64 tiles, one level; CUDA:
32-element tiles, so the first level runs n / 32 threads).
"""
from ..backend.registry import kernel


@kernel
def k_tile_kinetic(i, vel, inv_mass, n, tile, out):
    """out[i] = sum over tile i of |v|^2 / (2 inv_mass) (kinetic energy, joules)."""
    s = real(0.0)  # noqa: F821
    b = i * tile
    e = min(b + tile, n)
    for k in range(b, e):
        v2 = vel[0, k] * vel[0, k] + vel[1, k] * vel[1, k] + vel[2, k] * vel[2, k]
        s += real(0.5) * v2 / inv_mass[k]  # noqa: F821
    out[i] = s


@kernel
def k_tile_kinetic_unit(i, vel, n, tile, out):
    """out[i] = sum over tile i of |v|^2 / 2: the kinetic energy per unit mass (length^2/time^2),
    for models without ``inv_mass`` (the same arithmetic as ``k_reeves_tile_ke``)."""
    s = real(0.0)  # noqa: F821
    b = i * tile
    e = min(b + tile, n)
    for k in range(b, e):
        s += real(0.5) * (vel[0, k] * vel[0, k] + vel[1, k] * vel[1, k] + vel[2, k] * vel[2, k])  # noqa: F821
    out[i] = s


@kernel
def k_tile_momentum(i, vel, inv_mass, n, tile, out):
    """out[:, i] = sum over tile i of m v."""
    sx = real(0.0)  # noqa: F821
    sy = real(0.0)  # noqa: F821
    sz = real(0.0)  # noqa: F821
    b = i * tile
    e = min(b + tile, n)
    for k in range(b, e):
        m = real(1.0) / inv_mass[k]  # noqa: F821
        sx += m * vel[0, k]
        sy += m * vel[1, k]
        sz += m * vel[2, k]
    out[0, i] = sx
    out[1, i] = sy
    out[2, i] = sz


@kernel
def k_tile_first_nonfinite(i, pos, vel, n, tile, out):
    """out[i] = first particle index in tile i with a NaN/Inf position or velocity, else -1."""
    out[i] = -1
    b = i * tile
    e = min(b + tile, n)
    for k in range(b, e):
        bad = False
        for a in range(3):
            x = pos[a, k]
            v = vel[a, k]
            # x - x is NaN for both NaN and +-Inf
            if not (x - x == real(0.0)) or not (v - v == real(0.0)):  # noqa: F821
                bad = True
        if bad:
            out[i] = k
            return


@kernel
def k_tile_max_speed2(i, vel, n, tile, out):
    """out[i] = max over tile i of |v|^2."""
    m = real(0.0)  # noqa: F821
    b = i * tile
    e = min(b + tile, n)
    for k in range(b, e):
        v2 = vel[0, k] * vel[0, k] + vel[1, k] * vel[1, k] + vel[2, k] * vel[2, k]
        if v2 > m:
            m = v2
    out[i] = m


# -- the second and later levels of a device reduction (particlesim.reduction): one thread per
# tile of the previous level's partials, summed in float64 so the levels add no round-off of
# their own beyond the first level's

@kernel
def k_tile_sum_partials(i, part, m, tile, out):
    """out[i] = sum of part[k] over tile i of [0, m) (float64)."""
    s = 0.0
    b = i * tile
    e = min(b + tile, m)
    for k in range(b, e):
        s += part[k]
    out[i] = s


@kernel
def k_tile_sum_partials3(i, part, m, tile, out):
    """out[:, i] = sum of part[:, k] over tile i of [0, m) (three rows, float64)."""
    sx = 0.0
    sy = 0.0
    sz = 0.0
    b = i * tile
    e = min(b + tile, m)
    for k in range(b, e):
        sx += part[0, k]
        sy += part[1, k]
        sz += part[2, k]
    out[0, i] = sx
    out[1, i] = sy
    out[2, i] = sz


@kernel
def k_tile_max_partials(i, part, m, tile, out):
    """out[i] = max of part[k] over tile i of [0, m) (partials of non-negative values)."""
    v = part[i * tile]
    b = i * tile
    e = min(b + tile, m)
    for k in range(b + 1, e):
        if part[k] > v:
            v = part[k]
    out[i] = v


@kernel
def k_tile_min_index(i, part, m, tile, out):
    """out[i] = the smallest non-negative part[k] over tile i of [0, m), else -1 (the first bad
    particle of ``k_tile_first_nonfinite``'s partials)."""
    v = -1
    b = i * tile
    e = min(b + tile, m)
    for k in range(b, e):
        p = part[k]
        if p >= 0 and (v < 0 or p < v):
            v = p
    out[i] = v
