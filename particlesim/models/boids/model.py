"""Boids: Reynolds (1987) flocking and the Vicsek (1995) model on the shared grid.

A scene with ``[scene] model = "boids"`` runs :class:`BoidsSimulation`; ``[boids] rules``
picks the rule set:

``"reynolds"``
    separation, alignment and cohesion (each with its own radius and weight) seen through
    a field of view, obstacle avoidance by look-ahead (sphere obstacles, extra planes and
    the walls of non-periodic box axes) and an optional goal or cyclic path of waypoints;
    the urges are allocated in priority order from an acceleration budget
    ``max_force / mass`` (see :mod:`particlesim.models.boids.kernels` for every formula). Speeds
    are clamped to ``[min_speed, max_speed]``; symplectic Euler with the scene's ``dt``.
    The scene's ``[scene] integrator`` is not used.
``"vicsek"``
    constant speed ``v0``; each step the heading becomes the mean heading of the boids
    within ``vicsek_radius`` (itself included) plus uniform noise in ``[-eta/2, eta/2]``
    (2-D: an angle; 3-D: a uniform spherical cap of half-angle ``eta/2``), then
    ``x += v dt`` with the new velocity (Vicsek's unit time step is ``dt = 1``).
    The order parameter is ``v_a = |sum v_i| / (N v0)``.

Each boid carries a local frame (``heading``, ``up``, ``side = heading x up``) that banks
with the lateral acceleration; frames go to the trajectory as the extra fields
``heading``, ``up``, ``side`` (n, 3) and ``orientation`` (n, 4), the quaternion
``(w, x, y, z)`` taking body axes (x forward, y left, z up) to the world.

Observables (each output frame): ``polarisation`` ``|mean v_i/|v_i||``, ``milling``
``|mean (u_i x r_i/|r_i|)|`` with ``r_i`` relative to the centre of mass (the plain mean
of the positions, also on periodic axes), ``order_parameter`` ``|sum v_i| / (N v0)``
(``v0 = max_speed`` for Reynolds), ``nn_min`` and ``nn_mean`` (nearest-neighbour distance;
the mean is over the boids that have a neighbour within the grid cutoff, ``nn_isolated``
counts the others), ``close_pairs`` (pairs closer than ``min_distance``, default twice
the particle radius) and ``particle_count``.

The grid cutoff (cell size) is the largest rule radius (Reynolds) or ``vicsek_radius``.
"""
import math

import numpy as np

from ... import rng, tunables
from ...engine import Engine
from ...grid import UniformGrid
from ...model_registry import register_model
from ...neighbour_list import scene_list
from ...scene import SceneError
from ...state import ParticleState, register_attribute
from ..particles import (SECTION as PARTICLES, check_particles, check_periodic_reach, check_radius_fits,
                         initial_particles)
from . import kernels as kb
from .schema import BOIDS

register_attribute("heading", 3)        # unit velocity direction
register_attribute("up", 3)             # banked up vector, unit, perpendicular to heading
register_attribute("side", 3)           # heading x up
register_attribute("waypoint", 1, np.int64)  # index of the path point a boid seeks
register_attribute("boid_nn2", 1, role="scratch")    # squared nearest-neighbour distance
register_attribute("boid_close", 1, role="scratch")  # neighbours closer than min_distance

_ATTRS = ("pos", "vel", "force", "radius", "inv_mass", "id", "heading", "up", "side", "waypoint",
          "boid_nn2", "boid_close")


def frame_quaternion(heading, up, side):
    """Quaternions (n, 4) as (w, x, y, z) of the rotations whose columns are
    (heading, -side, up): body x forward, y left, z up."""
    h = np.asarray(heading, np.float64)
    m = np.stack([h, -np.asarray(side, np.float64), np.asarray(up, np.float64)], axis=2)
    m00, m01, m02 = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2]
    m10, m11, m12 = m[:, 1, 0], m[:, 1, 1], m[:, 1, 2]
    m20, m21, m22 = m[:, 2, 0], m[:, 2, 1], m[:, 2, 2]
    tr = m00 + m11 + m22
    best = np.argmax(np.stack([tr, m00, m11, m22], axis=1), axis=1)
    q = np.empty((len(h), 4))
    for case in range(4):
        k = best == case
        if not np.any(k):
            continue
        a00, a01, a02, a10, a11, a12, a20, a21, a22 = (x[k] for x in (m00, m01, m02, m10, m11, m12,
                                                                         m20, m21, m22))
        if case == 0:
            s = 2 * np.sqrt(np.maximum(1 + a00 + a11 + a22, 1e-30))
            q[k] = np.stack([s / 4, (a21 - a12) / s, (a02 - a20) / s, (a10 - a01) / s], axis=1)
        elif case == 1:
            s = 2 * np.sqrt(np.maximum(1 + a00 - a11 - a22, 1e-30))
            q[k] = np.stack([(a21 - a12) / s, s / 4, (a01 + a10) / s, (a02 + a20) / s], axis=1)
        elif case == 2:
            s = 2 * np.sqrt(np.maximum(1 + a11 - a00 - a22, 1e-30))
            q[k] = np.stack([(a02 - a20) / s, (a01 + a10) / s, s / 4, (a12 + a21) / s], axis=1)
        else:
            s = 2 * np.sqrt(np.maximum(1 + a22 - a00 - a11, 1e-30))
            q[k] = np.stack([(a10 - a01) / s, (a02 + a20) / s, (a12 + a21) / s, s / 4], axis=1)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _unit_rows(a, fallback):
    n = np.linalg.norm(a, axis=1, keepdims=True)
    out = np.where(n > 0, a / np.where(n > 0, n, 1.0), fallback)
    return out


@register_model("boids")
class BoidsSimulation(Engine):
    """Reynolds boids or the Vicsek model (``[boids] rules``) on the shared grid and kernels.

    Same API as every model (:class:`~particlesim.engine.Engine`): ``step``, ``run``,
    ``observables``, ``host_state``, ``write_frame``; ``compute_forces`` fills ``force``
    with mass times the steering acceleration (Reynolds).
    """

    sections = {"particles": PARTICLES, "boids": BOIDS}
    frame_names = ("pos", "vel", "id", "heading", "up", "side")

    @classmethod
    def check_scene(cls, sc):
        check_particles(sc)
        b = sc["boids"]
        if b["dims"] == 2:
            # a 2-D flock lives in the plane z = mid-box: z is not a neighbour axis, so a thin box
            # is fine (only x and y must hold the spheres)
            p, box = sc["particles"], sc["box"]
            ext = (box["hi"] - box["lo"])[:2]
            if p["radius"] * 2 > ext.min():
                raise SceneError(sc.source, "particles", "radius", f"{p['radius']:g} does not fit the box")
        else:
            check_radius_fits(sc)
        # the cutoff alone (a skin too long for the box is named by the Verlet list's own check)
        cutoff = cls._reach(b)[0]
        key = "vicsek_radius" if b["rules"] == "vicsek" else "the largest rule radius"
        check_periodic_reach(sc, cutoff, f"[boids] {key} {cutoff:g}", axes=2 if b["dims"] == 2 else 3)

    @staticmethod
    def _reach(b):
        """(cutoff, skin) of the neighbour grid for a ``[boids]`` section."""
        if b["rules"] == "reynolds":
            cutoff = max(b["separation_radius"], b["alignment_radius"], b["cohesion_radius"])
        else:
            cutoff = b["vicsek_radius"]
        skin = b["skin"]
        if skin is None:
            skin = 0.2 * cutoff if b["rules"] == "reynolds" else 0.0
        return cutoff, float(skin)

    def setup(self, substeps):
        if substeps not in (None, 1, "1", "auto"):
            raise ValueError(f"boids take no contact substeps (got substeps={substeps!r})")
        scene = self.scene
        s, b, box = scene["scene"], scene["boids"], scene["box"]
        self.integrator = "symplectic-euler"
        self.dt = s["dt"]
        self.rules = b["rules"]
        self.dims = b["dims"]
        self._validate()
        src = scene.source

        if self.rules == "reynolds":
            self.model_bindings = {"pair_init": "boids_init", "pair_term": "boids_term"}
            self.cutoff = max(b["separation_radius"], b["alignment_radius"], b["cohesion_radius"])
            self.v0 = b["max_speed"]
        else:
            self.model_bindings = {"pair_init": "vicsek_init", "pair_term": "vicsek_term"}
            self.cutoff = b["vicsek_radius"]
            self.v0 = b["v0"]
        self.min_distance = b["min_distance"] or 2 * scene["particles"]["radius"]
        if self.min_distance > self.cutoff:
            raise SceneError(src, "boids", "min_distance", f"{self.min_distance:g} exceeds the neighbour "
                                                           f"radius {self.cutoff:g} (the grid cutoff)")
        # per-boid kernels use no bound names: the plain set, shared by both rule sets
        self.ks = self.be.kernel_set(self.precision, {})

        pos, vel, radius, mass, ids = initial_particles(scene)
        n = len(pos)
        pos, vel = self._initial_motion(pos, vel, ids)
        self.state = ParticleState(self.be, self.dtype, n, _ATTRS)
        head = np.tile([1.0, 0.0, 0.0], (n, 1))
        up = np.tile(self._world_up, (n, 1))
        self.state.set(n, pos=pos, vel=vel, force=np.zeros_like(pos), radius=radius, inv_mass=1.0 / mass,
                       id=ids, heading=head, up=up, side=np.zeros_like(pos),
                       waypoint=np.zeros(n, np.int64), boid_nn2=np.zeros(n), boid_close=np.zeros(n))
        self._mass = float(mass[0])
        self._radius = float(radius.max())
        self.ip, self.bc = self._box_parameters(self.dt)

        periodic = [x == "periodic" for x in box["boundary"]]
        if self.dims == 2:
            periodic[2] = False  # one layer of cells in z: the plane of a 2-D flock
        skin = self._reach(b)[1]
        if b["skin"] is None and self.be.name != "cpu":
            # CUDA by default: the 27-cell pass at every step, as the DEM's "auto" (the list's
            # rebuild test would be read back by the host at every step)
            skin = 0.0
        if skin > 0 and self.rules == "vicsek":
            raise SceneError(src, "boids", "skin", "the Vicsek rules take no Verlet list (skin = 0)")
        self.skin = float(skin)
        # the grid's cells take the list's reach; the list pass tests the true cutoff
        self.nlist = scene_list(self.be, self.precision, src, "boids", self.cutoff, skin, box)
        self.grid = UniformGrid(self.be, self.kernel_set, box["lo"], box["hi"], self.cutoff + skin, periodic,
                                b["grid"], b["hash"], self.dtype, n, b["max_per_cell"], b["x_split"])
        self._set_parameters()
        self._newvel = self.be.zeros((3, max(n, 1)), self.dtype) if self.rules == "vicsek" else None
        # initial frames from the initial velocities
        st = self.state
        self.ks.launch("k_boids_frame_init", n, st["vel"], st["heading"], st["up"], st["side"], self.bp)

    # -- setup ---------------------------------------------------------------------------------
    def _validate(self):
        sc, src = self.scene, self.scene.source
        b, p = sc["boids"], sc["particles"]
        if b["dims"] not in (2, 3):
            raise SceneError(src, "boids", "dims", f"must be 2 or 3, got {b['dims']}")
        if b["min_speed"] > b["max_speed"]:
            raise SceneError(src, "boids", "min_speed", f"{b['min_speed']:g} exceeds max_speed {b['max_speed']:g}")
        if b["fov"] > 360:
            raise SceneError(src, "boids", "fov", f"is a full angle in degrees, at most 360, got {b['fov']:g}")
        if b["goal"] is not None and b["path"] is not None:
            raise SceneError(src, "boids", "goal", "give goal or path, not both")
        if b["spheres"] is not None and np.any(b["spheres"][:, 3] <= 0):
            raise SceneError(src, "boids", "spheres", "every sphere [x, y, z, r] needs r > 0")
        if b["planes"] is not None and np.any(np.linalg.norm(b["planes"][:, :3], axis=1) == 0):
            raise SceneError(src, "boids", "planes", "every plane [nx, ny, nz, d] needs a non-zero normal")
        wu = b["world_up"]
        if not np.linalg.norm(wu) > 0:
            raise SceneError(src, "boids", "world_up", "must be non-zero")
        self._world_up = wu / np.linalg.norm(wu)
        if b["dims"] == 2:
            if p["init"] == "lattice":
                raise SceneError(src, "particles", "init", "a 2-D boids scene needs init = 'random' or 'explicit'")
        if b["rules"] == "vicsek" and b["headings"] == "given" and p["velocities"] is None \
                and not np.any(p["velocity"]):
            raise SceneError(src, "particles", "velocity", "Vicsek boids with headings = 'given' need a "
                                                           "non-zero velocity")

    def _initial_motion(self, pos, vel, ids):
        sc = self.scene
        b, box, seed = sc["boids"], sc["box"], sc["scene"]["seed"]
        pos = pos.copy()
        vel = vel.copy()
        speed = b["initial_speed"]
        if speed is None:
            speed = b["v0"] if self.rules == "vicsek" else 0.5 * (b["min_speed"] + b["max_speed"])
        if self.rules == "vicsek":
            speed = b["v0"]
        if self.dims == 2:
            pos[:, 2] = 0.5 * (box["lo"][2] + box["hi"][2])
            vel[:, 2] = 0.0
        if b["headings"] == "random":
            u1 = rng.uniform(seed, ids, rng.VELOCITY, lane=0)
            u2 = rng.uniform(seed, ids, rng.VELOCITY, lane=1)
            if self.dims == 2:
                th = 2 * np.pi * u1
                d = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], axis=1)
            else:
                cz = 2 * u1 - 1
                ph = 2 * np.pi * u2
                sz = np.sqrt(np.maximum(0.0, 1 - cz * cz))
                d = np.stack([sz * np.cos(ph), sz * np.sin(ph), cz], axis=1)
            vel = speed * d
        elif self.rules == "vicsek":
            vel = speed * _unit_rows(vel, np.array([1.0, 0.0, 0.0]))
        return pos, vel

    def _set_parameters(self):
        sc = self.scene
        b, box = sc["boids"], sc["box"]
        be, dt = self.be, self.dtype
        bp = np.zeros(kb.BOIDS_BP_SIZE)
        bp[kb.BOIDS_BP_WSEP] = b["separation_weight"]
        bp[kb.BOIDS_BP_WALI] = b["alignment_weight"]
        bp[kb.BOIDS_BP_WCOH] = b["cohesion_weight"]
        bp[kb.BOIDS_BP_WOBS] = b["obstacle_weight"]
        bp[kb.BOIDS_BP_WGOAL] = b["goal_weight"]
        bp[kb.BOIDS_BP_FMAX] = b["max_force"]
        bp[kb.BOIDS_BP_LOOK] = b["lookahead"]
        bp[kb.BOIDS_BP_VMAX] = b["max_speed"]
        bp[kb.BOIDS_BP_VMIN] = b["min_speed"]
        bp[kb.BOIDS_BP_PATHR] = b["path_radius"]
        bp[kb.BOIDS_BP_BANKG] = b["bank_gravity"]
        bp[kb.BOIDS_BP_BANKS] = b["bank_smoothing"]
        bp[kb.BOIDS_BP_UPX:kb.BOIDS_BP_UPX + 3] = self._world_up
        bp[kb.BOIDS_BP_V0] = b["v0"]
        bp[kb.BOIDS_BP_ETA] = b["eta"]
        if self.rules == "vicsek":
            bp[kb.BOIDS_BP_VMAX] = bp[kb.BOIDS_BP_VMIN] = b["v0"]
        self.bp = be.asarray(bp, dt)

        spheres = b["spheres"] if b["spheres"] is not None else np.zeros((0, 4))
        planes = [] if b["planes"] is None else [
            np.concatenate([q[:3] / np.linalg.norm(q[:3]), [q[3] / np.linalg.norm(q[:3])]]) for q in b["planes"]]
        axes = 2 if self.dims == 2 else 3
        for a in range(axes):
            if box["boundary"][a] == "reflect":
                e = np.zeros(3)
                e[a] = 1.0
                planes.append(np.concatenate([e, [box["lo"][a]]]))
                planes.append(np.concatenate([-e, [-box["hi"][a]]]))
        planes = np.array(planes).reshape(-1, 4)
        path = b["path"] if b["path"] is not None else (
            b["goal"][None, :] if b["goal"] is not None else np.zeros((0, 3)))
        if self.rules == "vicsek":
            spheres, planes, path = np.zeros((0, 4)), np.zeros((0, 4)), np.zeros((0, 3))
        self.n_spheres, self.n_planes, self.n_path = len(spheres), len(planes), len(path)

        def pad(a, rows):
            out = np.zeros((rows, max(len(a), 1)))
            out[:, :len(a)] = a.T
            return be.asarray(out, dt)

        self.spheres, self.planes, self.path = pad(spheres, 4), pad(planes, 4), pad(path, 3)
        bi = np.zeros(kb.BOIDS_BI_SIZE, np.int64)
        bi[kb.BOIDS_BI_NSPH] = len(spheres)
        bi[kb.BOIDS_BI_NPLANE] = len(planes)
        bi[kb.BOIDS_BI_NPATH] = len(path)
        bi[kb.BOIDS_BI_DIMS] = self.dims
        bi[kb.BOIDS_BI_SEED] = sc["scene"]["seed"]
        self.bi = be.asarray(bi, np.int64)
        if self.rules == "reynolds":
            c = math.cos(math.radians(0.5 * b["fov"])) if b["fov"] < 360 else -1.0
            self.mp = be.asarray([b["separation_radius"] ** 2, b["alignment_radius"] ** 2,
                                  b["cohesion_radius"] ** 2, c], dt)
        else:
            self.mp = be.asarray([b["vicsek_radius"] ** 2], dt)
        self.nn_mp = be.asarray([self.min_distance ** 2, self.cutoff ** 2], dt)

    # -- the step ------------------------------------------------------------------------------
    def _grid_arrays(self, vel="vel"):
        st = self.state
        return {"pos": st["pos"], "vel": st[vel]}

    def compute_forces(self, vel="vel", reuse=None):
        """Reynolds: force = mass * the prioritised steering acceleration at the current state.
        Vicsek: the new velocities (:meth:`_vicsek_pass`). Both inside the step context's
        pair pass (under MPI: migration and ghosts first).

        With a Verlet list (``[boids] skin > 0``) the pass walks the list, built when
        ``reuse`` is False or (None) when some boid moved more than skin / 2 since the last
        build; otherwise the 27-cell loop runs on a fresh grid."""
        with self.ctx.pair_pass((vel,), reuse) as reuse:
            if self.rules == "vicsek":
                return self._vicsek_pass()
            st = self.state
            ks, gp, table, order, data = self.pair_view(self._grid_arrays(vel), reuse=reuse, own_cutoff=True,
                                                        timer=self.timer)
            with self.timer.phase("collide"):
                ks.launch("k_boids_steer", st.n, gp, self.grid.gi, table, order, data,
                          self.mp, self.bp, self.bi, self.spheres, self.planes, self.path,
                          st["waypoint"], st["inv_mass"], st["radius"], st["force"])

    def _step_once(self):
        st = self.state
        if self.rules == "reynolds":
            self.compute_forces()
            with self.timer.phase("integrate"):
                self.ks.launch("k_boids_integrate", st.n, st["pos"], st["vel"], st["force"], st["inv_mass"],
                               st["radius"], st["heading"], st["up"], st["side"], st["waypoint"],
                               self.spheres, self.path, self.bp, self.bi, self.grid.gp, self.grid.gi,
                               self.ip, self.bc)
            return
        self.compute_forces()
        with self.timer.phase("integrate"):
            self.ks.launch("k_vicsek_move", st.n, st["pos"], st["vel"], self._newvel, st["radius"],
                           st["heading"], st["up"], st["side"], self.bp, self.ip, self.bc)

    def _vicsek_pass(self):
        """Vicsek neighbour pass: ``_newvel[:, i]`` = the new velocity of boid i (sized by the state's
        capacity: under MPI the ghosts follow the owned boids and are in the pass too)."""
        st = self.state
        if self._newvel.shape[1] < st.capacity:
            self._newvel = self.be.zeros((3, st.capacity), self.dtype)
        grid, order, data = self.grid.build(st.n, self._grid_arrays(), self.timer)
        with self.timer.phase("collide"):
            self.grid.ks.launch("k_vicsek_heading", st.n, self.grid.gp, self.grid.gi, grid, order, data,
                                self.mp, self.bp, self.bi, st["id"], self.step_count, self._newvel)

    # -- observables ---------------------------------------------------------------------------
    def neighbour_stats(self):
        """Per-boid host arrays (nearest-neighbour distance, inf if none within the cutoff;
        number of neighbours closer than ``min_distance``)."""
        self._nearest()
        h = self.state.to_host(("boid_nn2", "boid_close"))
        nn2 = h["boid_nn2"].astype(np.float64)
        d = np.where(nn2 < self.cutoff ** 2 * (1 - 1e-6), np.sqrt(nn2), np.inf)
        return d, h["boid_close"]

    def _nearest(self):
        st = self.state
        # through the Verlet list if there is one (built only if stale): an output frame does
        # not cost the next step a build
        ks, gp, table, order, data = self._pair_view(self._grid_arrays(),
                                                     {"pair_init": "boids_nn_init", "pair_term": "boids_nn_term"})
        ks.launch("k_boids_nn", st.n, gp, self.grid.gi, table, order, data, self.nn_mp, st["boid_nn2"],
                  st["boid_close"])

    # -- live-tunable parameters (particlesim/tunables.py) --------------------------------------
    #: tunable -> its index in ``bp``: the Reynolds rule weights (dimensionless), Vicsek's noise
    _TUNED = {"reynolds": {"separation_weight": kb.BOIDS_BP_WSEP, "alignment_weight": kb.BOIDS_BP_WALI,
                           "cohesion_weight": kb.BOIDS_BP_WCOH, "obstacle_weight": kb.BOIDS_BP_WOBS,
                           "goal_weight": kb.BOIDS_BP_WGOAL},
              "vicsek": {"eta": kb.BOIDS_BP_ETA}}

    def tunable_parameters(self):
        """The rule weights (Reynolds; obstacle and goal weights when the scene has obstacles, a
        goal or a path), each from 0 to 4 times its scene value or 4; Vicsek: the noise eta in
        [0, 2 pi]."""
        b, out = tunables.origin(self)["boids"], []
        for key, col in self._TUNED[self.rules].items():
            if key == "obstacle_weight" and not (self.n_spheres or self.n_planes):
                continue
            if key == "goal_weight" and not self.n_path:
                continue
            hi = 2 * math.pi if key == "eta" else max(4.0, 4 * float(b[key]))
            label = "Vicsek angular noise eta (radians)" if key == "eta" else f"{key.replace('_', ' ')} (Reynolds rule)"
            out.append(tunables.Tunable(key, label, 0.0, hi, lambda key=key: float(self.scene["boids"][key]),
                                        lambda v, key=key, col=col: self._retune(key, col, v)))
        return out

    def _retune(self, key, col, value):
        tunables.retune_scene(self, "boids", key, value)
        tunables.put_entries(self.be, self.bp, self.dtype, {col: self.scene["boids"][key]})

    def observables(self):
        st = self.state
        n = st.n
        self._nearest()
        tile, nt = self._tiles()
        out = self.be.zeros((13, nt), self.dtype)
        cut2 = self.dtype.type(self.cutoff ** 2)
        self.ks.launch("k_boids_tile_obs", nt, st["pos"], st["vel"], st["boid_nn2"], st["boid_close"],
                       cut2, n, tile, out)
        o = self.be.to_host(out).astype(np.float64)
        sums = o[[0, 1, 2, 3, 4, 5, 6, 7, 8, 10, 11, 12]].sum(axis=1)
        com = sums[0:3] / max(n, 1)
        mill = self.be.zeros((3, nt), self.dtype)
        self.ks.launch("k_boids_tile_mill", nt, st["pos"], st["vel"], self.be.asarray(com, self.dtype),
                       n, tile, mill)
        m = self.be.to_host(mill).astype(np.float64).sum(axis=1)
        found = sums[10]
        nn_min = float(np.sqrt(o[9].min())) if found > 0 else math.nan
        return {
            "polarisation": float(np.linalg.norm(sums[3:6]) / max(n, 1)),
            "milling": float(np.linalg.norm(m) / max(n, 1)),
            "order_parameter": float(np.linalg.norm(sums[6:9]) / (max(n, 1) * self.v0)),
            "nn_min": nn_min,
            "nn_mean": float(sums[9] / found) if found > 0 else math.nan,
            "nn_isolated": float(n - found),
            "close_pairs": float(round(sums[11]) // 2),
            "particle_count": float(n),
        }

    # -- output --------------------------------------------------------------------------------
    def frame_extra(self, h):
        """The boids' local frames and their quaternions (n, 4) as ``(w, x, y, z)``."""
        q = frame_quaternion(h["heading"], h["up"], h["side"])
        return {"heading": h["heading"], "up": h["up"], "side": h["side"], "orientation": q.astype(self.dtype)}
