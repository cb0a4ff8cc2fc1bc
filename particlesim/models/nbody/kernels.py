"""All-pairs gravity kernels (Plummer-softened), written once for the CPU and CUDA compilers.

Units: N-body units (G = 1). Arrays are the state's SoA layout: positions ``(3, n)``,
masses ``(n,)``. A field pass adds, for every i-body, over the j-bodies of one block::

    work[0:3, i] += sum_j m_j (x_j - x_i) / (|x_j - x_i|^2 + eps^2)^(3/2)   (acceleration)
    work[3, i]   -= sum_j m_j / (|x_j - x_i|^2 + eps^2)^(1/2)             (potential)

skipping the body itself (j == i + self_off). ``work`` is ``(4, n)`` in the accumulation
type: the run's float type, or float64 when the scene asks for float64 accumulation of a
float32 state (the binding ``nbody_acc -> nbody_acc_f64``). The j-block may be the body's
own arrays (serial; ``self_off = 0``) or another rank's bodies passed around the MPI ring
(``self_off = NBODY_NO_SELF``: no j is the body itself).

One tile kernel, :func:`k_nbody_field`, serves both compilers
(:func:`particlesim.backend.registry.tile_kernel`). CPU: ``TILE_I`` = 64 i-bodies per element,
the j-bodies in 1024-column slices (16 KiB of float32 positions and masses, kept in L1 while
the i-block reuses them); the inner loop has no branch and no select (the body itself is cut
out of the j-range, the r^2 floor is a max), so with reassociation LLVM vectorises it (float32:
8 lanes on AVX2), and the float32 build evaluates 1/sqrt as a reciprocal-square-root estimate
refined by a Newton step (:func:`particlesim.backend.registry.approximate`). CUDA: the GPU Gems 3
ch. 31 scheme: each block stages a tile of j-bodies (one per thread) in shared memory,
synchronises, and every thread sums over the tile.
"""
import math

from ...backend.registry import approximate, device, kernel, reassociable, tile_kernel

#: the self offset of a j-block that holds no i-body
NBODY_NO_SELF = -(1 << 62)
#: floor of r^2 + eps^2 (length^2): keeps the masked self term finite (0 * finite = 0) when
#: eps = 0; 1e-20 keeps 1/r^3 = 1e30 below float32's overflow
NBODY_R2_FLOOR = 1e-20


@device
def nbody_acc(x):
    """The accumulation type: the run's float type (re-bound to :func:`nbody_acc_f64`)."""
    return real(x)  # noqa: F821


@device
def nbody_acc_f64(x):
    """float64 accumulation (for a float32 state)."""
    return float(x)


@device
def nbody_span(xi, yi, zi, xs, ys, zs, ms, eps2):
    """(ax, ay, az, phi) at (xi, yi, zi) from every j-body of the views xs, ys, zs, ms (all of
    them: the caller has cut the body itself out), in the accumulation type."""
    ax = nbody_acc(0.0)  # noqa: F821
    ay = nbody_acc(0.0)  # noqa: F821
    az = nbody_acc(0.0)  # noqa: F821
    p = nbody_acc(0.0)  # noqa: F821
    floor = real(NBODY_R2_FLOOR)  # noqa: F821
    one = real(1.0)  # noqa: F821
    # no branch and no select in the loop: LLVM vectorises it (8 float32 lanes on AVX2); the
    # index runs from 0 over views, so numba's negative-index wraparound folds away and the
    # loads are contiguous vector loads, not gathers
    for t in range(xs.shape[0]):
        dx = xs[t] - xi
        dy = ys[t] - yi
        dz = zs[t] - zi
        r2 = max(dx * dx + dy * dy + dz * dz + eps2, floor)
        inv = one / math.sqrt(r2)
        w = ms[t] * inv
        w3 = w * inv * inv
        ax += nbody_acc(w3 * dx)  # noqa: F821
        ay += nbody_acc(w3 * dy)  # noqa: F821
        az += nbody_acc(w3 * dz)  # noqa: F821
        p -= nbody_acc(w)  # noqa: F821
    return ax, ay, az, p


@device
def nbody_sum(xi, yi, zi, tself, tile, m, eps2):
    """(ax, ay, az, phi) of a body at (xi, yi, zi) from the m j-bodies of ``tile`` (rows x, y,
    z, mass; column ``tself`` is the body itself when 0 <= tself < m and is left out), in the
    accumulation type; the pair arithmetic in the run's float type."""
    # the body itself is cut out of the range (two spans around it) rather than masked in
    # the loop: a select per pair cost 20 % of the pass (measured on this machine)
    a = m
    b = m
    if tself >= 0 and tself < m:
        a = tself
        b = tself + 1
    ax, ay, az, p = nbody_span(xi, yi, zi, tile[0, 0:a], tile[1, 0:a], tile[2, 0:a],  # noqa: F821
                               tile[3, 0:a], eps2)
    bx, by, bz, q = nbody_span(xi, yi, zi, tile[0, b:m], tile[1, b:m], tile[2, b:m],  # noqa: F821
                               tile[3, b:m], eps2)
    return ax + bx, ay + by, az + bz, p + q


@approximate  # float32 CPU: 1/sqrt as vrsqrtps + a Newton step (no vsqrtps, no vdivps)
@reassociable
@tile_kernel(width=4)
def k_nbody_field(i, tile, m, j0, pos, self_off, eps2, work):
    """work[:, i] += the field at body i from the m j-bodies j0 .. j0 + m - 1 of a tile (rows
    x, y, z, mass); j-body ``i + self_off`` is the body itself. ``eps2``: softening^2
    (length^2). Launched with ``launch_tiles`` over a packed (4, n_j) source."""
    ax, ay, az, p = nbody_sum(pos[0, i], pos[1, i], pos[2, i], i + self_off - j0, tile, m,  # noqa: F821
                              real(eps2))  # noqa: F821
    work[0, i] += ax
    work[1, i] += ay
    work[2, i] += az
    work[3, i] += p


@kernel
def k_nbody_pack(i, pos, mass, src):
    """src[:, i] = (x, y, z, m) of body i: the packed j-source of a field pass."""
    for a in range(3):
        src[a, i] = pos[a, i]
    src[3, i] = mass[i]


@kernel
def k_nbody_zero(i, work):
    """work[:, i] = 0 (a (4, n) field accumulator)."""
    for a in range(4):
        work[a, i] = 0.0


@kernel
def k_nbody_store(i, work, acc):
    """acc[:, i] = work[0:3, i] in the run's float type (acceleration, length/time^2)."""
    for a in range(3):
        acc[a, i] = real(work[a, i])  # noqa: F821


@kernel
def k_nbody_kick(i, vel, acc, h):
    """vel[:, i] += h acc[:, i] (h: time)."""
    hh = real(h)  # noqa: F821
    for a in range(3):
        vel[a, i] += hh * acc[a, i]


@kernel
def k_nbody_drift(i, pos, vel, h):
    """pos[:, i] += h vel[:, i] (h: time)."""
    hh = real(h)  # noqa: F821
    for a in range(3):
        pos[a, i] += hh * vel[a, i]


@kernel
def k_nbody_tile_potential(i, work, mass, n, tile, out):
    """out[i] = sum over tile i of m_k phi_k / 2 (the pair potential energy counted once)."""
    s = work[3, 0] * 0.0
    b = i * tile
    e = min(b + tile, n)
    for k in range(b, e):
        s += 0.5 * mass[k] * work[3, k]
    out[i] = s
