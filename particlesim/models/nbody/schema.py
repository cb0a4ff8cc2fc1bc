"""The ``[nbody]`` scene section and its cross-checks.

Units are N-body units (G = 1; the Plummer sphere has M = 1 and E = -1/4).
"""
import numpy as np

from ...scene import SceneError, choice, integer, nonneg, positive

INITS = ("plummer", "kepler", "uniform", "galaxies")
INTEGRATORS = ("leapfrog", "yoshida4")

SECTION = {
    # initial conditions: a Plummer sphere, the two-body Kepler orbit, a cold uniform sphere,
    # two Plummer spheres on a collision course
    "init": (choice(*INITS), "plummer"),
    # bodies (kepler: 2, and only 2)
    "count": (integer(1), None),
    # Plummer softening length eps (length); 0: Newton's point masses
    "softening": (nonneg, 0.01),
    # kick-drift-kick leapfrog (2nd order) or Yoshida's 4th-order composition of it
    "integrator": (choice(*INTEGRATORS), "leapfrog"),
    # "native": sums in the run's float type; "float64": float64 sums of a float32 state
    "accumulate": (choice("native", "float64"), "native"),
    # kepler: the eccentricity (q0 = (1 - e, 0), p0 = (0, sqrt((1 + e) / (1 - e))))
    "eccentricity": (nonneg, 0.6),
    # uniform: the sphere's radius (length)
    "radius": (positive, 1.0),
    # galaxies: centre distance along x (length), relative approach speed along x
    # (length/time) and impact parameter along y (length)
    "separation": (positive, 6.0),
    "speed": (nonneg, 0.5),
    "impact": (nonneg, 1.0),
}

DEFAULT_COUNT = {"plummer": 1024, "kepler": 2, "uniform": 1024, "galaxies": 2048}


def check_nbody(sc):
    """Cross-checks of ``[nbody]`` against the core sections (raise SceneError); fills in the
    default count of the chosen initial condition."""
    src, nb, s = sc.source, sc["nbody"], sc["scene"]
    if np.any(s["gravity"]):
        raise SceneError(src, "scene", "gravity", "must be zero for the n-body model (bodies attract "
                                                  "each other; there is no uniform field)")
    if any(b != "open" for b in sc["box"]["boundary"]):
        raise SceneError(src, "box", "boundary", "must be 'open' for the n-body model (gravity in open "
                                                 "space; the box only sets the MPI slab decomposition)")
    init = nb["init"]
    if nb["count"] is None:
        nb["count"] = DEFAULT_COUNT[init]
    if init == "kepler" and nb["count"] != 2:
        raise SceneError(src, "nbody", "count", f"is {nb['count']}, but the Kepler orbit has 2 bodies")
    if init == "galaxies" and nb["count"] < 2:
        raise SceneError(src, "nbody", "count", "must be at least 2 (one body per sphere)")
    if init == "kepler" and not nb["eccentricity"] < 1:
        raise SceneError(src, "nbody", "eccentricity", f"must be below 1 for a bound orbit, got "
                                                       f"{nb['eccentricity']:g}")
    if nb["accumulate"] == "float64" and s["precision"] == "float64":
        nb["accumulate"] = "native"  # the same thing
