"""The ``[boids]`` section: the Reynolds / Vicsek model (``[scene] model = "boids"``)."""
from ...scene import choice, integer, nonneg, positive, unit_interval, vec3, vec3_list, vec4_list

BOIDS = {
    "rules": (choice("reynolds", "vicsek"), "reynolds"),
    "dims": (integer(2), 3),
    "separation_radius": (positive, 1.0),
    "separation_weight": (nonneg, 1.0),
    "alignment_radius": (positive, 2.0),
    "alignment_weight": (nonneg, 1.0),
    "cohesion_radius": (positive, 3.0),
    "cohesion_weight": (nonneg, 1.0),
    "fov": (positive, 270.0),
    "max_speed": (positive, 2.0),
    "min_speed": (nonneg, 0.5),
    "max_force": (positive, 4.0),
    "initial_speed": (nonneg, None),
    "headings": (choice("random", "given"), "random"),
    "min_distance": (positive, None),
    "obstacle_weight": (nonneg, 1.0),
    "lookahead": (nonneg, 1.0),
    "spheres": (vec4_list, None),
    "planes": (vec4_list, None),
    "goal": (vec3, None),
    "path": (vec3_list, None),
    "path_radius": (positive, 1.0),
    "goal_weight": (nonneg, 1.0),
    "bank_gravity": (positive, 9.81),
    "bank_smoothing": (unit_interval, 0.5),
    "world_up": (vec3, [0.0, 0.0, 1.0]),
    "v0": (positive, 0.03),
    "eta": (nonneg, 0.1),
    "vicsek_radius": (positive, 1.0),
    "grid": (choice("sort", "atomic"), "sort"),
    "hash": (choice("linear", "morton"), "linear"),
    "max_per_cell": (integer(1), 16),
    # Verlet list skin (length units); 0: the 27-cell loop at every step; not set: 0.2 x the
    # neighbour radius for Reynolds on the CPU, 0 on CUDA and for Vicsek (see particlesim/neighbour_list.py)
    "skin": (nonneg, None),
    # grid cells per (cutoff + skin) along x: thin x cells make each row's run end within
    # reach of the boid (2.5 cutoffs of candidates per row instead of 3)
    "x_split": (integer(1), 2),
    }
