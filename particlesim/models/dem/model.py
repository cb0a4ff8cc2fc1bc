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
from ..particles import (SECTION as PARTICLES, check_particles, check_periodic_reach, check_radius_fits,
                         initial_particles)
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
    # Verlet list skin (length units); 0: the 27-cell loop at every force pass
    "skin": (nonneg, 0.0),
}


@register_model("dem")
class DEMModel(Engine):
    """Spheres in a box under gravity with optional spring-dashpot contacts.

    ``[particles]`` places them, ``[collisions]`` (if present) sets the contact model;
    integrators: Euler, symplectic Euler, velocity Verlet (with predicted velocities for
    the velocity-dependent contact terms); ``substeps = 'auto'`` resolves the contact time.
    """

    sections = {"particles": PARTICLES, "collisions": COLLISIONS}
    array_sections = {"pour": POUR}
    conserves_energy = True
    #: True: the contact model reads per-particle radius and mass (set by polydisperse models)
    polydisperse = False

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
        self.predict_velocity = self.collisions and self.integrator == "velocity-verlet"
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

        self.grid = None
        if self.collisions:
            m_eff = contact.effective_mass(self._mass, self._mass)
            k = c["stiffness"]
            if c["restitution"] is not None:
                eta, zeta = 0.0, contact.zeta_from_restitution(c["restitution"])
                eta_eff = 2 * zeta * math.sqrt(m_eff * k)
            else:
                eta = c["damping"] if c["damping"] is not None else 0.0
                zeta, eta_eff = 0.0, eta
            self.contact_time = contact.contact_time(k, m_eff, eta_eff)
            self.mp = self.be.asarray([k, eta, zeta, c["shear"], c["attraction"], 2 * self._radius, m_eff,
                                       eta + 2 * zeta * math.sqrt(m_eff * k)], self.dtype)
            periodic = [b == "periodic" for b in box["boundary"]]
            skin = float(c["skin"])
            # the grid's cells take the list's reach; the list pass tests the contact cutoff
            # the contact force is antisymmetric: on the CPU the list keeps each pair once
            self.nlist = scene_list(self.be, self.precision, scene.source, "collisions", 2 * self._radius, skin,
                                    box, half=True)
            self.grid = UniformGrid(self.be, self.kernel_set, box["lo"], box["hi"], 2 * self._radius + skin,
                                    periodic, c["grid"], c["hash"], self.dtype, n, c["max_per_cell"])
            self._choose_substeps()
            if self.integrator == "velocity-verlet":
                self.compute_forces()
        else:
            self.contact_time = math.inf
            self.substeps = 1 if self._substeps_request == "auto" else int(self._substeps_request)
            self._set_inner_dt()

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
        if self.integrator == "velocity-verlet":
            if self.predict_velocity:
                st = self.state
                with self.timer.phase("integrate"):
                    self.ks.launch("k_verlet_drift_predict", st.n, st["pos"], st["vel"], st["force"],
                                   st["inv_mass"], st["radius"], self.ip, self.bc, st["vel_pred"])
                self.compute_forces("vel_pred")
            else:
                self._integrate("k_verlet_drift")
                self.compute_forces()
            self._integrate("k_verlet_kick")
        else:
            self.compute_forces()
            self._integrate(_INTEGRATOR_KERNELS[self.integrator])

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

    interaction_energy = contact_energy

    # -- checkpoints ---------------------------------------------------------------------------
    def checkpoint_extra(self):
        extra = super().checkpoint_extra()
        if self.pour is not None:
            extra.update(pour_born=self.pour.born.copy(), pour_next_id=np.array([self.pour.next_id], np.int64),
                         pour_at=np.array([self._poured_at], np.int64))
        return extra

    def restore_extra(self, extra):
        super().restore_extra(extra)
        if self.pour is not None and "pour_born" in extra:
            self.pour.born = np.asarray(extra["pour_born"], np.int64).copy()
            self.pour.next_id = int(np.asarray(extra["pour_next_id"])[0])
            self._poured_at = int(np.asarray(extra["pour_at"])[0])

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
        return obs
