"""Validation problems with known answers, shared by the benchmark suite and tests/test_accuracy.py.

Every case builds an ordinary scene and runs the ordinary :class:`~particlesim.Simulation`
(grid, DEM pair force, integrators): what is measured is the code users run.

``two_spheres``
    head-on collision of two equal spheres with a requested restitution ``e``; the measured
    rebound ``e = (v_1 - v_0) / (2 v)`` is compared with ``e``.
``harmonic_chain``
    three spheres on a line, the outer two fixed (``inv_mass = 0``), the middle one displaced
    by ``x0`` while overlapping both neighbours. With no damping the net force is exactly
    ``-2 k x`` as long as ``|x| < 2 r - a`` (both contacts stay closed), so the middle sphere
    is a harmonic oscillator with ``omega^2 = 2 k / m``: ``x(t) = x0 cos(omega t)``.
    No contact opens or closes, so the integrators show their textbook orders.
``cube_shaken``
    the built-in ``cube`` scene, N spheres on the jittered lattice, started with a
    deterministic random velocity field so that contacts form and break within a short
    simulated time (used for float32 against float64).
``brute_force_pair_forces``
    an O(N^2) reference of the DEM pair force (numba ``njit``, every pair), to check and time
    the grid against.
"""
import math
import tomllib
from importlib import resources

import numba
import numpy as np

from .. import contact, rng
from ..scene import _apply_override, load_scene, validate
from ..simulation import Simulation

INTEGRATORS = ("euler", "symplectic-euler", "velocity-verlet")


# -- two-sphere head-on contact -------------------------------------------------------------

def two_spheres(e, dt_over_tc, integrator="velocity-verlet", v=0.5, r=0.1, k=1e4, m=1.0, gap=0.0123,
                precision="float64"):
    """Scene and step count for a head-on collision at closing speed ``2 v``.

    The surfaces start ``gap`` apart; the run lasts until ``1.5 t_c`` after the ideal contact
    ends, so the pair has separated and flies apart at constant speed.
    Returns ``(scene, steps, t_c)``.
    """
    m_eff = m / 2
    zeta = contact.zeta_from_restitution(e)
    tc = contact.contact_time(k, m_eff, 2 * zeta * math.sqrt(m_eff * k))
    dt = tc * dt_over_tc
    steps = int(math.ceil((gap / (2 * v) + 2.5 * tc) / dt))
    x = r + gap / 2
    raw = {
        "scene": {"dt": dt, "steps": steps, "precision": precision, "integrator": integrator,
                  "max_dt_fraction": 1.0, "check_every": 100000},
        "box": {"lo": [-1, -1, -1], "hi": [1, 1, 1], "boundary": "open"},
        "particles": {"init": "explicit", "radius": r, "mass": m,
                      "positions": [[-x, 0, 0], [x, 0, 0]], "velocities": [[v, 0, 0], [-v, 0, 0]]},
        "collisions": {"stiffness": k, "restitution": e},
    }
    return validate(raw, "<two spheres>"), steps, tc


def measured_restitution(sim, v=0.5):
    vel = sim.host_state()["vel"]
    return float((vel[1, 0] - vel[0, 0]) / (2 * v))


def restitution_error(e, dt_over_tc, integrator, backend="cpu"):
    """Relative restitution error ``|e_measured - e| / e`` of one head-on collision, and the sim."""
    scene, steps, _ = two_spheres(e, dt_over_tc, integrator)
    sim = Simulation(scene, backend=backend)
    sim.step(steps)
    return abs(measured_restitution(sim) - e) / e, sim, steps


# -- harmonic oscillator from overlapping spheres ---------------------------------------------

HARMONIC = {"r": 0.1, "a": 0.15, "x0": 0.02, "k": 1e4, "m": 1.0}


def harmonic_omega(k=HARMONIC["k"], m=HARMONIC["m"]):
    return math.sqrt(2 * k / m)


def harmonic_chain(integrator, dt, steps, precision="float64"):
    """The three-sphere oscillator (see the module docstring); returns a Simulation at t = 0."""
    h = HARMONIC
    r, a, x0, k, m = h["r"], h["a"], h["x0"], h["k"], h["m"]
    assert x0 < 2 * r - a, "both contacts must stay closed"
    raw = {
        "scene": {"dt": dt, "steps": steps, "precision": precision, "integrator": integrator,
                  "max_dt_fraction": 1.0, "check_every": 1 << 30},
        "box": {"lo": [-1, -1, -1], "hi": [1, 1, 1], "boundary": "open"},
        "particles": {"init": "explicit", "radius": r, "mass": m,
                      "positions": [[x0, 0, 0], [-a, 0, 0], [a, 0, 0]]},
        "collisions": {"stiffness": k, "damping": 0.0},
    }
    sim = Simulation(validate(raw, "<harmonic chain>"))
    st = sim.state.to_host()
    st["inv_mass"] = np.array([1.0 / m, 0.0, 0.0])   # the outer spheres are fixed
    sim.state.set(3, **st)
    sim.compute_forces()      # Verlet's first drift needs the initial force
    return sim


def harmonic_state(sim):
    """(x, v) of the moving sphere."""
    h = sim.host_state(("pos", "vel"))
    return float(h["pos"][0, 0]), float(h["vel"][0, 0])


def harmonic_energy(x, v, k=HARMONIC["k"], m=HARMONIC["m"]):
    """0.5 m v^2 + k x^2 (both springs, measured from equilibrium)."""
    return 0.5 * m * v * v + k * x * x


def harmonic_errors(sim, t):
    """Phase-space error ``|(x, v/omega) - exact| / x0`` and relative energy change at time ``t``."""
    x0, w = HARMONIC["x0"], harmonic_omega()
    x, v = harmonic_state(sim)
    xe, ve = x0 * math.cos(w * t), -x0 * w * math.sin(w * t)
    err = math.hypot(x - xe, (v - ve) / w) / x0
    e0 = harmonic_energy(x0, 0.0)
    return err, (harmonic_energy(x, v) - e0) / e0


def harmonic_run(integrator, steps_per_period, periods=2.125, precision="float64"):
    """Integrate ``periods`` periods with ``steps_per_period`` steps each; returns
    ``(error, relative energy change, steps, sim)``.

    The default end time is not a whole number of periods on purpose: symplectic Euler is a
    first-order map conjugate to a second-order one, and at whole periods its O(dt) error
    cancels (it would show order 2 there). Make ``steps_per_period * periods`` an integer."""
    period = 2 * math.pi / harmonic_omega()
    dt = period / steps_per_period
    steps = int(round(periods * steps_per_period))
    sim = harmonic_chain(integrator, dt, steps, precision)
    sim.step(steps)
    err, de = harmonic_errors(sim, steps * dt)
    return err, de, steps, sim


# -- the cube scene, shaken -------------------------------------------------------------------

def cube_shaken(n, precision, dt, speed=0.02, integrator="velocity-verlet", overrides=()):
    """The built-in cube scene with ``n`` spheres and a random initial velocity field of rms
    ``speed`` per axis (counter-based RNG, the same for every precision and dt)."""
    scene = load_scene("cube", [f"particles.count={n}", f"scene.precision='{precision}'", f"scene.dt={dt}",
                                "scene.max_dt_fraction=1.0", f"scene.integrator='{integrator}'",
                                "scene.check_every=1000000", *overrides])
    sim = Simulation(scene)
    st = sim.state.to_host()
    ids = st["id"]
    st["vel"] = speed * np.stack([rng.normal(scene["scene"]["seed"], ids, rng.VELOCITY, lane=a)
                                  for a in range(3)], axis=1)
    sim.state.set(sim.n, **st)
    if integrator == "velocity-verlet":
        sim.compute_forces()
    return sim


def rms_position_error(pos, ref, radius):
    """Root-mean-square distance between matching particles, in radii."""
    d = np.asarray(pos, np.float64) - np.asarray(ref, np.float64)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))) / radius)


# -- O(N^2) reference pair force --------------------------------------------------------------

@numba.njit(parallel=True, cache=False)
def _brute_dem(pos, vel, radius, inv_mass, k, eta0, zeta, kt, katt, force):
    n = pos.shape[1]
    for i in numba.prange(n):
        fx = 0.0
        fy = 0.0
        fz = 0.0
        for j in range(n):
            if j == i:
                continue
            rx = pos[0, j] - pos[0, i]
            ry = pos[1, j] - pos[1, i]
            rz = pos[2, j] - pos[2, i]
            r2 = rx * rx + ry * ry + rz * rz
            dd = radius[i] + radius[j]
            if r2 >= dd * dd:
                continue
            d = math.sqrt(r2)
            if d > 0.0:
                nx, ny, nz = rx / d, ry / d, rz / d
            else:
                nx, ny, nz = (1.0 if j > i else -1.0), 0.0, 0.0
            vx = vel[0, j] - vel[0, i]
            vy = vel[1, j] - vel[1, i]
            vz = vel[2, j] - vel[2, i]
            vn = vx * nx + vy * ny + vz * nz
            m_eff = 1.0 / (inv_mass[i] + inv_mass[j])
            eta = eta0 + zeta * 2.0 * math.sqrt(m_eff * k)
            spring = -k * (dd - d)
            fx += spring * nx + eta * vx + kt * (vx - vn * nx) + katt * rx
            fy += spring * ny + eta * vy + kt * (vy - vn * ny) + katt * ry
            fz += spring * nz + eta * vz + kt * (vz - vn * nz) + katt * rz
        force[0, i] = fx
        force[1, i] = fy
        force[2, i] = fz


def brute_force_pair_forces(sim, vel=None):
    """The DEM pair forces of a non-periodic scene by visiting every pair (float64, shape (3, n)).

    ``vel``: host velocities (3, n) the dashpot sees (default: the state's)."""
    box = sim.scene["box"]
    if any(b == "periodic" for b in box["boundary"]):
        raise ValueError("the brute-force reference has no minimum image: use a non-periodic scene")
    n = sim.n
    be = sim.be
    pos = np.ascontiguousarray(be.to_host(sim.state["pos"])[:, :n], np.float64)
    v = vel if vel is not None else be.to_host(sim.state["vel"])[:, :n]
    v = np.ascontiguousarray(v, np.float64)
    rad = np.ascontiguousarray(be.to_host(sim.state["radius"])[:n], np.float64)
    im = np.ascontiguousarray(be.to_host(sim.state["inv_mass"])[:n], np.float64)
    k, eta0, zeta, kt, katt = (float(x) for x in be.to_host(sim.mp)[:5])
    out = np.zeros((3, n))
    _brute_dem(pos, v, rad, im, k, eta0, zeta, kt, katt, out)
    return out


def scene_without_collisions(name, overrides=()):
    """A built-in scene with its ``[collisions]`` section removed (free particles: gravity,
    walls, integrator only); ``overrides`` as for :func:`~particlesim.load_scene`."""
    text = (resources.files("particlesim") / "scenes" / f"{name}.toml").read_text()
    raw = tomllib.loads(text)
    raw.pop("collisions", None)
    for ov in overrides:
        _apply_override(raw, ov)
    return validate(raw, f"<built-in {name} without [collisions]>", text)
