"""The scene-key tables of ``docs/user-guide.md``, generated from the schemas.

``python -m particlesim.docs_keys`` rewrites every block of the user guide between the marker
lines::

    <!-- generated-keys: SPEC -->
    ...
    <!-- end generated-keys -->

``SPEC`` names the sections a block holds, separated by spaces: a core section (``scene``,
``box``, ``output``, ``mpi``, ``render``), a model section (``particles``, ``boids``,
``emitters@reeves`` where two models declare sections of one name with different keys), a
whole model (``model:reeves``: all its sections) or ``*``: every section no other block names,
so that a model added to ``particlesim/models/`` (its package registers itself) appears at the
next regeneration without an edit here. ``python -m particlesim.docs_keys --check`` reports,
and exits 1, when the file is out of date (``tests/test_docs_keys.py`` runs the same check).

Each table row is a key with the type its checker accepts, its default (blank: not set; the
model computes it or requires it) and its meaning, from the first of: a module-level
``HELP = {key: text}`` or ``<NAME>_HELP`` dict beside the schema (all its keys the schema's, as
``particlesim/models/particles.py`` has), the comment written above the key in the schema's
source (or after it on the same line), and :data:`HELP` below. Keys with none say where the
model's own page describes them.
"""
import argparse
import ast
import inspect
import io
import math
import re
import sys
import tokenize
from pathlib import Path

import numpy as np

BEGIN = "<!-- generated-keys: "
END = "<!-- end generated-keys -->"
CORE = ("scene", "box", "output", "mpi", "render")

#: meanings of the keys whose schema has no comment: "section.key" -> text (markdown)
HELP = {
    # [scene]
    "scene.name": "label, shown in the run summary",
    "scene.model": "the model that runs the scene (its sections follow below)",
    "scene.description": "one line, listed by `particlesim scenes`",
    "scene.dt": "time step",
    "scene.steps": "steps `particlesim run` takes (`--steps`, `--time` override)",
    "scene.precision": "float type of the state and the kernels",
    "scene.integrator": "time integrator of `dem` (the other models have their own step, e.g. boids: "
                        "symplectic Euler)",
    "scene.gravity": "uniform acceleration",
    "scene.global_damping": "drag rate gamma (1/time): `v *= exp(-gamma dt)` each step",
    "scene.seed": "seed of the counter-based random numbers (`particlesim/rng.py`)",
    "scene.max_dt_fraction": "warn when dt / substeps exceeds this fraction of the contact time t_c",
    "scene.target_dt_over_tc": "instead of `dt`: the step as a fraction of the contact time t_c "
                               "(needs `[collisions]`; see `docs/accuracy.md`)",
    "scene.substeps": "substeps per step, or `\"auto\"`: enough that each is below `max_dt_fraction` t_c",
    "scene.check_every": "NaN/Inf, energy and displacement checks every K steps",
    "scene.energy_growth_limit": "an energy blow-up: the total energy grew by this factor between two "
                                 "checks in a scene with no energy source",
    # [box]
    "box.lo": "lower corner",
    "box.hi": "upper corner",
    "box.boundary": "per axis (or one for all): `reflect` walls, `periodic`, `open`",
    "box.wall_restitution": "normal velocity kept at a reflecting wall",
    # [output]
    "output.path": "trajectory file (H5MD); not set: no output unless `--out`",
    "output.every": "a frame every K steps",
    # [mpi] (docs/mpi.md)
    "mpi.axis": "slab axis, or the longest (ties: z, then y)",
    "mpi.skin": "extra halo width (length) beyond the cutoff; adds ghost layers",
    "mpi.balance": "balance the initial slabs and every `balance_every` steps",
    "mpi.balance_every": "steps between balance checks (0: only at the start)",
    "mpi.balance_threshold": "rebalance when max/average of the per-rank counts exceeds it",
    "mpi.balance_iterations": "iterations of the bounded shift per balance",
    "mpi.threads": "numba threads per rank (0: the cores of the node shared by its ranks)",
    # [render] (docs/rendering.md)
    "render.every": "draw a picture every K steps during `particlesim run`",
    "render.frames": "directory of those pictures (`frame_<step>.png`)",
    "render.movie": "assemble them into this `.gif` / `.mp4`",
    "render.fps": "frames per second of the movie (default 10)",
    "render.width": "image width, pixels (default 800)",
    "render.height": "image height, pixels (default 600)",
    "render.camera": "projection (default perspective)",
    "render.eye": "camera position (default: a three-quarter view from above)",
    "render.look_at": "point the camera looks at (default: the box centre)",
    "render.up": "up direction of the picture (default: against gravity)",
    "render.fov": "vertical field of view, degrees (perspective; default 35)",
    "render.view_height": "world height shown (orthographic)",
    "render.footprint": "blob shape of a particle",
    "render.exposure": "brightness factor, or `\"auto\"` (see `docs/rendering.md`, *Tone mapping*)",
    "render.gain": "brightness gain after tone mapping",
    # [collisions] (DEM; its presence turns contacts on)
    "collisions.stiffness": "normal spring k_n (force/length, *required*)",
    "collisions.restitution": "target restitution e: the dashpot eta = 2 zeta sqrt(m_eff k_n), "
                              "zeta = -ln e / sqrt(pi^2 + ln^2 e), per pair (or give `damping`)",
    "collisions.damping": "the dashpot coefficient eta (force/velocity), instead of `restitution`",
    "collisions.shear": "tangential dashpot k_t (force/velocity)",
    "collisions.attraction": "k_att (force/length), pulls touching spheres together",
    "collisions.grid": "grid build: counting sort, or atomic slots (bitwise the same forces)",
    "collisions.hash": "cell numbering: row-major, or Z-order (Morton)",
    "collisions.max_per_cell": "initial slots per cell of the atomic build (it regrows)",
    # [boids] (docs/boids.md has the formulas)
    "boids.rules": "Reynolds' flocking rules, or the Vicsek (1995) model",
    "boids.dims": "2: motion in the xy plane; 3: in space",
    "boids.separation_radius": "Reynolds: neighbours closer than this push the boid away",
    "boids.separation_weight": "Reynolds: weight of the separation urge",
    "boids.alignment_radius": "Reynolds: neighbours closer than this align its velocity with theirs",
    "boids.alignment_weight": "Reynolds: weight of the alignment urge",
    "boids.cohesion_radius": "Reynolds: neighbours closer than this pull it to their centre",
    "boids.cohesion_weight": "Reynolds: weight of the cohesion urge",
    "boids.fov": "Reynolds: field of view, degrees (neighbours behind it are not seen)",
    "boids.max_speed": "Reynolds: speed limit",
    "boids.min_speed": "Reynolds: slowest speed (boids do not hover)",
    "boids.max_force": "Reynolds: acceleration budget, spent on the urges in priority order",
    "boids.initial_speed": "start speed (default: the mean of `min_speed` and `max_speed`; Vicsek: `v0`)",
    "boids.headings": "start headings: random, or along the `[particles] velocities` given",
    "boids.min_distance": "the `close_pairs` observable counts the pairs closer than this (default 2 r)",
    "boids.obstacle_weight": "Reynolds: weight of obstacle avoidance",
    "boids.lookahead": "Reynolds: obstacles are looked for this far ahead in time (look-ahead "
                       "distance = lookahead x speed)",
    "boids.spheres": "sphere obstacles `[[x, y, z, radius], ...]`",
    "boids.planes": "plane obstacles `[[nx, ny, nz, d], ...]`: the plane n . x = d, boids kept on the "
                    "side n . x > d",
    "boids.goal": "a point the flock steers to",
    "boids.path": "waypoints `[[x, y, z], ...]` followed in turn",
    "boids.path_radius": "a waypoint counts as reached within this distance",
    "boids.goal_weight": "weight of goal and path seeking",
    "boids.bank_gravity": "banking: the gravity g of the banked up vector `normalize(g W + a_lat)` "
                          "(W: `world_up`, a_lat: the sideways acceleration)",
    "boids.bank_smoothing": "banking: the fraction by which `up` relaxes toward the banked up vector each step",
    "boids.world_up": "the up direction of banking and of the local frames",
    "boids.v0": "Vicsek: the constant speed",
    "boids.eta": "Vicsek: noise amplitude: each step a heading turns by a uniform angle in "
                 "[-eta/2, eta/2] away from the mean heading of its neighbours (0: none; 2 pi: "
                 "independent headings)",
    "boids.vicsek_radius": "Vicsek: neighbours within this distance are averaged",
    "boids.grid": "grid build: counting sort, or atomic slots",
    "boids.hash": "cell numbering: row-major, or Z-order (Morton)",
    "boids.max_per_cell": "initial slots per cell of the atomic build (it regrows)",
    # [attributes] (Reeves)
    "attributes.use": "optional attributes to allocate and compute; `pos`, `vel`, `id`, `age`, "
                      "`lifetime`, `group` always exist",
    "attributes.user": "names of user-defined scalar attributes (written to trajectories by name)",
    "attributes.capacity": "initial particle capacity (grows by doubling)",
    # [[emitters]] (Reeves; docs/reeves.md)
    "emitters@reeves.name": "name, used by `[[division]]` (default `emitterK`)",
    "emitters@reeves.shape": "where births happen",
    "emitters@reeves.center": "shape centre, cone apex, line start; for division children an offset "
                              "from the parent",
    "emitters@reeves.normal": "disc normal, cone axis; the shape normal of point, box and line",
    "emitters@reeves.radius": "sphere and disc radius; cone base radius",
    "emitters@reeves.height": "cone height",
    "emitters@reeves.extent": "box side lengths",
    "emitters@reeves.end": "line end point (*required* for `line`)",
    "emitters@reeves.surface": "sphere: births on the surface instead of in the volume",
    "emitters@reeves.rate_mean": "births per step: `N = mean + Rand[-1, 1] variance`",
    "emitters@reeves.rate_variance": "spread of the births per step",
    "emitters@reeves.per_area": "rates are per unit shape area",
    "emitters@reeves.start": "active from this time",
    "emitters@reeves.stop": "active until this time (not set: forever)",
    "emitters@reeves.direction": "a vector, or `\"normal\"`: the shape normal at the birth point",
    "emitters@reeves.cone_angle": "half angle of the directions around `direction`, degrees",
    "emitters@reeves.speed_mean": "birth speed: mean",
    "emitters@reeves.speed_spread": "birth speed: spread (uniform half width, or normal sigma)",
    "emitters@reeves.speed_dist": "birth speed: distribution of the spread",
    "emitters@reeves.speed_min": "birth speed: clamped below",
    "emitters@reeves.speed_max": "birth speed: clamped above (not set: no limit)",
    "emitters@reeves.lifetime_mean": "lifetime (time): mean",
    "emitters@reeves.lifetime_spread": "lifetime: spread",
    "emitters@reeves.lifetime_dist": "lifetime: distribution of the spread",
    "emitters@reeves.lifetime_min": "lifetime: clamped below",
    "emitters@reeves.lifetime_max": "lifetime: clamped above (not set: no limit)",
    "emitters@reeves.color_mean": "birth colour (linear RGB): mean",
    "emitters@reeves.color_spread": "birth colour: spread (one for r, g, b, or three)",
    "emitters@reeves.color_dist": "birth colour: distribution of the spread",
    "emitters@reeves.color_min": "birth colour: clamped below",
    "emitters@reeves.color_max": "birth colour: clamped above",
    "emitters@reeves.alpha_mean": "birth alpha (opacity): mean",
    "emitters@reeves.alpha_spread": "birth alpha: spread",
    "emitters@reeves.alpha_dist": "birth alpha: distribution of the spread",
    "emitters@reeves.alpha_min": "birth alpha: clamped below",
    "emitters@reeves.alpha_max": "birth alpha: clamped above",
    "emitters@reeves.size_mean": "birth size (radius, length): mean",
    "emitters@reeves.size_spread": "birth size: spread",
    "emitters@reeves.size_dist": "birth size: distribution of the spread",
    "emitters@reeves.size_min": "birth size: clamped below",
    "emitters@reeves.size_max": "birth size: clamped above (not set: no limit)",
    "emitters@reeves.particle_shape": "how the renderer draws the particles",
    "emitters@reeves.velocity": "emitter velocity, added to each birth's",
    "emitters@reeves.inherit_velocity": "division children: fraction of the parent's velocity added",
    "emitters@reeves.inherit_color": "division children take the parent's colour",
    "emitters@reeves.inherit_alpha": "division children take the parent's alpha",
    "emitters@reeves.inherit_size": "division children take the parent's size",
    "emitters@reeves.inherit_user": "division children take the parent's user attributes",
    "emitters@reeves.color_rate": "colour change per unit time `[dr, dg, db]`",
    "emitters@reeves.alpha_rate": "alpha change per unit time",
    "emitters@reeves.size_rate": "size change per unit time",
    "emitters@reeves.color_ramp": "colour as a piecewise-linear function of age / lifetime",
    "emitters@reeves.alpha_ramp": "alpha as a piecewise-linear function of age / lifetime",
    "emitters@reeves.size_ramp": "size as a piecewise-linear function of age / lifetime",
    "emitters@reeves.distance_center": "colour by distance: `near + (far - near) min(1, |x - c| / R)` "
                                       "from this centre c",
    "emitters@reeves.distance_radius": "colour by distance: the radius R",
    "emitters@reeves.color_near": "colour by distance: the colour at the centre",
    "emitters@reeves.color_far": "colour by distance: the colour at R and beyond",
    "emitters@reeves.user_mean": "user attributes at birth: `{name = mean}`",
    "emitters@reeves.user_spread": "user attributes at birth: `{name = spread}` (uniform)",
    "emitters@reeves.user_rate": "user attribute change per unit time `{name = rate}`",
    "emitters@reeves.keyframes": "emitter keys that change over time: `[[emitters.keyframes]]` tables "
                                 "with a `time` and the keys they set (docs/reeves.md)",
    # [[forces]] (Reeves)
    "forces.type": "`gravity`: `acceleration`; `drag`: `-k v`; `wind`: `k (w - v)`; `attractor` / "
                   "`repeller`: `+-s d / (|d|^2 + eps^2)^(3/2)`; `vortex`: `s (a x d) / (|d_perp|^2 + core^2)` "
                   "(*required*)",
    "forces.acceleration": "gravity: the acceleration",
    "forces.velocity": "wind: the air velocity w",
    "forces.coefficient": "drag and wind: the coefficient k (1/time)",
    "forces.center": "attractor, repeller, vortex: the centre",
    "forces.axis": "vortex: the axis a",
    "forces.strength": "attractor, repeller, vortex: the strength s",
    "forces.softening": "attractor, repeller: the softening eps (length)",
    "forces.core": "vortex: the core radius (length)",
    # [[division]] (Reeves)
    "division.parent": "emitter name: its particles divide (*required*)",
    "division.children": "emitter name: draws the children (*required*)",
    "division.event": "when: any death, age crossing `threshold`, alpha or brightness falling to it",
    "division.threshold": "the age, alpha or brightness of `event`",
    "division.count_mean": "children per parent: mean",
    "division.count_variance": "children per parent: spread, drawn like the emission counts",
    # [death] (Reeves)
    "death.lifetime": "a particle dies when its age reaches its lifetime",
    "death.region_lo": "dies outside the region `[region_lo, region_hi]`, moving further out",
    "death.region_hi": "upper corner of that region",
    "death.ground": "a ground plane: particles below it die, or bounce back",
    "death.ground_point": "a point of the ground plane",
    "death.ground_normal": "the ground plane's normal (up)",
    "death.restitution": "bounce: normal velocity kept",
    "death.friction": "bounce: fraction of the tangential velocity lost",
    "death.alpha_below": "dies when alpha falls to this value",
    "death.brightness_below": "dies when the colour's luminance (Rec. 709) falls below this value",
    # [cellular] (docs/cellular.md)
    "cellular.repel_weight": "speed (length/time) of the repel rule: a neighbour closer than `distance` "
                             "pushes the cell away",
    "cellular.attract_weight": "speed of the attract rule: neighbours between `distance` and "
                               "`attract_radius` pull the cell",
    "cellular.planarity_weight": "speed of the planarity pull toward the plane of the 3 nearest neighbours",
    "cellular.max_neighbours": "a boundary cell has at most this many neighbours",
    "cellular.direction": "where a daughter cell goes: away from the neighbours' centroid, or random",
    "cellular.init_radius": "`disc` start: the disc's radius",
    "cellular.init_count": "`ring` start: the number of cells",
    "cellular.center": "the start's centre",
    "cellular.positions": "`explicit` start: the cells' positions",
    "cellular.normal_jitter": "random displacement of the first cells along the normal (disc: z), "
                              "a fraction of `distance`",
    # [nbody]
    "nbody.speed": "galaxies: relative approach speed along x (length/time)",
    "nbody.impact": "galaxies: impact parameter along y (length)",
    # [sph] (docs/sph.md)
    "sph.dims": "2: the xy plane; 3: space",
    "sph.kernel": "WCSPH smoothing kernel",
    "sph.rest_density": "rest density rho0 (mass/length^dims)",
    "sph.max_velocity": "WCSPH: the expected top speed that sets the default speed of sound "
                        "(default: from the fall height under gravity)",
    "sph.stiffness": "Mueller: k of p = k (rho - rho0) (default c0^2)",
    "sph.gamma": "WCSPH: exponent of the Tait equation of state",
    "sph.alpha": "WCSPH: Monaghan's artificial viscosity",
    "sph.delta": "WCSPH: delta-SPH density diffusion (Molteni & Colagrossi 2009; 0: off)",
    "sph.density": "density by the continuity equation, or by summation",
    "sph.integrator": "WCSPH time stepping",
    "sph.cfl": "adaptive step: the Courant number",
    "sph.adaptive_dt": "substeps chosen from the CFL, force and viscous limits at every step",
    "sph.surface_tension": "Mueller: colour-field surface tension sigma",
    "sph.surface_threshold": "Mueller: the colour-field gradient above which a particle is at the surface",
    "sph.lid": "boundary particles on the face against gravity too (a closed tank)",
    "sph.spheres": "sphere obstacles of boundary particles `[[x, y, z, radius], ...]`",
    "sph.hydrostatic_init": "start from the hydrostatic density instead of rho0",
    "sph.grid": "grid build: counting sort, or atomic slots",
    "sph.hash": "cell numbering: row-major, or Z-order (Morton)",
    "sph.max_per_cell": "initial slots per cell of the atomic build (it regrows)",
    "sph.x_split": "grid cells per support along x",
    "fluid.lo": "lower corner of the block (*required*)",
    "fluid.hi": "upper corner of the block (*required*)",
    "fluid.velocity": "initial velocity of the block",
    "emitters@sph.center": "centre of the nozzle (*required*)",
    "emitters@sph.direction": "direction of the inflow",
    "emitters@sph.radius": "radius of the nozzle (*required*)",
    "emitters@sph.speed": "inflow speed (*required*)",
    "emitters@sph.start": "emits from this time",
    "emitters@sph.stop": "emits until this time (not set: forever)",
}

#: what a checker accepts, by its ``__name__`` (checkers built by a factory are inspected)
_TYPES = {
    "positive": "number > 0", "nonneg": "number >= 0", "unit_interval": "number in [0, 1]",
    "restitution": "number in (0, 1]", "number": "number", "boolean": "`true` / `false`",
    "string": "string", "vec3": "`[x, y, z]`", "vec3_list": "`[[x, y, z], ...]`",
    "vec4_list": "`[[a, b, c, d], ...]`", "boundary": "`reflect` \\| `periodic` \\| `open`, or 3 of them",
    "substeps": "integer >= 1 or `\"auto\"`", "string_list": "list of strings",
    "_above_one": "number > 1", "_exposure": "number > 0 or `\"auto\"`", "dims": "2 or 3",
    "reeves_direction": "`[x, y, z]` or `\"normal\"`", "unit_vec3": "`[x, y, z]` (normalised)",
    "color_spread": "number or `[r, g, b]`", "angle_deg": "degrees in [0, 180]",
    "ramp2": "`[[age, value], ...]`", "ramp4": "`[[age, r, g, b], ...]`",
    "number_table": "`{name = number, ...}`", "table_list": "array of tables",
}

#: the page of each model that describes it beyond this table
_MODEL_PAGES = {"dem": "docs/user-guide.md", "boids": "docs/boids.md", "reeves": "docs/reeves.md",
                "nbody": "docs/nbody.md", "cellular": "docs/cellular.md", "sph": "docs/sph.md"}


def _closure(check):
    return [c.cell_contents for c in (check.__closure__ or ())]


def type_of(check):
    """A short description of what the value checker ``check`` accepts."""
    name = getattr(check, "__name__", "")
    if name in _TYPES:
        return _TYPES[name]
    code = getattr(check, "__code__", None)
    if name == "<lambda>" and code is not None:
        # lambda v: some_checker(v): describe the checker it calls
        called = [check.__globals__.get(n) for n in code.co_names]
        called = [c for c in called if callable(c)]
        if called:
            return type_of(called[0])
    cells = _closure(check)
    options = [c for c in cells if isinstance(c, tuple) and c and all(isinstance(x, str) for x in c)]
    if options:
        return " \\| ".join(f"`{o}`" for o in options[0])
    if name.startswith("integer"):
        lo = next((c for c in cells if isinstance(c, int) and not isinstance(c, bool)), None)
        return "integer" + (f" >= {lo}" if lo is not None else "")
    if name.startswith("rows") and name[4:].isdigit():
        return f"`[[{name[4:]} numbers], ...]`"
    doc = (check.__doc__ or "").strip().split("\n\n")[0]
    if not doc:
        return name
    # the docstring's first clause, without a leading ``[section] key``: label
    doc = re.sub(r"^``[^`]*``:\s*", "", " ".join(doc.split()))
    doc = re.split(r"\. | \(", doc)[0].rstrip(".")
    return re.sub(r"``([^`]*)``", r"`\1`", doc)


def _default(v):
    if v is None:
        return ""
    if isinstance(v, bool):
        return f"`{'true' if v else 'false'}`"
    if isinstance(v, str):
        return f'`"{v}"`'
    if isinstance(v, (list, tuple, np.ndarray)):
        return "`[" + ", ".join(_default(x).strip("`") for x in list(v)) + "]`"
    if isinstance(v, float):
        return f"{v:g}" if math.isfinite(v) else str(v)
    return str(v)


# -- help from the schemas' comments --------------------------------------------------------------

def _source_files():
    root = Path(__file__).resolve().parent
    return [root / "scene.py", *sorted((root / "models").rglob("*.py"))]


def _help_dicts(tree):
    """Module-level ``HELP = {...}`` / ``<NAME>_HELP = {...}`` dicts of key -> text (one line
    per key, written for these tables beside a schema)."""
    out = []
    for node in tree.body:
        if not isinstance(node, ast.Assign) or len(node.targets) != 1:
            continue
        target = node.targets[0]
        if not (isinstance(target, ast.Name) and (target.id == "HELP" or target.id.endswith("_HELP"))):
            continue
        try:
            value = ast.literal_eval(node.value)
        except ValueError:
            continue
        if isinstance(value, dict) and value and all(isinstance(k, str) and isinstance(v, str)
                                                     for k, v in value.items()):
            out.append(value)
    return out


def _comments_by_dict(path):
    """For every dict literal of (checker, default) tuples in ``path``: its keys in order and
    key -> its help: a module-level help dict of the file whose keys are all the schema's (see
    :func:`_help_dicts`), else the comment above the key (contiguous comment lines) or after it
    on its line."""
    text = path.read_text()
    comments = {}
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = (tok.string.lstrip("#").strip(), tok.line.strip().startswith("#"))
    out = []
    tree = ast.parse(text)
    helps_of_module = _help_dicts(tree)
    for node in ast.walk(tree):
        if not isinstance(node, ast.Dict) or not node.keys:
            continue
        if not all(isinstance(k, ast.Constant) and isinstance(k.value, str) for k in node.keys):
            continue
        if not all(isinstance(v, ast.Tuple) and len(v.elts) == 2 for v in node.values):
            continue
        keys, helps = [], {}
        for k in node.keys:
            line, block = k.lineno, []
            trailing = comments.get(line)
            j = line - 1
            while j in comments and comments[j][1]:
                block.insert(0, comments[j][0])
                j -= 1
            text_ = " ".join(block)
            if trailing and not trailing[1]:
                text_ = (text_ + " " + trailing[0]).strip()
            keys.append(k.value)
            if text_ and "noqa" not in text_:
                helps[k.value] = text_
        for h in helps_of_module:
            if set(h) <= set(keys):
                helps.update(h)
        out.append((keys, helps))
    return out


_COMMENTS = {}


def schema_comments(keys, files=()):
    """key -> comment of the schema dict literal whose keys are ``keys`` (in order), found in
    the package's sources or ``files`` (a model's own module, registered from outside), or {}."""
    keys = list(keys)
    memo = (tuple(keys), tuple(files))
    if memo in _FOUND:
        return _FOUND[memo]
    _FOUND[memo] = _find_comments(keys, files)
    return _FOUND[memo]


_FOUND = {}


def _find_comments(keys, files):
    for path in [*map(Path, files), *_source_files()]:
        if path not in _COMMENTS:
            try:
                _COMMENTS[path] = _comments_by_dict(path)
            except (OSError, SyntaxError, UnicodeDecodeError):
                _COMMENTS[path] = []
        for ks, helps in _COMMENTS[path]:
            if ks == keys:
                return helps
    return {}


# -- the sections -------------------------------------------------------------------------------

class DocSection:
    """One table: a section's keys, the models that declare it and its spec id."""

    def __init__(self, name, keys, models, array, files=()):
        self.name, self.keys, self.models, self.array = name, keys, models, array
        self.files = list(files)      # source files of the declaring models (for comments)
        self.id = name

    @property
    def heading(self):
        sec = f"[[{self.name}]]" if self.array else f"[{self.name}]"
        if not self.models:
            return f"#### `{sec}`"
        return f"#### `{sec}` ({', '.join(f'`{m}`' for m in self.models)})"


def builtin_models():
    """name -> class of the models this package ships (every built-in model imported): the
    registry without models that a program or a test registered for itself."""
    from .model_registry import MODELS, model_names
    model_names()
    return {k: c for k, c in MODELS.items() if c.__module__.startswith("particlesim.")}


def doc_sections(models=None):
    """Every section a scene can hold: the core ones, then each model's, in model-name order
    (a dict shared by several models, as ``[particles]``, once). ``models``: name -> class
    (default: the registry, with every built-in model imported)."""
    from .scene import SCHEMA
    if models is None:
        models = builtin_models()
    out = [DocSection(name, SCHEMA[name], [], False) for name in CORE if name in SCHEMA]
    out += [DocSection(name, keys, [], False) for name, keys in SCHEMA.items() if name not in CORE]
    by_dict = {}
    for mname in sorted(models):
        cls = models[mname]
        try:
            files = [inspect.getsourcefile(cls)]
        except (TypeError, OSError):
            files = []
        for array, secs in ((False, cls.sections), (True, cls.array_sections)):
            for name, keys in secs.items():
                if id(keys) in by_dict:
                    by_dict[id(keys)].models.append(mname)
                    continue
                s = DocSection(name, keys, [mname], array, [f for f in files if f])
                by_dict[id(keys)] = s
                out.append(s)
    names = [s.name for s in out]
    for s in out:
        if names.count(s.name) > 1:
            s.id = f"{s.name}@{s.models[0]}" if s.models else s.name
    return out


def meaning(section, key):
    """The meaning of ``key`` in ``section`` (a DocSection): its schema comment, or HELP."""
    comment = schema_comments(section.keys, section.files).get(key)
    return comment or HELP.get(f"{section.id}.{key}") or HELP.get(f"{section.name}.{key}")


def table(section):
    """The markdown table of a section: key, type, default, meaning."""
    rows = [section.heading, "", "| key | type | default | meaning |", "|---|---|---|---|"]
    page = next((_MODEL_PAGES[m] for m in section.models if m in _MODEL_PAGES), None)
    for key, (check, default) in section.keys.items():
        text = meaning(section, key)
        if not text:
            text = f"see `{page}`" if page else (f"see `docs/{section.models[0]}.md`" if section.models else "")
        text = text.replace("|", "\\|")   # a table cell
        rows.append(f"| `{key}` | {type_of(check)} | {_default(default)} | {text} |")
    return "\n".join(rows + [""])


def _resolve(spec, sections):
    """The sections a block SPEC names (``*`` is resolved by the caller)."""
    by_id = {s.id: s for s in sections}
    out = []
    for item in spec.split():
        if item == "*":
            continue
        if item.startswith("model:"):
            m = item[6:]
            got = [s for s in sections if m in s.models]
            if not got:
                raise ValueError(f"generated-keys block names model {m!r}, which has no sections")
            out += got
        elif item in by_id:
            out.append(by_id[item])
        else:
            raise ValueError(f"generated-keys block names unknown section {item!r}; sections: "
                             f"{', '.join(by_id)}")
    return out


def _blocks(text):
    """(spec, start, end) of every generated block: lines start..end are the markers."""
    lines = text.split("\n")
    blocks, open_ = [], None
    for i, line in enumerate(lines):
        if line.startswith(BEGIN):
            if open_ is not None:
                raise ValueError(f"line {i + 1}: a generated-keys block opens inside another")
            open_ = (line[len(BEGIN):].rstrip().removesuffix("-->").strip(), i)
        elif line.strip() == END:
            if open_ is None:
                raise ValueError(f"line {i + 1}: {END} without its opening marker")
            blocks.append((open_[0], open_[1], i))
            open_ = None
    if open_ is not None:
        raise ValueError(f"line {open_[1] + 1}: generated-keys block never closed")
    return lines, blocks


def render(text, models=None):
    """``text`` (the user guide) with every generated block regenerated."""
    sections = doc_sections(models)
    lines, blocks = _blocks(text)
    named = {id(s) for spec, _, _ in blocks for s in _resolve(spec, sections)}
    out, last = [], 0
    for spec, start, end in blocks:
        chosen = _resolve(spec, sections)
        if "*" in spec.split():
            chosen += [s for s in sections if id(s) not in named]
        body = "\n".join(table(s) for s in chosen).rstrip("\n")
        out += lines[last:start + 1] + ([body] if body else []) + [lines[end]]
        last = end + 1
    return "\n".join(out + lines[last:])


def problems(text, models=None):
    """Why ``text`` does not document every key as the schemas stand (empty: it does)."""
    found = []
    try:
        fresh = render(text, models)
    except ValueError as e:
        return [str(e)]
    if not _blocks(text)[1]:
        return ["no generated-keys blocks"]
    if fresh != text:
        old, new = text.split("\n"), fresh.split("\n")
        first = next((i for i, (a, b) in enumerate(zip(old, new)) if a != b), min(len(old), len(new)))
        found.append(f"out of date from line {first + 1}; run python -m particlesim.docs_keys")
    for s in doc_sections(models):
        if table(s) not in text:
            keys = [k for k in s.keys if f"| `{k}` |" not in text]
            found.append(f"{s.heading[5:]}: " + (f"keys not documented: {', '.join(keys)}" if keys
                                                 else "table out of date"))
    return found


def guide_path():
    return Path(__file__).resolve().parents[1] / "docs" / "user-guide.md"


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m particlesim.docs_keys", description=__doc__.split("\n")[0])
    p.add_argument("file", nargs="?", default=None, help="the guide (default: docs/user-guide.md)")
    p.add_argument("--check", action="store_true", help="report problems; do not write")
    a = p.parse_args(argv)
    path = Path(a.file) if a.file else guide_path()
    text = path.read_text()
    if a.check:
        found = problems(text)
        for f in found:
            print(f"{path}: {f}", file=sys.stderr)
        return 1 if found else 0
    try:
        fresh = render(text)
    except ValueError as e:
        print(f"{path}: {e}", file=sys.stderr)
        return 2
    if fresh != text:
        path.write_text(fresh)
        print(f"{path}: key tables regenerated")
    else:
        print(f"{path}: up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
