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
from .scene import Scene, load_scene
from .state import ParticleState
from .timing import PhaseTimer

_BC = {"reflect": REFLECT, "periodic": PERIODIC, "open": OPEN}
_INTEGRATOR_KERNELS = {"euler": "k_euler", "symplectic-euler": "k_symplectic_euler",
                       "velocity-verlet": "k_verlet_drift"}


class TimeStepWarning(UserWarning):
    """dt is a large fraction of the contact time: contacts are under-resolved."""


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

    def __init__(self, scene, backend="cpu", precision=None, profile=False):
        if not isinstance(scene, Scene):
            scene = load_scene(scene)
        self.scene = scene
        s = scene["scene"]
        self.precision = precision or s["precision"]
        self.dtype = np.dtype(self.precision)
        self.be = get_backend(backend)
        self.backend = backend
        self.integrator = s["integrator"]
        self.dt = s["dt"]
        self.collisions = scene.has_collisions
        c, box = scene["collisions"], scene["box"]

        # compose: only the grid and pair model this scene uses are bound (and compiled)
        self.model_bindings = {}
        if self.collisions:
            self.model_bindings.update(pair_init="dem_init", pair_term="dem_term")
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
            self.mp = self.be.asarray([k, eta, zeta, c["shear"], c["attraction"]], self.dtype)
            periodic = [b == "periodic" for b in box["boundary"]]
            self.grid = UniformGrid(self.be, self.kernel_set, box["lo"], box["hi"], 2 * self._radius, periodic,
                                    c["grid"], c["hash"], self.dtype, n, c["max_per_cell"])
            self.check_time_step()
            if self.integrator == "velocity-verlet":
                self.compute_forces()
        else:
            self.contact_time = math.inf
        self.check_finite()  # rejects a bad initial state, and compiles the check up front

    def kernel_set(self, grid_bindings):
        """The compiled algorithm set for this scene's models plus ``grid_bindings``."""
        b = dict(self.model_bindings)
        b.update(grid_bindings)
        return self.be.kernel_set(self.precision, b)

    # -- diagnostics ---------------------------------------------------------------------------
    @property
    def n(self):
        return self.state.n

    def dt_over_tc(self):
        return self.dt / self.contact_time

    def check_time_step(self):
        """Warn when ``dt > max_dt_fraction * t_c`` (contacts resolved by too few steps)."""
        frac = self.scene["scene"]["max_dt_fraction"]
        if self.dt > frac * self.contact_time:
            warnings.warn(f"{self.scene.source}: dt = {self.dt:g} is {self.dt_over_tc():.3g} t_c "
                          f"(t_c = {self.contact_time:.4g}); the limit is {frac:g} t_c. Contacts are "
                          f"under-resolved; explicit schemes go unstable near dt ~ t_c/pi.",
                          TimeStepWarning, stacklevel=3)

    # -- the step ------------------------------------------------------------------------------
    def _grid_arrays(self, vel=None):
        st = self.state
        return {"pos": st["pos"], "vel": st["vel"] if vel is None else vel, "radius": st["radius"],
                "inv_mass": st["inv_mass"]}

    def compute_forces(self, vel=None):
        """force = sum of pair forces at the current positions (zero without collisions).

        ``vel``: the velocities the contact model sees (default: the state's)."""
        if not self.collisions:
            return
        st = self.state
        grid, order, data = self.grid.build(st.n, self._grid_arrays(vel), self.timer)
        with self.timer.phase("collide"):
            self.grid.ks.launch("k_pair_force", st.n, self.grid.gp, self.grid.gi, grid, order, data,
                           self.mp, st["force"])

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
        for _ in range(nsteps):
            self._step_once()
            self.step_count += 1
            self.time = self.step_count * self.dt
            if self.step_count % check == 0:
                self.check_finite()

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
