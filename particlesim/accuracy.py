"""Error control: the known error estimates of a run, and time steps chosen from a target.

The linear spring-dashpot contact has a known duration ``t_c`` (:mod:`particlesim.contact`);
the restitution error of every integrator is a function of ``dt / t_c`` alone (measured in
``docs/accuracy.md``). A scene can therefore ask for an accuracy instead of a time step::

    [scene]
    target_dt_over_tc = 0.02     # dt = 0.02 t_c: restitution within about 1 % (velocity Verlet)

When ``target_dt_over_tc`` is given it sets ``dt`` (and overrides ``[scene] dt``); it needs a
``[collisions]`` section with an under-damped contact. :func:`error_estimates` reports the
estimates of a running simulation: ``dt / t_c`` and the largest displacement per step in
particle radii.
"""
import math

import numpy as np

from . import contact
from .scene import SceneError


def particle_mass(scene):
    """The particle mass the scene gives (``mass``, else ``density`` 4/3 pi r^3, density 1 by default)."""
    p = scene["particles"]
    if p["mass"] is not None:
        return float(p["mass"])
    rho = p["density"] if p["density"] is not None else 1.0
    return rho * 4.0 / 3.0 * math.pi * p["radius"] ** 3


def contact_time_of(scene):
    """Contact duration ``t_c`` of two equal particles of the scene (``inf`` without collisions
    or for an over-damped contact); the same formula the Simulation uses for its checks."""
    if not scene.has_collisions:
        return math.inf
    c = scene["collisions"]
    m = particle_mass(scene)
    m_eff = contact.effective_mass(m, m)
    k = c["stiffness"]
    if c["restitution"] is not None:
        eta_eff = 2 * contact.zeta_from_restitution(c["restitution"]) * math.sqrt(m_eff * k)
    else:
        eta_eff = c["damping"] if c["damping"] is not None else 0.0
    return contact.contact_time(k, m_eff, eta_eff)


def time_step(scene):
    """The run's ``dt``: ``target_dt_over_tc * t_c`` when the scene sets a target, else ``[scene] dt``.

    Raises
    ------
    SceneError
        if a target is set but the scene has no contact time (no ``[collisions]``, or an
        over-damped contact).
    """
    s = scene["scene"]
    target = s.get("target_dt_over_tc")
    if target is None:
        return s["dt"]
    if not scene.has_collisions:
        raise SceneError(scene.source, "scene", "target_dt_over_tc",
                         "needs a [collisions] section (the target is a fraction of the contact time)")
    tc = contact_time_of(scene)
    if not math.isfinite(tc):
        raise SceneError(scene.source, "scene", "target_dt_over_tc",
                         "the contact is over-damped (no finite contact time); set dt instead")
    dt = float(target) * tc
    if "dt" in scene.given.get("scene", ()):
        # both given (a --set scene.dt=... on a scene with a target): say which one wins
        import warnings
        warnings.warn(f"{scene.source}: [scene] dt = {s['dt']:g} is not used: target_dt_over_tc = {target:g} "
                      f"sets dt = {dt:.4g} (remove one of them)", UserWarning, stacklevel=2)
    return dt


def error_estimates(sim):
    """Known error estimates of a simulation's current state, as a dict.

    ``dt_over_tc``: the integration (sub)step over the contact time (``0`` without collisions); the restitution
    error follows from it (see ``docs/accuracy.md``).
    ``max_step_over_radius``: the largest ``|v| dt / r`` over the live particles, the
    displacement per step in radii (above ~0.1 contacts can be missed or hit deep).
    """
    h = sim.state.to_host(("vel", "radius"))
    inner = sim.dt / getattr(sim, "substeps", 1)   # the step the integrator takes
    if len(h["radius"]):
        step = float(np.max(np.linalg.norm(h["vel"].astype(np.float64), axis=1) * inner
                            / h["radius"].astype(np.float64)))
    else:
        step = 0.0
    tc = getattr(sim, "contact_time", math.inf)
    return {"dt": sim.dt, "substeps": getattr(sim, "substeps", 1), "contact_time": tc,
            "dt_over_tc": inner / tc if math.isfinite(tc) else 0.0, "max_step_over_radius": step}
