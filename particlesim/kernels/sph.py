"""SPH smoothing kernels, written once for the CPU and CUDA (2-D and 3-D, float32 and float64).

Each kernel is a pair of device functions of the squared distance ``r2``:

``<name>_w(r2, h, s)``
    the kernel value ``W(r)``;
``<name>_dw(r2, h, s)``
    ``W'(r) / r``, so that ``grad_i W(x_i - x_j) = dw * (x_i - x_j)`` (antisymmetric in the
    pair by construction; finite at r = 0 for every kernel here).

``h`` is the kernel's own length: the support radius for the Mueller et al. (2003) kernels
(poly6, spiky, viscosity), the smoothing length (support ``2 h``) for the cubic spline
(Monaghan 1992) and Wendland C2. ``s`` is the normalisation constant, which depends on the
dimension: :func:`kernel_sigma` gives it on the host (the kernels never branch on the
dimension). Callers only pass pairs within the support.

Constants (``h`` as above; references in ../shared/reference/anchors.md):

============  ==================  ==================
kernel        3-D                 2-D
============  ==================  ==================
poly6         315 / (64 pi h^9)   4 / (pi h^8)
spiky         15 / (pi h^6)       10 / (pi h^5)
viscosity     15 / (2 pi h^3)     10 / (3 pi h^2)
visc. lapl.   45 / (pi h^6)       40 / (pi h^5)
cubic         1 / (pi h^3)        10 / (7 pi h^2)
Wendland C2   21 / (16 pi h^3)    7 / (4 pi h^2)
============  ==================  ==================

(one public sketch of Mueller's poly6 has 65 for 64: the tests integrate every kernel.)
The viscosity Laplacian's constant makes ``sum_j V_j (A_j - A_i) lap W`` exact for a
quadratic field (its second moment is 2 in either dimension).
"""
import math

from ..backend.registry import device, kernel

#: kernel families: name -> (support in units of h, 3-D constant * h^p3 / pi, p3, 2-D constant, p2)
_SIGMA = {
    "poly6": (1.0, (315.0 / 64.0, 9), (4.0, 8)),
    "spiky": (1.0, (15.0, 6), (10.0, 5)),
    "viscosity": (1.0, (15.0 / 2.0, 3), (10.0 / 3.0, 2)),
    "viscosity_laplacian": (1.0, (45.0, 6), (40.0, 5)),
    "cubic": (2.0, (1.0, 3), (10.0 / 7.0, 2)),
    "wendland": (2.0, (21.0 / 16.0, 3), (7.0 / 4.0, 2)),
}
KERNEL_FAMILIES = tuple(_SIGMA)


def kernel_sigma(name, dims, h):
    """The normalisation constant of kernel ``name`` in ``dims`` (2 or 3) dimensions for the
    kernel length ``h`` (support radius for the Mueller kernels, smoothing length otherwise)."""
    if dims not in (2, 3):
        raise ValueError(f"dims must be 2 or 3, got {dims}")
    _, three, two = _SIGMA[name]
    c, p = three if dims == 3 else two
    return c / (math.pi * h ** p)


def kernel_support(name, h):
    """The support radius of kernel ``name`` for the kernel length ``h``."""
    return _SIGMA[name][0] * h


# -- Mueller, Charypar & Gross 2003 (support h) ------------------------------------------------

@device
def poly6_w(r2, h, s):
    u = h * h - r2
    return s * u * u * u


@device
def poly6_dw(r2, h, s):
    u = h * h - r2
    return real(-6.0) * s * u * u  # noqa: F821


@device
def poly6_lap(r2, h, s, d):
    """Laplacian of poly6 in ``d`` dimensions: -6 s u (d u - 4 r^2), u = h^2 - r^2."""
    u = h * h - r2
    return real(-6.0) * s * u * (d * u - real(4.0) * r2)  # noqa: F821


@device
def spiky_w(r2, h, s):
    t = h - math.sqrt(r2)
    return s * t * t * t


@device
def spiky_dw(r2, h, s):
    """-3 s (h - r)^2 / r; 0 at r = 0 (the gradient's direction is undefined there, and a
    coincident pair pushes nothing)."""
    r = math.sqrt(r2)
    t = h - r
    if r > real(0.0):  # noqa: F821
        return real(-3.0) * s * t * t / r  # noqa: F821
    return real(0.0)  # noqa: F821


@device
def viscosity_w(r2, h, s):
    """Mueller's viscosity kernel -r^3/(2h^3) + r^2/h^2 + h/(2r) - 1 (singular at 0: used only
    through its Laplacian; evaluated here for the normalisation test)."""
    r = math.sqrt(r2)
    q = r / h
    return s * (real(-0.5) * q * q * q + q * q + real(0.5) / q - real(1.0))  # noqa: F821


@device
def viscosity_lap(r2, h, s):
    return s * (h - math.sqrt(r2))


# -- cubic spline (Monaghan 1992; support 2h) ------------------------------------------------------

@device
def cubic_w(r2, h, s):
    q = math.sqrt(r2) / h
    if q < real(1.0):  # noqa: F821
        return s * (real(1.0) - real(1.5) * q * q + real(0.75) * q * q * q)  # noqa: F821
    t = real(2.0) - q  # noqa: F821
    return s * real(0.25) * t * t * t  # noqa: F821


@device
def cubic_dw(r2, h, s):
    """W'(r)/r: s (-3 + 2.25 q) / h^2 for q < 1 (finite at 0), -0.75 s (2 - q)^2 / (h r) beyond."""
    r = math.sqrt(r2)
    q = r / h
    if q < real(1.0):  # noqa: F821
        return s * (real(-3.0) + real(2.25) * q) / (h * h)  # noqa: F821
    t = real(2.0) - q  # noqa: F821
    return real(-0.75) * s * t * t / (h * r)  # noqa: F821


# -- Wendland C2 (Wendland 1995, Dehnen & Aly 2012; support 2h) -----------------------------------

@device
def wendland_w(r2, h, s):
    q = math.sqrt(r2) / h
    t = real(1.0) - real(0.5) * q  # noqa: F821
    t2 = t * t
    return s * t2 * t2 * (real(2.0) * q + real(1.0))  # noqa: F821


@device
def wendland_dw(r2, h, s):
    """dW/dq = -5 q s t^3 (t = 1 - q/2), so W'(r)/r = -5 s t^3 / h^2: no division by r."""
    q = math.sqrt(r2) / h
    t = real(1.0) - real(0.5) * q  # noqa: F821
    return real(-5.0) * s * t * t * t / (h * h)  # noqa: F821


@kernel
def k_sph_kernel_table(i, r2, h, s, d, out):
    """Every kernel at ``r2[i]`` (the tests integrate and differentiate them as compiled):
    out[i] = [poly6 w, dw, lap, spiky w, dw, viscosity w, lap, cubic w, dw, wendland w, dw];
    ``h[k]``, ``s[k]`` are the length and constant of column k's kernel, ``d`` the dimension."""
    x = r2[i]
    out[i, 0] = poly6_w(x, h[0], s[0])
    out[i, 1] = poly6_dw(x, h[1], s[1])
    out[i, 2] = poly6_lap(x, h[2], s[2], d)
    out[i, 3] = spiky_w(x, h[3], s[3])
    out[i, 4] = spiky_dw(x, h[4], s[4])
    out[i, 5] = viscosity_w(x, h[5], s[5])
    out[i, 6] = viscosity_lap(x, h[6], s[6])
    out[i, 7] = cubic_w(x, h[7], s[7])
    out[i, 8] = cubic_dw(x, h[8], s[8])
    out[i, 9] = wendland_w(x, h[9], s[9])
    out[i, 10] = wendland_dw(x, h[10], s[10])
