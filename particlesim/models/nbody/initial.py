"""Initial conditions of the n-body model, drawn with the counter-based generator
(:mod:`particlesim.rng`): they depend on the seed and the body ids only.

Every function returns host float64 arrays ``pos (n, 3)`` (length), ``vel (n, 3)``
(length/time), ``mass (n,)`` and ``ids (n,)`` int64, in the centre-of-mass frame, in
N-body units (G = 1, total mass 1).
"""
import math

import numpy as np

from ... import rng

#: Plummer radii beyond this many scale lengths are redrawn (Aarseth, Henon & Wielen cut the
#: tail so that no body sits absurdly far out; 10 a holds 98.5 % of the mass)
PLUMMER_R_MAX = 10.0
#: draws per body before giving up (each accepts with probability >= 0.5)
_MAX_TRIES = 200


def _redraw(seed, ids, purpose, accept):
    """The first accepted draw of each body: ``accept(u(lane 0), u(lane 1), ...)`` is called with
    a function ``u(lane)`` of the try number's uniforms and returns (ok mask, value);
    try k of body id uses counter step k."""
    out = None
    todo = np.arange(len(ids))
    for k in range(_MAX_TRIES):
        if not len(todo):
            return out
        def u(lane, _k=k, _t=todo):
            return rng.uniform(seed, ids[_t], purpose, _k, lane)
        ok, val = accept(u)
        if out is None:
            out = np.zeros((len(ids),) + val.shape[1:])
        out[todo[ok]] = val[ok]
        todo = todo[~ok]
    raise RuntimeError(f"rejection sampling did not converge for {len(todo)} bodies")


def _directions(u, lane):
    """Isotropic unit vectors (m, 3) from two uniforms."""
    z = 2.0 * u(lane) - 1.0
    phi = 2.0 * math.pi * u(lane + 1)
    s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)


def centre_of_mass_frame(pos, vel, mass):
    """Shift positions and velocities so the centre of mass rests at the origin."""
    m = mass[:, None] / mass.sum()
    return pos - (m * pos).sum(axis=0), vel - (m * vel).sum(axis=0)


def plummer(n, seed, id0=0):
    """A Plummer sphere of n equal bodies (Aarseth, Henon & Wielen 1974, A&A 37, 183): radii
    from the cumulative mass M(r) = r^3 (1 + r^2)^(-3/2), speeds by von Neumann rejection from
    g(q) = q^2 (1 - q^2)^(7/2), q = v / v_esc; scaled to N-body units (lengths by 3 pi / 16,
    velocities by sqrt(16 / (3 pi))), so that E = -1/4 in the limit of many bodies.
    ``id0``: the first id (another sphere of the same seed draws other numbers)."""
    ids = np.arange(id0, id0 + n, dtype=np.int64)

    def radius(u):
        x1 = u(0)
        with np.errstate(divide="ignore"):
            r = 1.0 / np.sqrt(np.maximum(x1, 1e-300) ** (-2.0 / 3.0) - 1.0)
        return (x1 > 0) & (r <= PLUMMER_R_MAX), np.concatenate([r[:, None], _directions(u, 1)], axis=1)

    rd = _redraw(seed, ids, rng.POSITION, radius)
    r = rd[:, 0]
    pos = r[:, None] * rd[:, 1:]

    def speed(u):
        q, x5 = u(0), u(1)
        return 0.1 * x5 < q * q * (1.0 - q * q) ** 3.5, np.concatenate([q[:, None], _directions(u, 2)], axis=1)

    qd = _redraw(seed, ids, rng.VELOCITY, speed)
    v = qd[:, 0] * math.sqrt(2.0) * (1.0 + r * r) ** -0.25
    vel = v[:, None] * qd[:, 1:]
    pos *= 3.0 * math.pi / 16.0
    vel *= math.sqrt(16.0 / (3.0 * math.pi))
    mass = np.full(n, 1.0 / n)
    pos, vel = centre_of_mass_frame(pos, vel, mass)
    return pos, vel, mass, ids


def kepler(eccentricity=0.6):
    """The two-body Kepler orbit: the relative motion q'' = -q / |q|^3 from
    q0 = (1 - e, 0, 0), p0 = (0, sqrt((1 + e) / (1 - e)), 0) (semi-major axis 1, period 2 pi,
    e = 0.6: q0 = (0.4, 0), p0 = (0, 2)), carried by two bodies of mass 1/2 at -q/2 and +q/2
    (G (m1 + m2) = 1; total energy (1/4) (p^2 / 2 - 1 / |q|) = -1/8)."""
    e = float(eccentricity)
    q = np.array([1.0 - e, 0.0, 0.0])
    p = np.array([0.0, math.sqrt((1.0 + e) / (1.0 - e)), 0.0])
    pos = np.stack([-0.5 * q, 0.5 * q])
    vel = np.stack([-0.5 * p, 0.5 * p])
    return pos, vel, np.full(2, 0.5), np.arange(2, dtype=np.int64)


def uniform_sphere(n, seed, radius=1.0):
    """A cold (at rest) homogeneous sphere of n equal bodies (the collapse test; free-fall time
    pi / 2 sqrt(R^3 / 2 G M))."""
    ids = np.arange(n, dtype=np.int64)
    u = lambda lane: rng.uniform(seed, ids, rng.POSITION, 0, lane)  # noqa: E731
    r = radius * np.cbrt(u(0))
    pos = r[:, None] * _directions(u, 1)
    mass = np.full(n, 1.0 / n)
    pos, vel = centre_of_mass_frame(pos, np.zeros_like(pos), mass)
    return pos, vel, mass, ids


def galaxies(n, seed, separation=6.0, speed=0.5, impact=1.0):
    """Two Plummer spheres of mass 1/2 (n // 2 and n - n // 2 bodies; each in virial equilibrium
    at the N-body length scale, velocities scaled by sqrt(1/2)) at x = -+ separation / 2,
    y = -+ impact / 2, approaching along x at relative speed ``speed``."""
    n1 = n // 2
    parts = []
    for k, (m, id0) in enumerate(((n1, 0), (n - n1, n1))):
        pos, vel, mass, ids = plummer(m, seed, id0)
        sign = -1.0 if k == 0 else 1.0
        pos = pos + np.array([sign * separation / 2, sign * impact / 2, 0.0])
        vel = vel * math.sqrt(0.5) + np.array([-sign * speed / 2, 0.0, 0.0])
        parts.append((pos, vel, mass * 0.5, ids))
    pos, vel, mass, ids = (np.concatenate(a) for a in zip(*parts))
    pos, vel = centre_of_mass_frame(pos, vel, mass)
    return pos, vel, mass, ids


def initial_bodies(scene):
    """The host arrays of the scene's first state (see the module docstring)."""
    nb, seed = scene["nbody"], scene["scene"]["seed"]
    init, n = nb["init"], nb["count"]
    if init == "plummer":
        return plummer(n, seed)
    if init == "kepler":
        return kepler(nb["eccentricity"])
    if init == "uniform":
        return uniform_sphere(n, seed, nb["radius"])
    return galaxies(n, seed, nb["separation"], nb["speed"], nb["impact"])
