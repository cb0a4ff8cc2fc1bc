"""The simulation: a scene composed into a state, a grid, a force model and an integrator.

>>> import particlesim as ps
>>> sim = ps.Simulation(ps.load_scene("cube"), backend="cpu")
>>> sim.run(100)
>>> state = sim.host_state()       # dict of NumPy arrays, positions as (n, 3)
"""
import math
import warnings

import numpy as np

from . import contact, rng
from .backend import get_backend
from .grid import UniformGrid
from .kernels.integrate import OPEN, PERIODIC, REFLECT
from .neighbour_list import scene_list
from .scene import Scene, load_scene
from .state import ParticleState
from .timing import PhaseTimer
from .accuracy import time_step

_BC = {"reflect": REFLECT, "periodic": PERIODIC, "open": OPEN}
_INTEGRATOR_KERNELS = {"euler": "k_euler", "symplectic-euler": "k_symplectic_euler",
                       "velocity-verlet": "k_verlet_drift"}


class TimeStepWarning(UserWarning):
    """dt is a large fraction of the contact time: contacts are under-resolved."""


class EnergyWarning(RuntimeWarning):
    """Energy grew a lot in a scene with no energy source: an unstable run."""


class SimulationError(RuntimeError):
    """The run went wrong (NaN/Inf state); the message names the step and the particle id."""


def initial_particles(scene):
    """Host arrays ``(pos (n,3), vel (n,3), radius (n,), mass (n,), ids (n,))`` for a scene."""
    p, box, seed = scene["particles"], scene["box"], scene["scene"]["seed"]
    n, r = p["count"], p["radius"]
    ids = np.arange(n, dtype=np.int64)
    lo = p["region_lo"] if p["region_lo"] is not None else box["lo"] + r
    hi = p["region_hi"] if p["region_hi"] is not None else box["hi"] - r
    if p["init"] == "explicit":
        pos = np.array(p["positions"], np.float64)
    elif p["init"] == "lattice":
        # the CUDA sample's initGrid: a cube of side ceil(n^(1/3)) sites, x fastest
        spacing = p["spacing"] if p["spacing"] is not None else 2 * r
        side = int(math.ceil(round(n ** (1 / 3), 9)))
        k = np.arange(n)
        idx = np.stack([k % side, (k // side) % side, k // (side * side)], axis=1)
        pos = lo + spacing * idx
        jitter = p["jitter"] if p["jitter"] is not None else 0.01 * r
        u = np.stack([rng.uniform(seed, ids, rng.JITTER, lane=a) for a in range(3)], axis=1)
        pos = pos + (2 * u - 1) * jitter
    else:  # random, uniform in the region
        u = np.stack([rng.uniform(seed, ids, rng.POSITION, lane=a) for a in range(3)], axis=1)
        pos = lo + u * (hi - lo)
    if p["velocities"] is not None:
        vel = np.array(p["velocities"], np.float64)
    else:
        vel = np.tile(p["velocity"], (n, 1))
    if p["mass"] is not None:
        m = p["mass"]
    else:
        m = (p["density"] if p["density"] is not None else 1.0) * 4.0 / 3.0 * math.pi * r ** 3
    return pos, vel, np.full(n, r), np.full(n, m), ids


#: scene ``[scene] model`` name -> Simulation class; models register themselves
MODELS = {}


def register_model(name):
    """Class decorator: ``[scene] model = name`` runs this Simulation subclass."""
    def deco(cls):
        MODELS[name] = cls
        return cls
    return deco


def make_simulation(scene, backend="cpu", precision=None, **kw):
    """Build the Simulation subclass the scene's ``[scene] model`` names (default 'dem')."""
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    from . import models  # noqa: F401  (registers the model classes)
    return MODELS[scene["scene"]["model"]](scene, backend=backend, precision=precision, **kw)


@register_model("dem")
class Simulation:
    """Run a :class:`~particlesim.scene.Scene` on a backend (the DEM/free-particle model).

    Other models subclass this and override :meth:`_step_once`, :meth:`observables`
    and the composition hooks; the state, grid, reductions, checks and output are shared.

    Parameters
    ----------
    scene : Scene or str (built-in name or TOML path)
    backend : 'cpu' | 'cuda'
    precision : 'float32' | 'float64' or None (the scene's)
    profile : bool, time each phase (synchronising the device between phases)
    """

    #: True: the contact model reads per-particle radius and mass (set by polydisperse models)
    polydisperse = False
    #: the Verlet list of the model's pair pass, if it keeps one (None: the 27-cell loop)
    nlist = None

    def _bind_run(self, scene, backend, precision):
        """What every model's set-up starts with: the validated scene (a name, a path or a
        :class:`Scene`), the float type (``precision`` or the scene's) and the backend."""
        if not isinstance(scene, Scene):
            scene = load_scene(scene)
        self.scene = scene
        self.precision = precision or scene["scene"]["precision"]
        self.dtype = np.dtype(self.precision)
        self.be = get_backend(backend)
        self.backend = backend
        return scene

    def __init__(self, scene, backend="cpu", precision=None, profile=False, substeps=None):
        scene = self._bind_run(scene, backend, precision)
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

        pos, vel, radius, mass, ids = initial_particles(scene)
        n = len(pos)
        attrs = ["pos", "vel", "force", "radius", "inv_mass", "id"]
        # velocity-dependent contact forces under Verlet need the predicted velocity
        self.predict_velocity = self.collisions and self.integrator == "velocity-verlet"
        if self.predict_velocity:
            attrs.append("vel_pred")
        self.state = ParticleState(self.be, self.dtype, n, attrs)
        self.state.set(n, pos=pos, vel=vel, force=np.zeros_like(pos), radius=radius,
                       inv_mass=1.0 / mass, id=ids)
        self._mass = float(mass[0])
        self._radius = float(radius.max())

        self.bc = self.be.asarray([_BC[b] for b in box["boundary"]], np.int64)
        damp = math.exp(-s["global_damping"] * self.dt)
        self.ip = self.be.asarray(np.concatenate([[self.dt], s["gravity"], [damp, box["wall_restitution"]],
                                                  box["lo"], box["hi"]]), self.dtype)
        self.timer = PhaseTimer(self.be, profile)
        self.step_count = 0
        self.time = 0.0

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
            self.nlist = scene_list(self.be, self.precision, scene.source, "collisions", 2 * self._radius, skin,
                                    box)
            self.grid = UniformGrid(self.be, self.kernel_set, box["lo"], box["hi"], 2 * self._radius + skin,
                                    periodic, c["grid"], c["hash"], self.dtype, n, c["max_per_cell"])
            self._choose_substeps()
            if self.integrator == "velocity-verlet":
                self.compute_forces()
        else:
            self.contact_time = math.inf
            self.substeps = 1 if self._substeps_request == "auto" else int(self._substeps_request)
            self._set_inner_dt()
        self._energy_ref = None
        self.check_finite()  # rejects a bad initial state, and compiles the check up front

    def kernel_set(self, grid_bindings):
        """The compiled algorithm set for this scene's models plus ``grid_bindings``."""
        b = dict(self.model_bindings)
        b.update(grid_bindings)
        return self.be.kernel_set(self.precision, b)

    def _pair_view(self, arrays, extra=None, reuse=None, own_cutoff=False, timer=None):
        """What a pair pass over the live particles needs: ``(ks, gp, table, order, data)``.

        With a Verlet list: the list (built only when stale, or as ``reuse`` says; see
        :meth:`VerletList.update`) and its parameters; otherwise a fresh grid build. ``ks`` is
        this scene's kernel set with the view's bindings and ``extra`` (another pair term, such
        as an energy); ``own_cutoff`` as in :meth:`VerletList.pass_bindings`."""
        n = self.state.n
        if self.nlist is not None:
            table, order, data = self.nlist.update(self.grid, n, arrays, timer, reuse)
            b, gp = self.nlist.pass_bindings(self.grid, own_cutoff), self.nlist.gp
        else:
            table, order, data = self.grid.build(n, arrays, timer)
            b, gp = self.grid.ks.bindings, self.grid.gp  # after the build: it may fall back to sorting
        return self.kernel_set({**b, **(extra or {})}), gp, table, order, data

    # -- diagnostics ---------------------------------------------------------------------------
    @property
    def n(self):
        return self.state.n

    def dt_over_tc(self):
        """The integration step over the contact time (what contact accuracy depends on)."""
        return self.dt / getattr(self, "substeps", 1) / self.contact_time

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

    def max_speed(self):
        tile, nt = self._tiles()
        out = self.be.zeros(nt, self.dtype)
        self.ks.launch("k_tile_max_speed2", nt, self.state["vel"], self.state.n, tile, out)
        return math.sqrt(float(np.max(self.be.to_host(out)))) if self.state.n else 0.0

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

    # -- the step ------------------------------------------------------------------------------
    def _grid_arrays(self, vel=None):
        st = self.state
        arrays = {"pos": st["pos"], "vel": st["vel"] if vel is None else vel}
        if not self.uniform_spheres:
            arrays.update(radius=st["radius"], inv_mass=st["inv_mass"])
        return arrays

    def compute_forces(self, vel=None, reuse=None):
        """force = sum of pair forces at the current positions (zero without collisions).

        ``vel``: the velocities the contact model sees (default: the state's). With a Verlet
        list (``[collisions] skin > 0``) the pass walks the list, rebuilt when ``reuse`` is
        False or (None) when a sphere has moved more than skin / 2 since the last build."""
        if not self.collisions:
            return
        st = self.state
        ks, gp, table, order, data = self._pair_view(self._grid_arrays(vel), reuse=reuse, timer=self.timer)
        with self.timer.phase("collide"):
            ks.launch("k_pair_force", st.n, gp, self.grid.gi, table, order, data, self.mp, st["force"])

    def _integrate(self, kernel):
        st = self.state
        with self.timer.phase("integrate"):
            self.ks.launch(kernel, st.n, st["pos"], st["vel"], st["force"], st["inv_mass"],
                           st["radius"], self.ip, self.bc)

    def _step_once(self):
        if self.integrator == "velocity-verlet":
            if self.predict_velocity:
                st = self.state
                with self.timer.phase("integrate"):
                    self.ks.launch("k_verlet_drift_predict", st.n, st["pos"], st["vel"], st["force"],
                                   st["inv_mass"], st["radius"], self.ip, self.bc, st["vel_pred"])
                self.compute_forces(st["vel_pred"])
            else:
                self._integrate("k_verlet_drift")
                self.compute_forces()
            self._integrate("k_verlet_kick")
        else:
            self.compute_forces()
            self._integrate(_INTEGRATOR_KERNELS[self.integrator])

    def step(self, nsteps=1):
        """Advance ``nsteps`` time steps."""
        check = self.scene["scene"]["check_every"]
        if self._energy_ref is None and nsteps and (self.step_count % check) + nsteps >= check:
            # the reference energy for the instability check is taken before the first step
            self._energy_ref = (self.step_count, self.total_energy()) if not self.has_energy_source() else ()
        for _ in range(nsteps):
            for _ in range(self.substeps):
                self._step_once()
            self.step_count += 1
            self.time = self.step_count * self.dt
            if self.step_count % check == 0:
                self.check_finite()
                self.check_energy()
                self.check_displacement()

    # -- reductions ----------------------------------------------------------------------------
    def _tiles(self):
        n = max(self.state.n, 1)
        tile = max(1, -(-n // 64))
        return tile, -(-n // tile)

    def kinetic_energy(self):
        """Total kinetic energy, sum of m |v|^2 / 2 (deterministic tile sums)."""
        tile, nt = self._tiles()
        out = self.be.zeros(nt, self.dtype)
        st = self.state
        self.ks.launch("k_tile_kinetic", nt, st["vel"], st["inv_mass"], st.n, tile, out)
        return float(np.sum(self.be.to_host(out), dtype=np.float64))

    def momentum(self):
        """Total momentum (3,)."""
        tile, nt = self._tiles()
        out = self.be.zeros((3, nt), self.dtype)
        st = self.state
        self.ks.launch("k_tile_momentum", nt, st["vel"], st["inv_mass"], st.n, tile, out)
        return np.sum(self.be.to_host(out).astype(np.float64), axis=1)

    def check_finite(self):
        """Raise :class:`SimulationError` naming the step and particle id of the first NaN/Inf."""
        tile, nt = self._tiles()
        out = self.be.zeros(nt, np.int64)
        st = self.state
        self.ks.launch("k_tile_first_nonfinite", nt, st["pos"], st["vel"], st.n, tile, out)
        bad = self.be.to_host(out)
        bad = bad[bad >= 0]
        if len(bad):
            k = int(bad.min())
            pid = int(self.be.to_host(st["id"])[k])
            raise SimulationError(f"non-finite position or velocity at step {self.step_count} "
                                  f"(t = {self.time:g}), particle id {pid}")

    def potential_energy_gravity(self):
        """sum of m (-g . x) measured from the box's lowest point, so >= 0 in a walled box."""
        g = self.scene["scene"]["gravity"]
        if not np.any(g):
            return 0.0
        box = self.scene["box"]
        lowest = np.where(g > 0, box["hi"], box["lo"])
        h = self.state.to_host(["pos", "inv_mass"])
        return float(np.sum(((lowest - h["pos"]) @ g) / h["inv_mass"]))

    def contact_energy(self):
        """Elastic energy stored in the contact springs, sum over pairs of k (D - d)^2 / 2."""
        if self.grid is None:
            return 0.0
        st = self.state
        # through the Verlet list if there is one (built only if stale): the check leaves the
        # list as the force pass would, so a checkpoint's list stays the run's list
        ks, gp, grid, order, data = self._pair_view(self._grid_arrays(),
                                                    {"pair_init": "dem_energy_init", "pair_term": "dem_energy_term"})
        out = self.be.zeros(max(st.n, 1), self.dtype)
        ks.launch("k_pair_scalar", st.n, gp, self.grid.gi, grid, order, data, self.mp, out)
        return float(np.sum(self.be.to_host(out)[:st.n], dtype=np.float64))

    def total_energy(self):
        """Kinetic + gravitational (from the box's lowest point) + contact spring energy."""
        return self.kinetic_energy() + self.potential_energy_gravity() + self.contact_energy()

    def has_energy_source(self):
        """Models that inject energy (emitters, self-propelled boids) override this."""
        return False

    def check_energy(self):
        """Warn (:class:`EnergyWarning`) when kinetic plus gravitational energy grew by more than
        ``energy_growth_limit`` times over the last check interval in a scene without energy
        sources: the signature of an unstable time step."""
        if self.has_energy_source():
            return
        e = self.total_energy()
        ref = self._energy_ref
        self._energy_ref = (self.step_count, e)
        if ref is None:
            return
        if not ref:
            return
        step0, e0 = ref
        limit = self.scene["scene"]["energy_growth_limit"]
        # potential energy is measured from the lowest point of the box, so e >= 0 and a
        # ratio means something
        if e0 > 0 and e > limit * e0:
            warnings.warn(f"{self.scene.source}: energy rose from {e0:.4g} to {e:.4g} between steps "
                          f"{step0} and {self.step_count} with no energy source (dt/t_c = "
                          f"{self.dt_over_tc():.3g}); the time step is probably unstable "
                          "(try --substeps auto)", EnergyWarning, stacklevel=3)

    # -- checkpoints (particlesim.checkpoint) -----------------------------------------------------
    def checkpoint_extra(self):
        """Model state beyond the particle arrays, as a dict of NumPy arrays (override in models,
        adding to this one's)."""
        extra = {}
        if self.nlist is not None and getattr(self, "mpi", None) is None and self.grid is not None:
            # serial runs: the positions of the Verlet list's last build, so a resumed run
            # rebuilds the very same list (under MPI the driver rebuilds after a checkpoint)
            ref = self.nlist.reference(self.grid)
            if ref is not None:
                extra["verlet_list_n"] = np.array([ref[0]], np.int64)
                extra["verlet_list_ref"] = ref[1].astype(np.float64)
        return extra

    def restore_extra(self, extra):
        """Inverse of :meth:`checkpoint_extra`."""
        mpi = getattr(self, "mpi", None)
        if self.nlist is not None and "verlet_list_ref" in extra and (mpi is None or mpi.size == 1):
            self.nlist.restore(int(np.asarray(extra["verlet_list_n"])[0]),
                               np.asarray(extra["verlet_list_ref"]).astype(self.dtype))

    def save_checkpoint(self, path):
        from . import checkpoint
        checkpoint.save(self, path)

    def _after_checkpoint(self):
        # under MPI: a resumed run builds its Verlet list at its first step, and so does the run
        # that wrote the file (both then sum the same pairs in the same order)
        if self.nlist is not None:
            self.nlist.invalidate()

    @classmethod
    def from_checkpoint(cls, path, backend="cpu", **kw):
        from . import checkpoint
        return checkpoint.load(path, backend, **kw)

    def observables(self):
        return {"kinetic_energy": self.kinetic_energy(), "particle_count": float(self.state.n)}

    def host_state(self, names=("pos", "vel", "id")):
        """dict of NumPy arrays of the live particles (vectors as (n, 3))."""
        return self.state.to_host(names)

    # -- running with output -------------------------------------------------------------------
    def open_writer(self, path, overwrite=False):
        from .io import TrajectoryWriter
        box = self.scene["box"]
        return TrajectoryWriter(path, n_capacity=self.state.n, box_lo=box["lo"], box_hi=box["hi"],
                                boundary=box["boundary"], dtype=self.dtype, scene_text=self.scene.text,
                                overwrite=overwrite)

    def write_frame(self, writer):
        h = self.host_state(("pos", "vel", "id"))
        writer.write_frame(self.step_count, self.time, position=h["pos"], velocity=h["vel"],
                           ids=h["id"], count=self.state.n, observables=self.observables())

    def run(self, steps, writer=None, every=None, progress=None):
        """Run ``steps`` steps; with a writer, write frame 0 (if at step 0) and every ``every`` steps.

        ``progress``: optional callable ``progress(done, total)``.
        """
        every = every or self.scene["output"]["every"]
        if writer is not None and self.step_count == 0:
            self.write_frame(writer)
        done = 0
        while done < steps:
            chunk = min(steps - done, every - self.step_count % every)
            self.step(chunk)
            done += chunk
            if writer is not None and self.step_count % every == 0:
                self.write_frame(writer)
            if progress is not None:
                progress(done, steps)
        self.be.synchronize()
