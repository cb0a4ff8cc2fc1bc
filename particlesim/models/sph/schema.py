"""The scene sections of the SPH fluid model (``[scene] model = "sph"``): ``[sph]``, the fluid
blocks ``[[fluid]]`` and the inflow ``[[emitters]]`` (docs/sph.md has every key)."""
import numpy as np

from ...scene import _num, boolean, choice, integer, nonneg, positive, unit_interval, vec3, vec4_list


def unit_vec3(v):
    d = vec3(v)
    ln = float(np.linalg.norm(d))
    if ln == 0:
        raise ValueError("must not be the zero vector")
    return d / ln


def number_rows(width, what):
    """A non-empty list of rows of ``width`` numbers each."""
    def check(v):
        if not isinstance(v, list) or not v:
            raise ValueError(f"expected a non-empty list of [{what}] rows")
        out = np.empty((len(v), width))
        for i, row in enumerate(v):
            if not isinstance(row, list) or len(row) != width:
                raise ValueError(f"entry {i}: expected {width} numbers [{what}], got {row!r}")
            try:
                out[i] = [_num(x) for x in row]
            except ValueError as e:
                raise ValueError(f"entry {i}: {e}") from None
        return out
    check.__name__ = f"rows{width}"
    return check


SOLVERS = ("mueller", "wcsph")

SPH = {
    # the solver: Mueller et al. 2003 (density by summation, p = k (rho - rho0), poly6 /
    # spiky / viscosity kernels) or weakly compressible SPH (Tait equation of state,
    # artificial viscosity, cubic spline or Wendland C2)
    "solver": (choice(*SOLVERS), "wcsph"),
    "dims": (integer(2), 3),
    # particle spacing of the fluid lattice (length), required
    "spacing": (positive, None),
    # kernel length: the support radius of the Mueller kernels (default 2.4 x spacing), the
    # smoothing length of the cubic spline (default 1 x spacing) and Wendland C2 (1.5 x), whose
    # support is 2 h
    "h": (positive, None),
    "kernel": (choice("cubic", "wendland"), "cubic"),
    "rest_density": (positive, 1000.0),
    # WCSPH: speed of sound (default 10 x the expected top speed, so that the density
    # varies by about 1 %); Mueller: the stiffness k of p = k (rho - rho0) defaults to c0^2
    "sound_speed": (positive, None),
    "max_velocity": (positive, None),
    "stiffness": (positive, None),
    "gamma": (positive, 7.0),
    "alpha": (nonneg, 0.1),
    "delta": (nonneg, 0.0),
    "density": (choice("continuity", "summation"), "continuity"),
    "integrator": (choice("symplectic", "predictor-corrector"), "symplectic"),
    "cfl": (positive, 0.3),
    "adaptive_dt": (boolean, True),
    # Mueller: dynamic viscosity mu (default: the artificial viscosity of alpha = 0.1)
    "viscosity": (nonneg, None),
    "surface_tension": (nonneg, 0.0),
    "surface_threshold": (nonneg, None),
    # negative pressures clamped to 0 (default: with density by summation, whose free surface
    # is under-dense)
    "clamp_pressure": (boolean, None),
    # viscosity with the boundary: 0 free slip, 1 no slip
    "wall_viscosity": (unit_interval, 0.0),
    # boundary particles: layers (default: enough to fill the kernel support), no particles
    # on the face against gravity unless lid = true; obstacles of boundary particles
    "boundary_layers": (integer(1), None),
    # the boundary particles' volume weights: lattice sites (rho0 dx^d) or Akinci et al. 2012
    # (rho0 / sum_b' W_bb', for a single layer: the default layers become 1)
    "boundary_volume": (choice("lattice", "akinci"), "lattice"),
    "lid": (boolean, False),
    "spheres": (vec4_list, None),
    # glasses: [x, y, z, inner radius, height, wall thickness], base centre at (x, y, z),
    # open towards -gravity
    "glasses": (number_rows(6, "x, y, z, radius, height, thickness"), None),
    "hydrostatic_init": (boolean, False),
    # neighbours: Verlet list skin (length; default 0.1 x the support; 0: the 27-cell loop)
    "skin": (nonneg, None),
    "grid": (choice("sort", "atomic"), "sort"),
    "hash": (choice("linear", "morton"), "linear"),
    "max_per_cell": (integer(1), 64),
    "x_split": (integer(1), 1),
}

ARRAY_SECTIONS = {
    # a block of fluid on the lattice lo + (i + 1/2) spacing inside [lo, hi]
    "fluid": {
        "lo": (vec3, None),
        "hi": (vec3, None),
        "velocity": (vec3, [0.0, 0.0, 0.0]),
    },
    # an inflow: a disc (a line in 2-D) of lattice sites across the nozzle, a layer every
    # spacing / speed seconds, moving along ``direction`` at ``speed``
    "emitters": {
        "center": (vec3, None),
        "direction": (unit_vec3, [0.0, -1.0, 0.0]),
        "radius": (positive, None),
        "speed": (positive, None),
        "start": (nonneg, 0.0),
        "stop": (nonneg, None),
    },
}
