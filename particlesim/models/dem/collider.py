"""The DEM collider: one sphere of infinite mass, moved from outside, that the spheres touch.

``[collider]`` (its presence adds it; the compiled step of a scene without one holds no collider
kernel): a sphere of ``radius`` at ``center``, moving steadily at ``velocity`` or moved by
:meth:`DEMModel.move_collider` between steps. A sphere ``k`` (centre ``x``, velocity ``v``, radius
``r``, mass ``m``) closer than ``D = r + R`` to the collider (centre ``c``, velocity ``V``, radius
``R``) feels the pair contact of :mod:`particlesim.models.dem.kernels` with the collider as the
other body, ``r = c - x``, ``d = |r|``, ``n = r/d``, ``v_rel = V - v``::

    F = -k_n (D - d) n + eta v_rel + k_t (v_rel - (v_rel . n) n)

where ``eta`` is the given damping plus ``2 zeta sqrt(m k_n)``, ``zeta`` from a requested
restitution (``contact.zeta_from_restitution``): the pair formula with ``m_eff = m`` (the
collider's mass is infinite), so a sphere bounces off a resting collider with that restitution.
No attraction: ``[collisions] attraction`` is between spheres only. On periodic axes the
displacement is taken to the nearest image of the collider.

Collider parameters ``cp`` (real array, :data:`CL_N` entries, read by :func:`k_collider_force`)::

    [cx, cy, cz, Vx, Vy, Vz, R, k_n, eta, zeta, k_t, keep]

``keep`` is 1 when the kernel adds to a force the pair pass wrote this substep, 0 when it is the
only force (a scene without ``[collisions]``: nobody else writes ``force``).
"""
import math
import warnings

import numpy as np

from ... import contact
from ...backend.registry import kernel
from ...kernels.integrate import PERIODIC  # noqa: F401  (a kernel constant, read by k_collider_force)
from ...scene import SceneError, nonneg, positive, restitution, vec3
from .insertion import OverlapWarning

CL_CX = 0
CL_VX = 3
CL_R = 6
CL_K = 7
CL_ETA = 8
CL_ZETA = 9
CL_KT = 10
CL_KEEP = 11
CL_N = 12

COLLIDER = {
    "center": (vec3, None),
    "radius": (positive, None),
    "velocity": (vec3, [0.0, 0.0, 0.0]),
    "stiffness": (positive, None),
    "restitution": (restitution, None),
    "damping": (nonneg, None),
    "shear": (nonneg, 0.0),
}

COLLIDER_HELP = {
    "center": "centre of the collider sphere at the start (required)",
    "radius": "collider radius (required)",
    "velocity": "steady velocity of the collider (it moves by velocity dt each step)",
    "stiffness": "normal spring k_n of a sphere's contact with the collider (force/length; "
                 "default: `[collisions] stiffness`, required without `[collisions]`)",
    "restitution": "restitution e of a sphere bouncing off the collider: eta = 2 zeta sqrt(m k_n) "
                   "with the sphere's mass m (default: `[collisions]`'s restitution or damping, else 1)",
    "damping": "the dashpot coefficient eta (force/velocity), instead of `restitution`",
    "shear": "tangential dashpot k_t (force/velocity) of the collider contact",
}


def check_collider(sc):
    """The ``[collider]`` cross-checks (SceneError naming file, section and key)."""
    if not has_collider(sc):
        return
    c = sc["collider"]
    for key in ("center", "radius"):
        if c[key] is None:
            raise SceneError(sc.source, "collider", key, "is required")
    if c["restitution"] is not None and c["damping"] is not None:
        raise SceneError(sc.source, "collider", "restitution", "give restitution or damping, not both")
    if c["stiffness"] is None and not sc.has_collisions:
        raise SceneError(sc.source, "collider", "stiffness", "is required without a [collisions] section")


def has_collider(sc):
    """Did the scene give a ``[collider]`` section?"""
    return bool(sc.given.get("collider"))


class Collider:
    """The collider's state (host, float64) and its device parameter array ``cp``.

    ``center``, ``velocity`` (the one the contacts see this step) are (3,) arrays in length and
    length/time; ``steady`` is the scene's ``velocity``, which the collider returns to after a
    :meth:`move_to`. ``keep``: the pair pass writes the force before the collider adds to it.
    """

    def __init__(self, be, dtype, sc, keep):
        c = sc["collider"]
        self.be, self.dtype = be, dtype
        self.center = np.array(c["center"], np.float64)
        self.steady = np.array(c["velocity"], np.float64)
        self.velocity = self.steady.copy()
        self.keep = 1.0 if keep else 0.0
        #: the step until which a :meth:`move_to` velocity holds (-1: none pending)
        self.move_step = -1
        self._move_left = 0.0  # time left of that move's step
        self._constants(sc)
        self.cp = be.asarray(self.parameters(), dtype)

    def retune(self, sc):
        """Take the contact constants and radius of scene ``sc`` (a tunable changed them); the
        position and motion stay."""
        self._constants(sc)
        self.upload()

    def _constants(self, sc):
        c = sc["collider"]
        col = sc["collisions"] if sc.has_collisions else {}
        self.radius = float(c["radius"])
        self.stiffness = float(c["stiffness"] if c["stiffness"] is not None else col["stiffness"])
        if c["restitution"] is None and c["damping"] is None:
            # the spheres' own contact law, unless the collider states its own
            e, eta = col.get("restitution"), col.get("damping")
        else:
            e, eta = c["restitution"], c["damping"]
        self.restitution = None if e is None else float(e)
        self.damping = None if e is not None else float(eta or 0.0)
        self.shear = float(c["shear"])

    def parameters(self):
        """The host ``cp`` array (float64) of the current state."""
        p = np.zeros(CL_N)
        p[CL_CX:CL_CX + 3] = self.center
        p[CL_VX:CL_VX + 3] = self.velocity
        p[CL_R] = self.radius
        p[CL_K] = self.stiffness
        if self.restitution is not None:
            p[CL_ZETA] = contact.zeta_from_restitution(self.restitution)
        else:
            p[CL_ETA] = self.damping
        p[CL_KT] = self.shear
        p[CL_KEEP] = self.keep
        return p

    def upload(self):
        """Write the state into the device array the kernel reads (no new array, no recompile)."""
        self.be.copy_into(self.cp, np.ascontiguousarray(self.parameters(), self.dtype))

    def contact_time(self, mass):
        """Duration of a contact of a sphere of ``mass`` with the collider (m_eff = mass)."""
        k = self.stiffness
        eta = (contact.damping_from_restitution(self.restitution, k, mass) if self.restitution is not None
               else self.damping)
        return contact.contact_time(k, mass, eta)

    def settle(self, step):
        """At the start of each (sub)step of step ``step``: a :meth:`move_to` of an earlier step
        is over, and the steady velocity holds again (before this step's first force)."""
        if self.move_step >= 0 and step > self.move_step:
            self.velocity = self.steady.copy()
            self.move_step = -1
            self.upload()

    def advance(self, dt):
        """Move by ``velocity * dt`` (one substep of ``dt``)."""
        if self.move_step >= 0:
            self._move_left -= dt
        if np.any(self.velocity):
            self.center = self.center + self.velocity * dt
            self.upload()

    def move_to(self, center, step, dt):
        """Travel to ``center`` during step ``step`` (of length ``dt``): the contacts see the
        velocity ``(center - current) / dt`` for that step, then the steady velocity again."""
        target = np.asarray(center, np.float64).reshape(-1)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise ValueError(f"collider center: expected 3 finite numbers, got {center!r}")
        self.velocity = (target - self.center) / dt
        self.move_step = step
        self._move_left = dt
        self.upload()

    @property
    def destination(self):
        """Where the collider will be at the end of a pending :meth:`move_to` step (its centre
        when none is pending): what a viewer draws while paused."""
        if self.move_step < 0:
            return self.center.copy()
        return self.center + self.velocity * self._move_left

    def state_array(self):
        """``[center (3), velocity (3), steady (3), move_step, time left of the move]`` for checkpoints."""
        return np.concatenate([self.center, self.velocity, self.steady, [self.move_step, self._move_left]])

    def restore(self, a):
        a = np.asarray(a, np.float64)
        self.center, self.velocity, self.steady = a[0:3].copy(), a[3:6].copy(), a[6:9].copy()
        self.move_step, self._move_left = int(a[9]), float(a[10])
        self.upload()

    def warn_overlaps(self, source, pos, radius):
        """Warn (:class:`OverlapWarning`) when spheres of the start (host ``pos`` (n, 3),
        ``radius`` (n,)) overlap the collider: its spring releases that energy in the first steps."""
        d = np.linalg.norm(np.asarray(pos, np.float64) - self.center, axis=1)
        ov = np.asarray(radius, np.float64) + self.radius - d
        k = int(np.count_nonzero(ov > 0))
        if k:
            warnings.warn(f"{source}: {k} spheres overlap the [collider] at the start (deepest "
                          f"{float(ov.max()):.3g} length units); its contact pushes them out in the first "
                          "steps", OverlapWarning, stacklevel=4)

    def energy(self, pos, radius, box):
        """Spring energy k_n (D - d)^2 / 2 of the spheres touching the collider (host arrays
        ``pos`` (n, 3), ``radius`` (n,); the scene's ``box``: nearest images on periodic axes)."""
        r = self.center - np.asarray(pos, np.float64)
        length = np.asarray(box["hi"], np.float64) - np.asarray(box["lo"], np.float64)
        periodic = np.array([b == "periodic" for b in box["boundary"]])
        r = np.where(periodic, r - length * np.round(r / length), r)
        d = np.linalg.norm(r, axis=1)
        ov = np.maximum(0.0, np.asarray(radius, np.float64) + self.radius - d)
        return float(0.5 * self.stiffness * np.sum(ov * ov))


@kernel
def k_collider_force(i, pos, vel, radius, inv_mass, cp, ip, bc, force):
    """force[:, i] = keep * force[:, i] + the collider's contact force on sphere i (module
    docstring); ``ip``/``bc``: the integrator's box (periodic axes take the nearest image)."""
    rx = cp[0] - pos[0, i]
    ry = cp[1] - pos[1, i]
    rz = cp[2] - pos[2, i]
    if bc[0] == PERIODIC:
        rx = min_image(rx, ip[9] - ip[6], 1)  # noqa: F821
    if bc[1] == PERIODIC:
        ry = min_image(ry, ip[10] - ip[7], 1)  # noqa: F821
    if bc[2] == PERIODIC:
        rz = min_image(rz, ip[11] - ip[8], 1)  # noqa: F821
    keep = cp[11]
    fx = force[0, i] * keep
    fy = force[1, i] * keep
    fz = force[2, i] * keep
    dd = radius[i] + cp[6]
    r2 = rx * rx + ry * ry + rz * rz
    if r2 < dd * dd:
        vx = cp[3] - vel[0, i]
        vy = cp[4] - vel[1, i]
        vz = cp[5] - vel[2, i]
        kn = cp[7]
        eta = cp[8]
        im = inv_mass[i]
        if im > real(0.0):  # noqa: F821  (a fixed sphere, inv_mass 0, has no finite m_eff)
            eta += cp[9] * real(2.0) * math.sqrt(kn / im)  # noqa: F821
        # the pair law; a centre on the collider's is pushed along -z, deterministically
        z = real(0.0)  # noqa: F821
        nx, ny, nz, a, b = contact_law(rx, ry, rz, r2, dd, vx, vy, vz, kn, cp[10], eta, z, z,  # noqa: F821
                                       real(-1.0))  # noqa: F821
        fx += a * nx + b * vx
        fy += a * ny + b * vy
        fz += a * nz + b * vz
    force[0, i] = fx
    force[1, i] = fy
    force[2, i] = fz
