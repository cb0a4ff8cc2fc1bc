"""The scene sections of the position-based fluid model (``[scene] model = "pbf"``): ``[pbf]`` and
the fluid blocks ``[[fluid]]`` (the SPH model's block schema); docs/pbf.md has every key."""
from ...scene import boolean, choice, integer, nonneg, positive, vec4_list
from ..sph.schema import ARRAY_SECTIONS as SPH_ARRAYS

PBF = {
    "dims": (integer(2), 3),
    # particle spacing of the fluid lattice (length), required
    "spacing": (positive, None),
    # support radius of poly6 (density) and spiky (its gradient); default 2.4 x spacing, the
    # SPH model's Mueller default
    "h": (positive, None),
    "rest_density": (positive, 1000.0),
    # constraint iterations per step (each a lambda pass and a position pass)
    "iterations": (integer(1), 4),
    # the constraint's relaxation eps of lambda = -C / (sum |grad C|^2 + eps) (Macklin &
    # Mueller's constraint-force mixing), as a fraction of sum |grad C|^2 inside the rest lattice
    "relaxation": (positive, 1e-3),
    # correct only compression (C = max(rho/rho0 - 1, 0)): the under-dense free surface is not
    # pulled together
    "unilateral": (boolean, True),
    # artificial pressure s_corr = -k (W(r) / W(dq))^n, |dq| = scorr_dq x h (0.1-0.3 in the paper),
    # added to the multipliers in units of the rest lattice's 1 / (N0 sum |grad C|^2), N0 its
    # neighbour count (so k is the compression a full neighbourhood at |dq| stands for, whatever
    # the units of the scene)
    "scorr_k": (nonneg, 0.1),
    "scorr_n": (integer(1), 4),
    "scorr_dq": (positive, 0.2),
    # XSPH viscosity coefficient c (dimensionless)
    "xsph": (nonneg, 0.01),
    # vorticity confinement eps_v (length / time; 0: no confinement pass)
    "vorticity": (nonneg, 0.0),
    # boundary particles (the SPH model's): layers behind each wall (default: enough to fill
    # the support), no particles on the face against gravity unless lid = true; spheres
    "boundary_layers": (integer(1), None),
    "lid": (boolean, False),
    "spheres": (vec4_list, None),
    # neighbours: Verlet list skin (length; default 0.1 x the support; 0: the 27-cell loop)
    "skin": (nonneg, None),
    "grid": (choice("sort", "atomic"), "sort"),
    "hash": (choice("linear", "morton"), "linear"),
    "max_per_cell": (integer(1), 64),
    "x_split": (integer(1), 1),
}

ARRAY_SECTIONS = {"fluid": SPH_ARRAYS["fluid"]}
