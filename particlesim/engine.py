"""The engine: what every model shares - state, step loop, checks, reductions, output, checkpoints.

A model is a subclass of :class:`Engine` in its own package under ``particlesim/models/``
(its kernels and scene sections beside it), registered with
:func:`~particlesim.model_registry.register_model`. It declares:

- ``sections`` / ``array_sections``: its scene sections (key -> (checker, default)), validated
  at load time with the core ones, and ``check_scene(scene)`` for its cross-checks;
- its attributes, registered with roles (:func:`particlesim.state.register_attribute`);
- its neighbour needs: a grid (and Verlet list) it builds in :meth:`setup`, walked through
  :meth:`pair_view` inside the context's ``pair_pass`` block, or none;
- :meth:`setup` (state, parameters), :meth:`_step_once` (one substep), ``frame_names`` /
  :meth:`frame_extra` (its trajectory fields), :meth:`observables`, its energy
  (``conserves_energy`` and :meth:`interaction_energy`) and checkpoint extras.

The step is written against ``self.ctx`` (:mod:`particlesim.context`): the serial context
or the MPI one, with the same interface, so the model runs under ``mpirun`` unchanged.

>>> import particlesim as ps
>>> sim = ps.Simulation(ps.load_scene("cube"), backend="cpu")   # the scene's model
>>> sim.run(100)
>>> state = sim.host_state()       # dict of NumPy arrays, positions as (n, 3)
"""
import contextlib
import math
import warnings

import numpy as np

from .backend import get_backend
from .context import SerialContext
from .kernels.integrate import OPEN, PERIODIC, REFLECT
from .model_registry import get_model
from .scene import Scene, load_scene
from .timing import PhaseTimer

_NO_BAD = np.iinfo(np.int64).max
#: ``[box] boundary`` -> the integrators' boundary code
BOUNDARY_CODES = {"reflect": REFLECT, "periodic": PERIODIC, "open": OPEN}


def wall_bindings(boundary):
    """The integrators' per-axis walls for ``[box] boundary`` (three names): ``wall_x ->
    wall_reflect`` and so on (kernels/integrate.py), so the step holds no run-time mode test."""
    return {f"wall_{a}": f"wall_{b}" for a, b in zip("xyz", boundary)}


class TimeStepWarning(UserWarning):
    """dt is a large fraction of the contact time: contacts are under-resolved."""


class EnergyWarning(RuntimeWarning):
    """Energy grew a lot in a scene with no energy source: an unstable run."""


class SimulationError(RuntimeError):
    """The run went wrong (NaN/Inf state); the message names the step and the particle id."""


class EnergyBlowUp(SimulationError):
    """The energy of a scene with no energy source grew past ``[scene] energy_growth_limit``
    times within a check interval: the run is unstable (``[scene] energy_check = "stop"``)."""


def make_simulation(scene, backend="cpu", precision=None, **kw):
    """Build the model the scene's ``[scene] model`` names (default 'dem')."""
    return Engine(scene, backend=backend, precision=precision, **kw)


class Engine:
    """Run a :class:`~particlesim.scene.Scene` on a backend.

    ``Engine(scene, ...)`` (also spelled ``Simulation``) builds the model class the scene
    names; a model class can be built directly too.

    Parameters
    ----------
    scene : Scene or str (built-in name or TOML path)
    backend : 'cpu' | 'cuda'
    precision : 'float32' | 'float64' or None (the scene's)
    profile : bool, time each phase (synchronising the device between phases)
    substeps : int, 'auto' or None (the scene's); models without contacts take 1
    """

    #: the ``[scene] model`` name (set by register_model)
    model_name = None
    #: the model's scene sections: name -> key -> (checker, default)
    sections = {}
    #: the model's array-of-tables sections (``[[name]]``)
    array_sections = {}
    #: the energy check applies (no energy source in the model)
    conserves_energy = False
    #: the fields of a trajectory frame (state attributes; pos, vel, id first)
    frame_names = ("pos", "vel", "id")
    #: name -> registered algorithm: the model's bindings in every kernel set of the scene
    model_bindings = {}
    substeps = 1
    grid = None
    #: the Verlet list of the model's pair pass, if it keeps one (None: the 27-cell loop)
    nlist = None
    collisions = False
    contact_time = math.inf

    def __new__(cls, scene=None, *args, **kw):
        if cls is Engine:
            # Simulation(scene): the model the scene names
            sc = scene if isinstance(scene, Scene) else load_scene(scene)
            cls = get_model(sc["scene"]["model"])
        return super().__new__(cls)

    def __init__(self, scene, backend="cpu", precision=None, profile=False, substeps=None):
        scene = self._bind_run(scene, backend, precision)
        self.timer = PhaseTimer(self.be, profile)
        self.step_count = 0
        self.time = 0.0
        self._energy_ref = None
        self.ctx = SerialContext(self)
        self.ks = self.kernel_set({})
        self.setup(substeps)
        self.check_finite()  # rejects a bad initial state, and compiles the check up front

    @classmethod
    def check_scene(cls, scene):
        """The model's cross-checks of a validated scene (raise SceneError)."""

    def setup(self, substeps):
        """Build the model's state, grid and parameters (``substeps`` as given to the engine)."""
        raise NotImplementedError

    def _step_once(self):
        """One (sub)step of the model."""
        raise NotImplementedError

    def _bind_run(self, scene, backend, precision):
        """The validated scene (a name, a path or a :class:`Scene`), the float type
        (``precision`` or the scene's) and the backend."""
        if not isinstance(scene, Scene):
            scene = load_scene(scene)
        self.scene = scene
        self.precision = precision or scene["scene"]["precision"]
        self.dtype = np.dtype(self.precision)
        self.be = get_backend(backend)
        self.backend = backend
        return scene

    def kernel_set(self, grid_bindings):
        """The compiled algorithm set for this scene's models plus ``grid_bindings``."""
        # looked up several times a step: a memo keyed on the bindings as given (the sorted key
        # and merged dicts of the backend's own cache cost 5 us a call)
        key = (tuple(self.model_bindings.items()), tuple(grid_bindings.items()))
        memo = self.__dict__.setdefault("_kernel_set_memo", {})
        ks = memo.get(key)
        if ks is None:
            b = dict(self.model_bindings)
            b.update(wall_bindings(self.scene["box"]["boundary"]))
            b.update(grid_bindings)
            ks = memo[key] = self.be.kernel_set(self.precision, b)
        return ks

    def _box_parameters(self, dt, gravity=(0.0, 0.0, 0.0), damping=1.0):
        """``(ip, bc)`` for the integrators (kernels/integrate.py): ``ip = [dt, g (3), velocity
        factor per step, wall restitution, box lo (3), box hi (3)]`` in the run's float type and
        the boundary code of each axis."""
        box = self.scene["box"]
        bc = self.be.asarray([BOUNDARY_CODES[b] for b in box["boundary"]], np.int64)
        ip = self.be.asarray(np.concatenate([[dt], gravity, [damping, box["wall_restitution"]], box["lo"],
                                             box["hi"]]), self.dtype)
        return ip, bc

    # -- neighbourhoods ------------------------------------------------------------------------
    def pair_view(self, arrays, extra=None, reuse=None, own_cutoff=False, timer=None, again=False):
        """What a pair pass over the live particles needs: ``(ks, gp, table, order, data)``.

        With a Verlet list: the list (built only when stale, or as ``reuse`` says; see
        :meth:`VerletList.update`) and its parameters; otherwise a fresh grid build.
        ``again``: a later pass of the same step over the same particles (the neighbourhood
        is not built again: ``data`` is re-gathered in the last build's order). ``ks`` is
        this scene's kernel set with the view's bindings and ``extra`` (another pair term,
        such as an energy); ``own_cutoff`` as in :meth:`VerletList.pass_bindings`."""
        n = self.state.n
        if self.nlist is not None:
            table, order, data = self.nlist.update(self.grid, n, arrays, timer, True if again else reuse)
            b, gp = self.nlist.pass_bindings(self.grid, own_cutoff), self.nlist.gp
        else:
            build = self.grid.regather if again else self.grid.build
            table, order, data = build(n, arrays, timer)
            b, gp = self.grid.ks.bindings, self.grid.gp  # after the build: it may fall back to sorting
        return self.kernel_set({**b, **(extra or {})}), gp, table, order, data

    # the name the models have always used
    _pair_view = pair_view

    # -- diagnostics ---------------------------------------------------------------------------
    @property
    def n(self):
        return self.state.n

    def dt_over_tc(self):
        """The integration (sub)step over the contact time (0 for a model without contacts)."""
        return self.dt / self.substeps / self.contact_time

    def _tiles(self):
        return self._reduction().tiles(self.state.n)

    def _reduction(self):
        """The engine's :class:`particlesim.reduction.TileReduction` (tiles, partial buffers)."""
        r = getattr(self, "_tile_reduction", None)
        if r is None or r.ks is not self.ks:
            from .reduction import TileReduction
            r = self._tile_reduction = TileReduction(self.be, self.ks)
        return r

    def max_speed(self):
        """The largest speed over all particles (every rank's: collective under MPI)."""
        tile, nt = self._tiles()
        red = self._reduction()
        out = red.partials("max", nt, self.dtype)
        self.ks.launch("k_tile_max_speed2", nt, self.state["vel"], self.state.n, tile, out)
        v2 = float(np.max(red.finish("max", out, nt))) if self.state.n else 0.0
        return math.sqrt(self.ctx.allreduce(v2, "max"))

    def kinetic_energy(self):
        """Kinetic energy of this process's particles, sum of m |v|^2 / 2 (unit mass for models
        without ``inv_mass``; deterministic tile sums)."""
        tile, nt = self._tiles()
        red = self._reduction()
        out = red.partials("sum", nt, self.dtype)
        st = self.state
        if "inv_mass" in st.names:
            self.ks.launch("k_tile_kinetic", nt, st["vel"], st["inv_mass"], st.n, tile, out)
        else:
            self.ks.launch("k_tile_kinetic_unit", nt, st["vel"], st.n, tile, out)
        return float(np.sum(red.finish("sum", out, nt), dtype=np.float64))

    def momentum(self):
        """Total momentum (3,) of this process's particles."""
        tile, nt = self._tiles()
        red = self._reduction()
        out = red.partials("sum3", nt, self.dtype)
        st = self.state
        self.ks.launch("k_tile_momentum", nt, st["vel"], st["inv_mass"], st.n, tile, out)
        return np.sum(red.finish("sum3", out, nt).astype(np.float64), axis=1)

    def check_finite(self):
        """Raise :class:`SimulationError` naming the step and particle id of the first NaN/Inf
        (under MPI on every rank, naming the lowest bad id of all ranks)."""
        tile, nt = self._tiles()
        red = self._reduction()
        out = red.partials("min_index", nt, np.int64)
        st = self.state
        self.ks.launch("k_tile_first_nonfinite", nt, st["pos"], st["vel"], st.n, tile, out)
        bad = red.finish("min_index", out, nt)
        bad = bad[bad >= 0]
        pid = _NO_BAD
        if len(bad):
            pid = int(self.be.to_host(st["id"])[int(bad.min())])
        worst = self.ctx.allreduce(pid, "min")
        if worst != _NO_BAD:
            hint = f"; {self._instability_hint()}" if self.dt_over_tc() > 0.2 else ""
            raise SimulationError(f"non-finite position or velocity at step {self.step_count} "
                                  f"(t = {self.time:g}), particle id {worst}{hint}")

    def potential_energy_gravity(self):
        """sum of m (-g . x) of this process's particles, measured from the box's lowest point
        (so >= 0 in a walled box)."""
        g = self.scene["scene"]["gravity"]
        if not np.any(g):
            return 0.0
        box = self.scene["box"]
        lowest = np.where(g > 0, box["hi"], box["lo"])
        st = self.state
        h = st.to_host(["pos", "inv_mass"] if "inv_mass" in st.names else ["pos"])
        m = 1.0 / h["inv_mass"] if "inv_mass" in h else 1.0
        return float(np.sum(((lowest - h["pos"]) @ g) * m))

    def interaction_energy(self):
        """Energy stored in the model's interactions, over all particles (collective)."""
        return 0.0

    def total_energy(self):
        """Kinetic + gravitational (from the box's lowest point) + interaction energy of the
        whole system (collective under MPI)."""
        local = self.kinetic_energy() + self.potential_energy_gravity()
        return self.ctx.allreduce(local) + self.interaction_energy()

    def has_energy_source(self):
        return not self.conserves_energy

    def _instability_hint(self):
        """What the energy warning suggests (a model with a time-step criterion says more)."""
        return "the time step is probably unstable"

    def fastest_particle(self):
        """``(speed, id)`` of the fastest particle of the whole system (collective under MPI)."""
        st = self.state
        speed, pid = 0.0, -1
        if st.n:
            v = st.to_host(("vel", "id"))
            s2 = np.einsum("ij,ij->i", v["vel"].astype(np.float64), v["vel"].astype(np.float64))
            k = int(np.argmax(s2))
            speed, pid = float(math.sqrt(s2[k])), int(v["id"][k])
        return self.ctx.allreduce((speed, pid), "max")

    def check_energy(self):
        """Stop the run (:class:`EnergyBlowUp`) or warn (:class:`EnergyWarning`), as
        ``[scene] energy_check`` says, when the total energy grew by more than
        ``energy_growth_limit`` times over the last check interval in a scene without energy
        sources: the signature of an unstable time step. Collective under MPI."""
        policy = self.scene["scene"]["energy_check"]
        if not self.conserves_energy or policy == "off":
            return
        e = self.total_energy()
        ref = self._energy_ref
        self._energy_ref = (self.step_count, e)
        if not ref:
            return
        msg = self._energy_blown(ref, e, self.scene["scene"]["energy_growth_limit"])
        if msg is None:
            return
        msg = f"{self.scene.source}: {msg} ({self._instability_hint()})"
        if policy == "warn":
            warnings.warn(msg, EnergyWarning, stacklevel=3)
            return
        speed, pid = self.fastest_particle()
        raise EnergyBlowUp(f"{msg}; the fastest particle is id {pid} at speed {speed:.4g} (set [scene] "
                           "energy_check = \"warn\" to run on)")

    def _energy_blown(self, ref, e, limit):
        """The energy test of :meth:`check_energy`: None while ``e`` is fine, else what went
        wrong. ``ref``: ``(step, energy)`` of the previous check. Here the growth over one
        interval: potential energy is measured from the lowest point of the box, so e >= 0 and a
        ratio means something (a bound system with E < 0, n-body, tests its drift instead)."""
        step0, e0 = ref
        if not (e0 > 0 and (e > limit * e0 or not math.isfinite(e))):
            return None
        return (f"energy rose from {e0:.4g} to {e:.4g} between steps {step0} and {self.step_count} "
                "with no energy source")

    def check_displacement(self):
        """At each check: the model's test of how far particles move per step (none here)."""

    def run_checks(self):
        """The checks every ``[scene] check_every`` steps (every rank at the same step)."""
        self.check_finite()
        self.check_energy()
        self.check_displacement()

    # -- the step ------------------------------------------------------------------------------
    def step(self, nsteps=1):
        """Advance ``nsteps`` time steps."""
        check = self.scene["scene"]["check_every"]
        if self._energy_ref is None and nsteps:
            # the reference energy for the instability check: before the first step, however
            # the run is cut into calls (output intervals), so that every check compares
            # check_every steps of growth
            self._energy_ref = (self.step_count, self.total_energy()) if self.conserves_energy else ()
        tuner = self.thread_tuner()
        with tuner.stepping() if tuner is not None else contextlib.nullcontext():
            for _ in range(nsteps):
                if tuner is None:
                    self._advance()
                else:
                    tuner.timed(self._advance)
                if self.step_count % check == 0:
                    self.run_checks()

    def _advance(self):
        for _ in range(self.substeps):
            self._step_once()
        self.step_count += 1
        self.time = self.step_count * self.dt

    def thread_tuner(self):
        """The run's :class:`particlesim.thread_tuner.ThreadTuner` (all threads or one, whichever
        steps faster), or None: one thread, the CUDA backend, ``PARTICLESIM_ADAPT_THREADS=0``."""
        t = getattr(self, "_thread_tuner", False)
        if t is False:
            import numba
            from . import thread_tuner
            t = None
            if thread_tuner.enabled(self.be.name) and numba.get_num_threads() > 1:
                t = thread_tuner.ThreadTuner()
            self._thread_tuner = t
        return t

    # -- live-tunable parameters (particlesim.tunables) -----------------------------------------
    def tunables(self):
        """The model's live-tunable parameters: name -> {"value", "min", "max", "label"}."""
        from . import tunables
        return tunables.describe(self)

    def set_tunable(self, name, value):
        """Set a tunable for the next step on (no recompile): KeyError for an unknown name,
        ValueError for a value outside its [min, max]. Under MPI every rank makes the same call."""
        from . import tunables
        tunables.set_value(self, name, value)

    # -- checkpoints (particlesim.checkpoint) -----------------------------------------------------
    def checkpoint_extra(self):
        """Model state beyond the particle arrays, as a dict of NumPy arrays (models add to it)."""
        extra = {}
        if self.nlist is not None and not self.ctx.parallel and self.grid is not None:
            # serial runs: the positions of the Verlet list's last build, so a resumed run
            # rebuilds the very same list (under MPI the driver rebuilds after a checkpoint)
            ref = self.nlist.reference(self.grid)
            if ref is not None:
                extra["verlet_list_n"] = np.array([ref[0]], np.int64)
                extra["verlet_list_ref"] = ref[1].astype(np.float64)
        return extra

    def restore_extra(self, extra):
        """Inverse of :meth:`checkpoint_extra`."""
        if self.nlist is not None and "verlet_list_ref" in extra and self.ctx.size == 1:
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

    # -- output --------------------------------------------------------------------------------
    def observables(self):
        """Scalars written with each frame (of the state this process holds: under MPI the
        driver calls this on the gathered state, so no collective may be used here)."""
        return {"kinetic_energy": self.kinetic_energy(), "particle_count": float(self.state.n)}

    def host_state(self, names=("pos", "vel", "id")):
        """dict of NumPy arrays of the live particles (vectors as (n, 3))."""
        return self.state.to_host(names)

    def frame_extra(self, h):
        """The extra per-particle fields of a frame (name -> (n, ...) array) from the host
        arrays ``h`` of :attr:`frame_names`."""
        return {}

    def open_writer(self, path, overwrite=False):
        from .io import open_trajectory
        return open_trajectory(self, path, max(self.state.n, 1), overwrite=overwrite)

    def write_frame(self, writer):
        """Append the current frame to ``writer``, after the NaN/Inf check: a frame with a
        non-finite position or velocity is never written (:class:`SimulationError`)."""
        self.check_finite()
        self._write_frame(writer)

    def _write_frame(self, writer):
        """The frame of the state this process holds (no collective: under MPI rank 0 calls it on
        the gathered state)."""
        h = self.host_state(self.frame_names)
        extra = self.frame_extra(h)
        writer.write_frame(self.step_count, self.time, position=h["pos"], velocity=h["vel"], ids=h["id"],
                           count=self.state.n, observables=self.observables(), extra=extra or None)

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
