"""DEM: spheres with spring-dashpot contacts on the uniform grid (the CUDA particles sample).

``[scene] model = "dem"`` (the default). The contact force terms are in
:mod:`particlesim.models.dem.kernels`; without a ``[collisions]`` section the spheres do not
interact and the compiled step holds no grid and no contact kernel. ``[[pour]]`` entries
insert spheres over time without overlap (:mod:`particlesim.models.dem.insertion`).
"""
import math
import warnings

import numpy as np

from ... import contact
from ...accuracy import time_step
from ...engine import Engine, TimeStepWarning
from ...grid import UniformGrid
from ...model_registry import register_model
from ...neighbour_list import scene_list
from ...scene import SceneError, choice, integer, nonneg, positive, restitution
from ...state import ParticleState
from ... import tunables
from ..particles import (SECTION as PARTICLES, check_particles, check_periodic_reach, check_radius_fits,
                         initial_particles)
from .collider import COLLIDER, Collider, check_collider, has_collider
from .insertion import POUR, Pour, check_pours, warn_overlaps

_INTEGRATOR_KERNELS = {"euler": "k_euler", "symplectic-euler": "k_symplectic_euler",
                       "velocity-verlet": "k_verlet_drift"}

COLLISIONS = {
    "stiffness": (positive, None),
    "restitution": (restitution, None),
    "damping": (nonneg, None),
    "shear": (nonneg, 0.0),
    "attraction": (nonneg, 0.0),
    "grid": (choice("sort", "atomic"), "sort"),
    "hash": (choice("linear", "morton"), "linear"),
    "max_per_cell": (integer(1), 8),
    # Verlet list skin (length units, or "auto": 0.3125 x the contact distance on the CPU; none on
    # CUDA, with [[pour]] or a fast start); 0: the 27-cell loop at every force pass
    "skin": (lambda v: v if v == "auto" else nonneg(v), "auto"),
}

#: ``skin = "auto"``: the skin as a fraction of the contact distance. Measured on the cube run
#: and the 65,536 bench, interleaved (docs/performance.md): with the branch-free contact term a
#: candidate costs little, so 5/16 beat 3/16, 1/4 and 3/8 on the cube (223 builds against 359,
#: 274 and 188) and was level on the bench
AUTO_SKIN_FRACTION = 0.3125
#: ``skin = "auto"`` takes no list when the fastest sphere of the start moves more than this
#: fraction of the skin per step: the list would be rebuilt every step or two (an explosion)
AUTO_SKIN_MAX_MOVE = 0.25


@register_model("dem")
class DEMModel(Engine):
    """Spheres in a box under gravity with optional spring-dashpot contacts.

    ``[particles]`` places them, ``[collisions]`` (if present) sets the contact model;
    integrators: Euler, symplectic Euler, velocity Verlet (with predicted velocities for
    the velocity-dependent contact terms); ``substeps = 'auto'`` resolves the contact time.
    """

    sections = {"particles": PARTICLES, "collisions": COLLISIONS, "collider": COLLIDER}
    array_sections = {"pour": POUR}
    conserves_energy = True
    #: True: the contact model reads per-particle radius and mass (set by polydisperse models)
    polydisperse = False
    #: the ``[collider]`` sphere (:class:`~particlesim.models.dem.collider.Collider`), or None
    collider = None

    @classmethod
    def check_scene(cls, sc):
        pours = sc["pour"]
        if pours and sc["particles"]["count"] is None and sc["particles"]["init"] != "explicit":
            sc["particles"]["count"] = 0  # every sphere comes from the pour
        check_particles(sc, spheres=True, allow_empty=bool(pours))
        if sc.has_collisions:
            c = sc["collisions"]
            if c["stiffness"] is None:
                raise SceneError(sc.source, "collisions", "stiffness", "is required")
            if c["restitution"] is not None and c["damping"] is not None:
                raise SceneError(sc.source, "collisions", "restitution", "give restitution or damping, not both")
        check_collider(sc)
        check_radius_fits(sc)
        check_pours(sc, sc["particles"]["radius"])
        if sc.has_collisions:
            # the contact distance alone (a skin too long for the box is named by the Verlet
            # list's own check)
            r = sc["particles"]["radius"]
            check_periodic_reach(sc, 2 * r, f"the contact distance 2 x [particles] radius {r:g}")

    def setup(self, substeps):
        scene = self.scene
        self._substeps_request = substeps if substeps is not None else scene["scene"]["substeps"]
        s = scene["scene"]
        self.integrator = s["integrator"]
        self.dt = time_step(scene)  # [scene] dt, or target_dt_over_tc * t_c (accuracy.py)
        self.collisions = scene.has_collisions
        c, box = scene["collisions"], scene["box"]

        # compose: only the grid and pair model this scene uses are bound (and compiled)
        self.model_bindings = {}
        # every sphere of a scene has one radius and one mass: the contact reads them from
        # its parameters instead of gathering two per-particle arrays per step
        self.uniform_spheres = not self.polydisperse
        if self.collisions:
            each = "uniform" if self.uniform_spheres else "each"
            self.model_bindings.update(pair_init="dem_init", pair_term="dem_term",
                                       pair_contact_distance=f"contact_distance_{each}",
                                       pair_damping=f"damping_{each}")
        self.ks = self.kernel_set({})

        pos, vel, radius, mass, ids = initial_particles(scene, spheres=True)
        n = len(pos)
        p = scene["particles"]
        if self.collisions and n > 1:
            # a start whose spheres overlap releases the springs' energy in the first steps
            warn_overlaps(scene.source, pos, float(p["radius"]), box, f"init = {p['init']!r}")
        attrs = ["pos", "vel", "force", "radius", "inv_mass", "id"]
        # velocity-dependent contact forces under Verlet need the predicted velocity
        self.predict_velocity = (self.collisions or has_collider(scene)) and self.integrator == "velocity-verlet"
        if self.predict_velocity:
            attrs.append("vel_pred")
        self.state = ParticleState(self.be, self.dtype, n, attrs)
        self.state.set(n, pos=pos, vel=vel, force=np.zeros_like(pos), radius=radius,
                       inv_mass=1.0 / mass, id=ids)
        self._mass = float(p["mass"] if p["mass"] is not None else
                           (p["density"] if p["density"] is not None else 1.0) * 4.0 / 3.0 * math.pi * p["radius"] ** 3)
        self._radius = float(p["radius"])
        self.pour = None
        if scene["pour"]:
            self.pour = Pour(scene["pour"], self._radius, box, s["seed"], n)
            self._poured_at = -1
            # the births bring energy: the no-energy-source blow-up test does not apply
            self.conserves_energy = False
        self.ip, self.bc = self._box_parameters(self.dt, s["gravity"], math.exp(-s["global_damping"] * self.dt))

        # the collider sphere: a kernel after the pair force, only in scenes that have one
        self.collider = Collider(self.be, self.dtype, scene, self.collisions) if has_collider(scene) else None
        if self.collider is not None:
            self.collider.warn_overlaps(scene.source, pos, radius)
            if np.any(self.collider.steady):
                self.conserves_energy = False  # a moving collider does work on the spheres
        self.grid = None
        if self.collisions:
            self._set_contact_parameters()
            periodic = [b == "periodic" for b in box["boundary"]]
            if c["skin"] == "auto":
                skin = self.auto_skin(vel)
            else:
                skin = float(c["skin"])
                self.skin_choice = f"{skin:g} ([collisions] skin)" if skin > 0 else "none ([collisions] skin = 0)"
            # the grid's cells take the list's reach; the list pass tests the contact cutoff
            # the contact force is antisymmetric: on the CPU the list keeps each pair once
            self.nlist = scene_list(self.be, self.precision, scene.source, "collisions", 2 * self._radius, skin,
                                    box, half=True)
            self.grid = UniformGrid(self.be, self.kernel_set, box["lo"], box["hi"], 2 * self._radius + skin,
                                    periodic, c["grid"], c["hash"], self.dtype, n, c["max_per_cell"])
            self._choose_substeps()
            if self.integrator == "velocity-verlet":
                self._forces()
        elif self.collider is not None:
            self.contact_time = self._collider_contact_time()
            self._choose_substeps()
            if self.integrator == "velocity-verlet":
                self._forces()
        else:
            self.contact_time = math.inf
            self.substeps = 1 if self._substeps_request == "auto" else int(self._substeps_request)
            self._set_inner_dt()

    def auto_skin(self, vel):
        """``[collisions] skin = "auto"``: the Verlet list's skin for this scene, or 0 (no list).

        ``AUTO_SKIN_FRACTION`` of the contact distance, where the list pays: on the CPU (where
        the list is half, each contact once); not on CUDA (its rebuild test is read back by the
        host every step: the 27-cell pass keeps the step free of round trips); not with
        ``[[pour]]`` births (each birth rebuilds the list); not when the start's fastest sphere
        moves more than ``AUTO_SKIN_MAX_MOVE`` of the skin per step (rebuilt every step or two).
        ``vel``: the start's velocities ((n, 3), host). The choice, in words, is
        ``self.skin_choice`` (the run summary prints it)."""
        skin = AUTO_SKIN_FRACTION * 2 * self._radius
        v = np.asarray(vel, np.float64).reshape(-1, 3)
        vmax = float(np.sqrt(np.max(np.sum(v * v, axis=1)))) if len(v) else 0.0
        sub = self._substeps_request if isinstance(self._substeps_request, int) else 1
        move = vmax * self.dt / max(int(sub), 1)
        if self.be.name != "cpu":
            self.skin_choice = "auto: none (CUDA: the 27-cell pass, no host round trip per step)"
            return 0.0
        if self.scene["pour"]:
            self.skin_choice = "auto: none ([[pour]] births rebuild a list at every birth)"
            return 0.0
        if move > AUTO_SKIN_MAX_MOVE * skin:
            self.skin_choice = (f"auto: none (the fastest sphere moves {move:.3g} a step, more than "
                                f"{AUTO_SKIN_MAX_MOVE:g} x the skin {skin:.3g})")
            return 0.0
        self.skin_choice = f"auto: {skin:.4g} ({AUTO_SKIN_FRACTION:g} x the contact distance)"
        return skin

    # -- time-step control ---------------------------------------------------------------------
    def _set_inner_dt(self):
        """The kernels integrate with dt / substeps."""
        ip = self.be.to_host(self.ip).copy()
        ip[0] = self.dt / self.substeps
        self.ip = self.be.asarray(ip, self.dtype)

    def _choose_substeps(self, min_substeps=1):
        """``substeps = 'auto'``: enough substeps that dt/substeps <= max_dt_fraction * t_c;
        otherwise warn when the (sub)step is too large."""
        frac = self.scene["scene"]["max_dt_fraction"]
        req = self._substeps_request
        if req == "auto":
            by_contact = int(math.ceil(self.dt / (frac * self.contact_time) - 1e-9))
            self.substeps = max(min_substeps, by_contact, self._substeps_for_speed(), 1)
        else:
            self.substeps = int(req)
        self._set_inner_dt()
        self.check_time_step()

    #: a (sub)step may move the fastest particle at most this fraction of a radius
    MAX_MOVE_PER_STEP = 0.25

    def _substeps_for_speed(self):
        """Substeps so the fastest particle moves <= MAX_MOVE_PER_STEP radii per substep: a
        fast pair is then resolved instead of passing through each other."""
        move = self.max_speed() * self.dt / (self.MAX_MOVE_PER_STEP * self._radius)
        return int(math.ceil(move - 1e-9)) if move > 0 else 1

    def check_displacement(self):
        """At each check: in auto mode raise the substeps for fast particles; otherwise warn."""
        if self.grid is None:
            return
        need = self._substeps_for_speed()
        if need <= self.substeps:
            return
        if self._substeps_request == "auto":
            self.substeps = need
            self._set_inner_dt()
        elif not getattr(self, "_warned_speed", False):
            self._warned_speed = True
            warnings.warn(f"{self.scene.source}: at step {self.step_count} the fastest particle moves "
                          f"{self.max_speed() * self.dt / self.substeps / self._radius:.3g} radii per step "
                          f"(limit {self.MAX_MOVE_PER_STEP}); fast pairs may pass through each other "
                          "(use --substeps auto)", TimeStepWarning, stacklevel=3)

    def check_time_step(self):
        """Warn when ``dt/substeps > max_dt_fraction * t_c`` (contacts resolved by too few steps)."""
        frac = self.scene["scene"]["max_dt_fraction"]
        if self.dt / self.substeps > frac * self.contact_time * (1 + 1e-9):
            warnings.warn(f"{self.scene.source}: dt = {self.dt:g} is {self.dt_over_tc():.3g} t_c "
                          f"(t_c = {self.contact_time:.4g}); the limit is {frac:g} t_c. Contacts are "
                          f"under-resolved; explicit schemes go unstable near dt ~ t_c/pi.",
                          TimeStepWarning, stacklevel=3)

    def _instability_hint(self):
        return (f"dt/t_c = {self.dt_over_tc():.3g}: the time step is probably unstable; "
                "try --substeps auto")

    # -- the step ------------------------------------------------------------------------------
    def _grid_arrays(self, vel="vel"):
        st = self.state
        arrays = {"pos": st["pos"], "vel": st[vel]}
        if not self.uniform_spheres:
            arrays.update(radius=st["radius"], inv_mass=st["inv_mass"])
        return arrays

    def compute_forces(self, vel="vel", reuse=None):
        """force = sum of pair forces at the current positions (zero without collisions).

        ``vel``: the attribute whose velocities the contact model sees. With a Verlet list
        (``[collisions] skin > 0``) the pass walks the list, rebuilt when ``reuse`` is
        False or (None) when a sphere has moved more than skin / 2 since the last build."""
        if not self.collisions:
            return
        with self.ctx.pair_pass((vel,), reuse) as reuse:
            st = self.state
            ks, gp, table, order, data = self.pair_view(self._grid_arrays(vel), reuse=reuse, timer=self.timer)
            with self.timer.phase("collide"):
                if self.nlist is not None and self.nlist.is_half:
                    fs = getattr(self, "_half_fs", None)
                    if fs is None or fs.shape != st["force"].shape:
                        fs = self._half_fs = self.be.zeros(st["force"].shape, self.dtype)
                    self._half_pass("k_pair_force_half", "k_half_scatter_vec", table, order, data, fs, st["force"])
                else:
                    ks.launch("k_pair_force", st.n, gp, self.grid.gi, table, order, data, self.mp, st["force"])

    def _half_pass(self, kernel, scatter, lists, order, data, buf, out, extra=None):
        """A pass over the half Verlet list (each contact once, Newton's third law; CPU): the even
        blocks of consecutive entries in parallel, then the odd ones (kernels.py), then ``out`` (state
        order) from ``buf`` (entry order, zero on entry and again on return)."""
        nl, st = self.nlist, self.state
        ks = self.kernel_set({**nl.half_bindings(self.grid), **(extra or {})})
        nb = nl.blocks
        for colour in (0, 1):
            ks.launch(kernel, (nb - colour + 1) // 2, colour, nb, st.n, nl.gp, self.grid.gi, lists, data,
                      self.mp, buf)
        ks.launch(scatter, st.n, order, buf, out)

    def _integrate(self, kernel):
        st = self.state
        with self.timer.phase("integrate"):
            self.ks.launch(kernel, st.n, st["pos"], st["vel"], st["force"], st["inv_mass"],
                           st["radius"], self.ip, self.bc)

    def _pour(self):
        """The ``[[pour]]`` births of this step (once per step, before its first substep):
        every rank decides the same births from the spheres near the pour regions (gathered
        from all ranks) and appends its share; the next pair pass moves each birth to the rank
        that owns its place."""
        self._poured_at = self.step_count
        if self.pour.done:
            return
        st, ctx = self.state, self.ctx

        def existing(lo, hi):
            pos = self.be.to_host(st["pos"])[:, :st.n].T
            near = pos[np.all((pos >= lo) & (pos <= hi), axis=1)].astype(np.float64)
            if ctx.parallel and ctx.size > 1:
                near = np.concatenate(ctx.comm.allgather(near)).reshape(-1, 3)
            return near

        pos, vel, ids = self.pour.births(self.step_count, self.dt, existing)
        m = len(pos)
        self.last_births = m
        if not m:
            return
        k0, k1 = ctx.share(m)
        if k1 > k0:
            q = k1 - k0
            extra = {"vel_pred": vel[k0:k1]} if self.predict_velocity else {}
            st.append(pos=pos[k0:k1], vel=vel[k0:k1], force=np.zeros((q, 3)), radius=np.full(q, self._radius),
                      inv_mass=np.full(q, 1.0 / self._mass), id=ids[k0:k1], **extra)

    def _step_once(self):
        if self.pour is not None and self._poured_at != self.step_count:
            self._pour()
        if self.collider is not None:
            self.collider.settle(self.step_count)
        if self.integrator == "velocity-verlet":
            if self.predict_velocity:
                st = self.state
                with self.timer.phase("integrate"):
                    self.ks.launch("k_verlet_drift_predict", st.n, st["pos"], st["vel"], st["force"],
                                   st["inv_mass"], st["radius"], self.ip, self.bc, st["vel_pred"])
                self._advance_collider()
                self._forces("vel_pred")
            else:
                self._integrate("k_verlet_drift")
                self._advance_collider()
                self._forces()
            self._integrate("k_verlet_kick")
        else:
            self._forces()
            self._integrate(_INTEGRATOR_KERNELS[self.integrator])
            self._advance_collider()

    def _set_contact_parameters(self):
        """``mp`` and the contact time from ``[collisions]`` (and the collider's contact time):
        at the start, and again after a tunable changes them (in place: same device array)."""
        c = self.scene["collisions"]
        m_eff = contact.effective_mass(self._mass, self._mass)
        k = c["stiffness"]
        if c["restitution"] is not None:
            eta, zeta = 0.0, contact.zeta_from_restitution(c["restitution"])
            eta_eff = 2 * zeta * math.sqrt(m_eff * k)
        else:
            eta = c["damping"] if c["damping"] is not None else 0.0
            zeta, eta_eff = 0.0, eta
        self.contact_time = min(contact.contact_time(k, m_eff, eta_eff), self._collider_contact_time())
        mp = [k, eta, zeta, c["shear"], c["attraction"], 2 * self._radius, m_eff,
              eta + 2 * zeta * math.sqrt(m_eff * k)]
        if getattr(self, "mp", None) is None:
            self.mp = self.be.asarray(mp, self.dtype)
        else:
            tunables.put_entries(self.be, self.mp, self.dtype, dict(enumerate(mp)))

    # -- the collider sphere (collider.py) -----------------------------------------------------
    def _forces(self, vel="vel"):
        """The step's force: the pair pass (with ``[collisions]``), then the collider's contact
        on the owned spheres (with ``[collider]``), both seeing the velocities ``vel``."""
        self.compute_forces(vel)
        if self.collider is not None:
            st = self.state
            with self.timer.phase("collide"):
                self.ks.launch("k_collider_force", st.n, st["pos"], st[vel], st["radius"], st["inv_mass"],
                               self.collider.cp, self.ip, self.bc, st["force"])

    def _advance_collider(self):
        """The collider moves with the spheres: by its velocity times the (sub)step."""
        if self.collider is not None:
            self.collider.advance(self.dt / self.substeps)

    def _collider_contact_time(self):
        return self.collider.contact_time(self._mass) if self.collider is not None else math.inf

    def move_collider(self, center):
        """Move the collider to ``center`` (3 numbers) during the next step: the contacts of that
        step see the velocity ``(center - current centre) / dt``, the steps after it the scene's
        steady ``[collider] velocity``. Every MPI rank must make the same call."""
        if self.collider is None:
            raise ValueError(f"{self.scene.source}: the scene has no [collider] section to move")
        self.collider.move_to(center, self.step_count, self.dt)
        self.conserves_energy = False  # a moved collider does work on the spheres

    def collider_energy(self):
        """Spring energy of the spheres' contacts with the collider (collective under MPI)."""
        if self.collider is None:
            return 0.0
        h = self.state.to_host(("pos", "radius"))
        n = self.ctx.n_owned
        return self.ctx.allreduce(self.collider.energy(h["pos"][:n], h["radius"][:n], self.scene["box"]))

    # -- energy --------------------------------------------------------------------------------
    def contact_energy(self):
        """Elastic energy stored in the contact springs, sum over pairs of k (D - d)^2 / 2, of
        the whole system (collective under MPI: the owned particles' sums, ghost pairs included)."""
        if self.grid is None:
            return 0.0
        with self.ctx.pair_pass(("vel",)) as reuse:
            st = self.state
            # through the Verlet list if there is one (built only if stale): the check leaves the
            # list as the force pass would, so a checkpoint's list stays the run's list
            terms = {"pair_init": "dem_energy_init", "pair_term": "dem_energy_term"}
            ks, gp, grid, order, data = self.pair_view(self._grid_arrays(), terms, reuse=reuse)
            out = self.be.zeros(max(st.n, 1), self.dtype)
            if self.nlist is not None and self.nlist.is_half:
                self._half_pass("k_pair_scalar_half", "k_half_scatter_scalar", grid, order, data,
                                self.be.zeros(max(st.n, 1), self.dtype), out, {**terms, "pair_combine": "combine_add"})
            else:
                ks.launch("k_pair_scalar", st.n, gp, self.grid.gi, grid, order, data, self.mp, out)
            local = float(np.sum(self.be.to_host(out)[:self.ctx.n_owned], dtype=np.float64))
        return self.ctx.allreduce(local)

    def interaction_energy(self):
        """Contact springs between spheres and with the collider (collective under MPI)."""
        return self.contact_energy() + self.collider_energy()

    # -- checkpoints ---------------------------------------------------------------------------
    def checkpoint_extra(self):
        extra = super().checkpoint_extra()
        if self.pour is not None:
            extra.update(pour_born=self.pour.born.copy(), pour_next_id=np.array([self.pour.next_id], np.int64),
                         pour_at=np.array([self._poured_at], np.int64))
        if self.collider is not None:
            extra["collider"] = self.collider.state_array()
        return extra

    def restore_extra(self, extra):
        super().restore_extra(extra)
        if self.pour is not None and "pour_born" in extra:
            self.pour.born = np.asarray(extra["pour_born"], np.int64).copy()
            self.pour.next_id = int(np.asarray(extra["pour_next_id"])[0])
            self._poured_at = int(np.asarray(extra["pour_at"])[0])
        if self.collider is not None and "collider" in extra:
            self.collider.restore(extra["collider"])
            if np.any(self.collider.velocity):
                self.conserves_energy = False

    def max_overlap(self):
        """The largest overlap D - d of any contact (length units; 0 without contacts), of the
        whole system (collective under MPI)."""
        if self.grid is None:
            return 0.0
        with self.ctx.pair_pass(("vel",)) as reuse:
            st = self.state
            terms = {"pair_init": "dem_overlap_init", "pair_term": "dem_overlap_term"}
            ks, gp, grid, order, data = self.pair_view(self._grid_arrays(), terms, reuse=reuse)
            out = self.be.zeros(max(st.n, 1), self.dtype)
            if self.nlist is not None and self.nlist.is_half:
                self._half_pass("k_pair_scalar_half", "k_half_scatter_scalar", grid, order, data,
                                self.be.zeros(max(st.n, 1), self.dtype), out, {**terms, "pair_combine": "combine_max"})
            else:
                ks.launch("k_pair_scalar", st.n, gp, self.grid.gi, grid, order, data, self.mp, out)
            local = float(np.max(self.be.to_host(out)[:self.ctx.n_owned], initial=0.0))
        return self.ctx.allreduce(local, "max")

    def observables(self):
        """The thermo log of each frame: kinetic, gravitational, contact and total energy (joules
        if SI), the largest overlap as a fraction of the contact distance, the particle count."""
        ke, pe = self.kinetic_energy(), self.potential_energy_gravity()
        obs = {"kinetic_energy": ke, "particle_count": float(self.state.n)}
        if np.any(self.scene["scene"]["gravity"]):
            obs["potential_energy"] = pe
        if self.grid is not None:
            ce = self.contact_energy()
            obs.update(contact_energy=ce, total_energy=ke + pe + ce,
                       max_overlap=self.max_overlap() / (2 * self._radius))
        else:
            obs["total_energy"] = ke + pe
        if self.collider is not None:
            obs["collider_energy"] = cl = self.collider_energy()
            obs["total_energy"] += cl
        return obs

    # -- live-tunable parameters (particlesim/tunables.py) --------------------------------------
    def tunable_parameters(self):
        """Contact stiffness, restitution or damping, shear, attraction (with ``[collisions]``),
        the collider's radius (with ``[collider]``), gravity (its magnitude, along the scene's
        direction or -z) and the global damping rate. Ranges: 1/100 to 100 times the scene's
        value for the stiffness, up to twice the critical damping for the dashpots."""
        sc, out = tunables.origin(self), []
        if self.collisions:
            c = sc["collisions"]
            k = float(c["stiffness"])
            crit = 2 * math.sqrt(contact.effective_mass(self._mass, self._mass) * k)  # critical pair damping
            out.append(self._tunable("collisions", "stiffness", "normal stiffness k_n (force/length)", k / 100, k * 100))
            if c["restitution"] is not None:
                out.append(self._tunable("collisions", "restitution", "restitution e of a sphere pair", 0.01, 1.0))
            else:
                d = float(c["damping"] or 0.0)
                out.append(self._tunable("collisions", "damping", "normal dashpot eta (force/velocity)",
                                         0.0, max(10 * d, 2 * crit)))
            out.append(self._tunable("collisions", "shear", "tangential dashpot k_t (force/velocity)",
                                     0.0, max(10 * float(c["shear"]), 2 * crit)))
            out.append(self._tunable("collisions", "attraction", "attraction k_att (force/length)",
                                     0.0, max(10 * float(c["attraction"]), k)))
        if self.collider is not None:
            r = float(sc["collider"]["radius"])
            out.append(self._tunable("collider", "radius", "collider radius (length)", r / 10, r * 10,
                                     name="collider_radius"))
        g = np.asarray(sc["scene"]["gravity"], np.float64)
        gmag = float(np.linalg.norm(g))
        box = sc["box"]
        # with no gravity in the scene: up to the pull that drops a sphere across the box in 10 steps
        top = 10 * gmag if gmag > 0 else 2 * float(np.max(box["hi"] - box["lo"])) / (10 * self.dt) ** 2
        out.append(tunables.Tunable("gravity", "gravity magnitude (length/time^2)", 0.0, top,
                                    lambda: float(np.linalg.norm(self.scene["scene"]["gravity"])), self._set_gravity))
        gd = float(sc["scene"]["global_damping"])
        out.append(self._tunable("scene", "global_damping", "global drag rate gamma (1/time)", 0.0,
                                 max(10 * gd, 1.0 / self.dt)))
        return out

    def _tunable(self, section, key, label, lo, hi, name=None):
        return tunables.Tunable(name or key, label, lo, hi, lambda: float(self.scene[section][key]),
                                lambda v: self._retune(section, key, v))

    def _retune(self, section, key, value):
        """``[section] key = value`` from the next step on: the scene, then what derives from it."""
        tunables.retune_scene(self, section, key, value)
        s = self.scene["scene"]
        if section == "scene":
            tunables.put_entries(self.be, self.ip, self.dtype, {4: math.exp(-s["global_damping"] * self.dt)})
            return
        if self.collider is not None:
            self.collider.retune(self.scene)
        if self.collisions:
            self._set_contact_parameters()
        else:
            self.contact_time = self._collider_contact_time()
        # the substeps follow the contact time (auto), or the time-step check warns
        if self._substeps_request == "auto":
            self._choose_substeps()
        else:
            self.check_time_step()

    def _set_gravity(self, magnitude):
        if getattr(self, "_g_dir", None) is None:
            # the scene's direction, kept through a magnitude of 0
            g = np.asarray(self.scene["scene"]["gravity"], np.float64)
            norm = np.linalg.norm(g)
            self._g_dir = g / norm if norm > 0 else np.array([0.0, 0.0, -1.0])
        g = self._g_dir * magnitude
        tunables.retune_scene(self, "scene", "gravity", g)
        tunables.put_entries(self.be, self.ip, self.dtype, dict(zip((1, 2, 3), self.scene["scene"]["gravity"])))
