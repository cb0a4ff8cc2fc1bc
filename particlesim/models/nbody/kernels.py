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

CPU: :func:`k_nbody_field_blocked` takes ``NBODY_BLOCK_I`` i-bodies per element and walks
the j-bodies in ``NBODY_BLOCK_J``-blocks (16 KiB of float32 positions and masses, kept in L1
while the i-block reuses them); its inner loop has no branch (the self-exclusion is a
select and the r^2 floor a max), so with reassociation LLVM vectorises it (float32: 8 lanes
on AVX2). CUDA: :func:`k_nbody_field`, one thread per body over all j (the shared-memory
tiles of GPU Gems 3 ch. 31 need block-level primitives the algorithm set does not have).
"""
import math

from ...backend.registry import device, kernel, reassociable

#: i-bodies per element of the blocked CPU pass
NBODY_BLOCK_I = 64
#: j-bodies per cache block of the blocked CPU pass (4 x 1024 float32 = 16 KiB)
NBODY_BLOCK_J = 1024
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
def nbody_sum(xi, yi, zi, iself, pos_j, mass_j, j0, j1, eps2):
    """(ax, ay, az, phi) of a body at (xi, yi, zi) from j-bodies j0 .. j1-1 (index ``iself``
    excluded), in the accumulation type; the pair arithmetic in the run's float type."""
    ax = nbody_acc(0.0)  # noqa: F821
    ay = nbody_acc(0.0)  # noqa: F821
    az = nbody_acc(0.0)  # noqa: F821
    p = nbody_acc(0.0)  # noqa: F821
    floor = real(NBODY_R2_FLOOR)  # noqa: F821
    zero = real(0.0)  # noqa: F821
    one = real(1.0)  # noqa: F821
    # views from 0: the loop index is then provably non-negative, so numba's negative-index
    # wraparound folds away and the loads are contiguous vector loads, not gathers
    xs = pos_j[0, j0:j1]
    ys = pos_j[1, j0:j1]
    zs = pos_j[2, j0:j1]
    ms = mass_j[j0:j1]
    tself = iself - j0
    for t in range(j1 - j0):
        dx = xs[t] - xi
        dy = ys[t] - yi
        dz = zs[t] - zi
        r2 = max(dx * dx + dy * dy + dz * dz + eps2, floor)
        inv = one / math.sqrt(r2)
        # a select, not a branch: the loop stays vectorisable
        w = ms[t] * inv if t != tself else zero
        w3 = w * inv * inv
        ax += nbody_acc(w3 * dx)  # noqa: F821
        ay += nbody_acc(w3 * dy)  # noqa: F821
        az += nbody_acc(w3 * dz)  # noqa: F821
        p -= nbody_acc(w)  # noqa: F821
    return ax, ay, az, p


@reassociable
@kernel
def k_nbody_field_blocked(i, pos, n_i, pos_j, mass_j, n_j, self_off, eps2, work):
    """CPU: work[:, k] += the field at i-bodies k in block i (NBODY_BLOCK_I bodies) from
    j-bodies 0 .. n_j-1, in NBODY_BLOCK_J-blocks. ``eps2``: softening^2 (length^2)."""
    e2 = real(eps2)  # noqa: F821
    i0 = i * NBODY_BLOCK_I
    i1 = min(i0 + NBODY_BLOCK_I, n_i)
    for j0 in range(0, n_j, NBODY_BLOCK_J):
        j1 = min(j0 + NBODY_BLOCK_J, n_j)
        for k in range(i0, i1):
            ax, ay, az, p = nbody_sum(pos[0, k], pos[1, k], pos[2, k], k + self_off,  # noqa: F821
                                      pos_j, mass_j, j0, j1, e2)
            work[0, k] += ax
            work[1, k] += ay
            work[2, k] += az
            work[3, k] += p


@reassociable
@kernel
def k_nbody_field(i, pos, n_i, pos_j, mass_j, n_j, self_off, eps2, work):
    """One body per element (CUDA): work[:, i] += the field at body i from j-bodies 0 .. n_j-1."""
    e2 = real(eps2)  # noqa: F821
    ax, ay, az, p = nbody_sum(pos[0, i], pos[1, i], pos[2, i], i + self_off,  # noqa: F821
                              pos_j, mass_j, 0, n_j, e2)
    work[0, i] += ax
    work[1, i] += ay
    work[2, i] += az
    work[3, i] += p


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
