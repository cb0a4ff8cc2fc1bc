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
def wall_reflect(x, v, r, lo, hi, mode, e):
    """A reflecting axis: clamp the centre to ``[lo + r, hi - r]`` and reverse an outward
    velocity scaled by the restitution ``e``, as the CUDA sample does; clamping means no step,
    however large, can carry a particle through a wall. ``mode`` is unused (the signature of
    :func:`boundary_axis`).

    Selects, not branches, so the integrators' loops vectorise; a NaN position compares false
    both ways and stays NaN for the finite check."""
    top = hi - r
    bottom = lo + r
    over = x > top
    under = (x < bottom) & (x <= top)
    flip = (over & (v > real(0.0))) | (under & (v < real(0.0)))  # noqa: F821
    x = top if over else x
    x = bottom if under else x
    v = -e * v if flip else v
    return x, v


@device
def wall_periodic(x, v, r, lo, hi, mode, e):
    """A periodic axis: wrap the position into ``[lo, hi)``."""
    if (x >= hi) | (x < lo):
        length = hi - lo
        x = x - length * math.floor((x - lo) / length)  # noqa: F821
        if x >= hi:  # rounding can land exactly on hi
            x = lo
    return x, v


@device
def wall_open(x, v, r, lo, hi, mode, e):
    """An open axis: nothing (particles may leave; the model removes them)."""
    return x, v


@device
def boundary_axis(x, v, r, lo, hi, mode, e):
    """Apply one axis's boundary (``mode``: REFLECT, PERIODIC or OPEN) to position ``x`` and
    velocity ``v`` of a sphere of radius ``r`` (:func:`wall_reflect`, :func:`wall_periodic`)."""
    if mode == REFLECT:
        x, v = wall_reflect(x, v, r, lo, hi, mode, e)  # noqa: F821
    elif mode == PERIODIC:
        x, v = wall_periodic(x, v, r, lo, hi, mode, e)  # noqa: F821
    return x, v


# The walls of each axis, re-bound per scene (Engine.kernel_set: ``wall_x -> wall_reflect``
# and so on from ``[box] boundary``). The run-time mode test of boundary_axis keeps LLVM from
# vectorising an integrator (the drift of 65,536 spheres took 10x the kick); bound, the test
# is gone. Unbound, they fall back to boundary_axis.
@device
def wall_x(x, v, r, lo, hi, mode, e):
    return boundary_axis(x, v, r, lo, hi, mode, e)  # noqa: F821


@device
def wall_y(x, v, r, lo, hi, mode, e):
    return boundary_axis(x, v, r, lo, hi, mode, e)  # noqa: F821


@device
def wall_z(x, v, r, lo, hi, mode, e):
    return boundary_axis(x, v, r, lo, hi, mode, e)  # noqa: F821


@device
def store_walled(i, pos, vel, radius, ip, bc, x0, x1, x2, v0, v1, v2):
    """pos[:, i], vel[:, i] = the new position and velocity ``(x0, x1, x2)``, ``(v0, v1, v2)``
    after the walls of each axis; returns the velocity stored. The integrators compute the new values in registers and store
    once: storing, reloading for the walls and storing again kept LLVM from vectorising them."""
    r = radius[i]
    e = ip[5]
    x0, v0 = wall_x(x0, v0, r, ip[6], ip[9], bc[0], e)  # noqa: F821
    x1, v1 = wall_y(x1, v1, r, ip[7], ip[10], bc[1], e)  # noqa: F821
    x2, v2 = wall_z(x2, v2, r, ip[8], ip[11], bc[2], e)  # noqa: F821
    pos[0, i] = x0
    pos[1, i] = x1
    pos[2, i] = x2
    vel[0, i] = v0
    vel[1, i] = v1
    vel[2, i] = v2
    return v0, v1, v2


@device
def apply_boundaries(i, pos, vel, radius, ip, bc):
    """The walls applied to the stored position and velocity of particle ``i``."""
    store_walled(i, pos, vel, radius, ip, bc, pos[0, i], pos[1, i], pos[2, i], vel[0, i], vel[1, i], vel[2, i])  # noqa: F821


@kernel
def k_euler(i, pos, vel, force, inv_mass, radius, ip, bc):
    """Explicit (forward) Euler: x += v dt with the old v, then v += a dt."""
    dt = ip[0]
    im = inv_mass[i]
    damp = ip[4]
    u0 = vel[0, i]
    u1 = vel[1, i]
    u2 = vel[2, i]
    store_walled(i, pos, vel, radius, ip, bc,  # noqa: F821
                 pos[0, i] + u0 * dt, pos[1, i] + u1 * dt, pos[2, i] + u2 * dt,
                 (u0 + (force[0, i] * im + ip[1]) * dt) * damp,
                 (u1 + (force[1, i] * im + ip[2]) * dt) * damp,
                 (u2 + (force[2, i] * im + ip[3]) * dt) * damp)


@kernel
def k_symplectic_euler(i, pos, vel, force, inv_mass, radius, ip, bc):
    """Symplectic (semi-implicit) Euler: v += a dt, then x += v dt with the new v."""
    dt = ip[0]
    im = inv_mass[i]
    damp = ip[4]
    v0 = (vel[0, i] + (force[0, i] * im + ip[1]) * dt) * damp
    v1 = (vel[1, i] + (force[1, i] * im + ip[2]) * dt) * damp
    v2 = (vel[2, i] + (force[2, i] * im + ip[3]) * dt) * damp
    store_walled(i, pos, vel, radius, ip, bc,  # noqa: F821
                 pos[0, i] + v0 * dt, pos[1, i] + v1 * dt, pos[2, i] + v2 * dt, v0, v1, v2)


@device
def verlet_drift_values(i, pos, vel, force, inv_mass, ip):
    """The first half of velocity Verlet before the walls: (x0, x1, x2, v0, v1, v2) with
    v += a dt/2, x += v dt."""
    dt = ip[0]
    half = dt * real(0.5)  # noqa: F821
    im = inv_mass[i]
    v0 = vel[0, i] + (force[0, i] * im + ip[1]) * half
    v1 = vel[1, i] + (force[1, i] * im + ip[2]) * half
    v2 = vel[2, i] + (force[2, i] * im + ip[3]) * half
    return pos[0, i] + v0 * dt, pos[1, i] + v1 * dt, pos[2, i] + v2 * dt, v0, v1, v2


@kernel
def k_verlet_drift(i, pos, vel, force, inv_mass, radius, ip, bc):
    """Velocity Verlet, first half: v += a dt/2, x += v dt (forces are then recomputed)."""
    x0, x1, x2, v0, v1, v2 = verlet_drift_values(i, pos, vel, force, inv_mass, ip)  # noqa: F821
    store_walled(i, pos, vel, radius, ip, bc, x0, x1, x2, v0, v1, v2)  # noqa: F821


@kernel
def k_verlet_drift_predict(i, pos, vel, force, inv_mass, radius, ip, bc, vpred):
    """Velocity Verlet, first half, plus ``vpred = v_n + a_n dt``: the full-step velocity
    predicted to second order, for velocity-dependent forces (dashpot, shear). Using the
    half-step velocity there instead makes strongly damped contacts first-order in dt."""
    x0, x1, x2, v0, v1, v2 = verlet_drift_values(i, pos, vel, force, inv_mass, ip)  # noqa: F821
    v0, v1, v2 = store_walled(i, pos, vel, radius, ip, bc, x0, x1, x2, v0, v1, v2)  # noqa: F821
    half = ip[0] * real(0.5)  # noqa: F821
    im = inv_mass[i]
    vpred[0, i] = v0 + (force[0, i] * im + ip[1]) * half
    vpred[1, i] = v1 + (force[1, i] * im + ip[2]) * half
    vpred[2, i] = v2 + (force[2, i] * im + ip[3]) * half


@kernel
def k_verlet_kick(i, pos, vel, force, inv_mass, radius, ip, bc):
    """Velocity Verlet, second half: v += a(x_new) dt/2, then the global damping factor."""
    half = ip[0] * real(0.5)  # noqa: F821
    for a in range(3):
        acc = force[a, i] * inv_mass[i] + ip[1 + a]
        vel[a, i] = (vel[a, i] + acc * half) * ip[4]
