"""Time integrators, box walls, gravity and global damping, as per-particle kernels.

Integrator parameters ``ip`` (real array)::

    [dt, gx, gy, gz, damp, wall_e, lo_x, lo_y, lo_z, hi_x, hi_y, hi_z]

``damp = exp(-gamma dt)`` is the per-step factor of a global drag rate ``gamma`` (1/s);
``wall_e`` is the wall restitution. ``bc`` (int64 array) holds the boundary per axis:
``0`` reflect, ``1`` periodic, ``2`` open. Acceleration is ``force * inv_mass + g``.
"""
from ..backend.registry import device, kernel

REFLECT = 0
PERIODIC = 1
OPEN = 2


@device
def boundary_axis(x, v, r, lo, hi, mode, e):
    """Apply one axis's boundary to position ``x`` and velocity ``v`` of a sphere of radius ``r``.

    Reflecting walls clamp the centre to ``[lo + r, hi - r]`` and reverse an outward velocity
    scaled by the restitution, as the CUDA sample does; clamping means no step, however
    large, can carry a particle through a wall.
    """
    if mode == REFLECT:
        if x > hi - r:
            x = hi - r
            if v > real(0.0):  # noqa: F821
                v = -e * v
        elif x < lo + r:
            x = lo + r
            if v < real(0.0):  # noqa: F821
                v = -e * v
    elif mode == PERIODIC:
        length = hi - lo
        if x >= hi or x < lo:
            x = x - length * math.floor((x - lo) / length)  # noqa: F821
            if x >= hi:  # rounding can land exactly on hi
                x = lo
    return x, v


@device
def apply_boundaries(i, pos, vel, radius, ip, bc):
    for a in range(3):
        x, v = boundary_axis(pos[a, i], vel[a, i], radius[i], ip[6 + a], ip[9 + a], bc[a], ip[5])
        pos[a, i] = x
        vel[a, i] = v


@kernel
def k_euler(i, pos, vel, force, inv_mass, radius, ip, bc):
    """Explicit (forward) Euler: x += v dt with the old v, then v += a dt."""
    dt = ip[0]
    for a in range(3):
        acc = force[a, i] * inv_mass[i] + ip[1 + a]
        pos[a, i] += vel[a, i] * dt
        vel[a, i] = (vel[a, i] + acc * dt) * ip[4]
    apply_boundaries(i, pos, vel, radius, ip, bc)


@kernel
def k_symplectic_euler(i, pos, vel, force, inv_mass, radius, ip, bc):
    """Symplectic (semi-implicit) Euler: v += a dt, then x += v dt with the new v."""
    dt = ip[0]
    for a in range(3):
        acc = force[a, i] * inv_mass[i] + ip[1 + a]
        vel[a, i] = (vel[a, i] + acc * dt) * ip[4]
        pos[a, i] += vel[a, i] * dt
    apply_boundaries(i, pos, vel, radius, ip, bc)


@kernel
def k_verlet_drift(i, pos, vel, force, inv_mass, radius, ip, bc):
    """Velocity Verlet, first half: v += a dt/2, x += v dt (forces are then recomputed)."""
    dt = ip[0]
    half = dt * real(0.5)  # noqa: F821
    for a in range(3):
        acc = force[a, i] * inv_mass[i] + ip[1 + a]
        vel[a, i] += acc * half
        pos[a, i] += vel[a, i] * dt
    apply_boundaries(i, pos, vel, radius, ip, bc)


@kernel
def k_verlet_drift_predict(i, pos, vel, force, inv_mass, radius, ip, bc, vpred):
    """Velocity Verlet, first half, plus ``vpred = v_n + a_n dt``: the full-step velocity
    predicted to second order, for velocity-dependent forces (dashpot, shear). Using the
    half-step velocity there instead makes strongly damped contacts first-order in dt."""
    k_verlet_drift(i, pos, vel, force, inv_mass, radius, ip, bc)  # noqa: F821 (a kernel is a device function too)
    half = ip[0] * real(0.5)  # noqa: F821
    for a in range(3):
        vpred[a, i] = vel[a, i] + (force[a, i] * inv_mass[i] + ip[1 + a]) * half


@kernel
def k_verlet_kick(i, pos, vel, force, inv_mass, radius, ip, bc):
    """Velocity Verlet, second half: v += a(x_new) dt/2, then the global damping factor."""
    half = ip[0] * real(0.5)  # noqa: F821
    for a in range(3):
        acc = force[a, i] * inv_mass[i] + ip[1 + a]
        vel[a, i] = (vel[a, i] + acc * half) * ip[4]
