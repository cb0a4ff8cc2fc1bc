"""The ``[pbd]`` section (``[scene] model = "pbd"``): the body, its constraints and the solver.

Lengths in the scene's units (metres), masses in kg, compliances in m/N (the inverse of a
spring stiffness: 0 is inextensible), times in seconds. docs/pbd.md lists every key.
"""
from ...scene import boolean, choice, integer, nonneg, positive, vec3, vec4_list


def int_list(v):
    """A list of whole numbers (particle indices of the body; negative ones count from the end)."""
    if not isinstance(v, list) or not all(isinstance(x, int) and not isinstance(x, bool) for x in v):
        raise ValueError(f"expected a list of whole numbers (particle indices), got {v!r}")
    return list(v)


def omega(v):
    """The over-relaxation factor, 0 < omega < 2 (Jacobi diverges at 2)."""
    v = positive(v)
    if v >= 2.0:
        raise ValueError(f"must be below 2 (over-relaxation beyond 2 diverges), got {v:g}")
    return v


PBD = {
    # the body: a chain of particles (rope) or a rectangular sheet (cloth)
    "body": (choice("rope", "cloth"), None),
    # rope: `count` particles from `start` to `end` on a straight line; its rest length
    # `length` (default |end - start|) is shared equally by the count - 1 links
    "count": (integer(2), None),
    "start": (vec3, None),
    "end": (vec3, None),
    "length": (positive, None),
    # cloth: nu x nv particles on origin + a/(nu-1) u + b/(nv-1) v, a < nu, b < nv
    "origin": (vec3, None),
    "u": (vec3, None),
    "v": (vec3, None),
    "nu": (integer(2), None),
    "nv": (integer(2), None),
    # pinned particles (inverse mass 0), by index in the body (negative from the end); default:
    # a rope's two ends, a cloth's two corners of its first row (index 0 and nu - 1)
    "pins": (int_list, None),
    # mass of each particle (kg) and its collision radius (default: half the link length)
    "particle_mass": (positive, 0.01),
    "radius": (positive, None),
    # compliance alpha (m/N) of the structural and shear bonds, and of the bending bonds
    # (distance constraints across two links: rope i -- i+2, cloth a -- a+2 and b -- b+2)
    "compliance": (nonneg, 0.0),
    "bend_compliance": (nonneg, 1e-3),
    # which bonds the body has besides the structural ones (default: cloth shear and bending
    # on, a rope's bending off - a hanging chain is perfectly flexible)
    "shear": (boolean, True),
    "bending": (boolean, None),
    # the solver: Jacobi iterations per step and the over-relaxation factor
    "iterations": (integer(1), 10),
    "omega": (omega, 1.5),
    # particle-particle non-penetration (bonded pairs excluded)
    "self_collision": (boolean, True),
    # obstacles: spheres [x, y, z, R], planes [nx, ny, nz, d] (keeps n . x >= d, n normalised)
    "spheres": (vec4_list, None),
    "planes": (vec4_list, None),
    # Coulomb friction coefficient of the planes and spheres (position-based: the tangential
    # displacement of a step is cut by friction x the normal push)
    "friction": (nonneg, 0.0),
    # the neighbour cutoff and MPI halo width (default: max(2 radius + skin, 1.5 x the longest
    # bond)); every bond must stay shorter than it
    "halo": (positive, None),
    "skin": (nonneg, None),
    # initial velocity of every free particle
    "velocity": (vec3, [0.0, 0.0, 0.0]),
}
