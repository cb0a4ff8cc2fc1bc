"""SPH fluids: Mueller et al. 2003 and weakly compressible SPH as one model's options.

``[scene] model = "sph"``, ``[sph] solver = "mueller" | "wcsph"``. The step, written once
against the step context (serial or MPI):

1. births from the ``[[emitters]]`` (lattice layers of a nozzle; ids and shares as the
   Reeves emitters make them: ``ctx.share``, a global id counter);
2. inside one ``pair_pass`` block: the density pass (summation: ``rho = sum m W``, then the
   pressure; the ghosts' density and pressure refreshed), or the pressure from the density
   the continuity equation carries; then the force pass (pressure, viscosity, surface
   tension; for WCSPH also ``d rho / dt``), re-gathering without a second sort;
3. the time step: symplectic Euler, or a predictor-corrector (a second pair pass at the
   midpoint); with ``adaptive_dt`` the scene's ``dt`` is cut into substeps that keep the CFL,
   force and viscous limits, chosen from global maxima (the same on every rank).

Walls of the box and obstacles (spheres, glasses) are boundary particles (Akinci et al. 2012:
volume weights ``psi_b = rho0 / sum_b' W_bb'``, pressure mirroring), fixed, in the same state
as the fluid (``sph_kind = 1``); they are never integrated and never move between ranks.
"""
import math
import warnings

import numpy as np

from ...engine import Engine, TimeStepWarning
from ...grid import UniformGrid
from ...kernels.integrate import OPEN
from ...kernels.sph import kernel_sigma, kernel_support
from ...model_registry import register_model
from ...neighbour_list import scene_list
from ...scene import SceneError
from ...state import ParticleState, register_attribute
from . import geometry as geo
from . import kernels as K
from .schema import ARRAY_SECTIONS, SPH

register_attribute("sph_kind", 1, np.int64, "persistent")   # 0 fluid, 1 boundary
register_attribute("sph_mass", 1, "real", "persistent")     # m (fluid) or psi_b (boundary)
register_attribute("sph_rho", 1, "real", "persistent")      # density (a state variable of continuity WCSPH)
register_attribute("sph_p", 1, "real", "ghost")             # pressure (sent with ghosts, refreshed)
register_attribute("sph_acc", 3, "real", "scratch")         # acceleration less gravity, of the last pass
register_attribute("sph_drho", 1, "real", "scratch")        # d rho / dt of the last pass
register_attribute("sph_x0", 3, "real", "ghost")            # predictor-corrector: x, v, rho at the step's start
register_attribute("sph_v0", 3, "real", "ghost")
register_attribute("sph_r0", 1, "real", "ghost")

#: the expected top speed is sqrt(2 g H); the speed of sound must be at least this many times it
MACH_FACTOR = 10.0
#: force and viscous time-step limits (Monaghan 1992; Morris et al. 1997)
FORCE_LIMIT = 0.25
VISCOUS_LIMIT = 0.125


def kernel_names(sc):
    """``(density kernel, gradient kernel)`` families of the scene's solver."""
    s = sc["sph"]
    if s["solver"] == "mueller":
        return "poly6", "spiky"
    return s["kernel"], s["kernel"]


#: default kernel length over the spacing: the smallest for which the summed density of a
#: lattice is rho0 within 1 % in 2-D and 3-D (poly6 at a support of 2 dx is 1.5 % off in 2-D,
#: Wendland C2 at 2 dx 3.4 %; tests/test_sph.py)
DEFAULT_H = {"mueller": 2.4, "cubic": 1.0, "wendland": 1.5}


def kernel_length(sc):
    """The ``h`` the kernels take: [sph] h, or :data:`DEFAULT_H` x spacing (Mueller: the support
    radius; cubic spline and Wendland C2: the smoothing length, support 2 h)."""
    s = sc["sph"]
    if s["h"] is not None:
        return float(s["h"])
    key = "mueller" if s["solver"] == "mueller" else s["kernel"]
    return DEFAULT_H[key] * float(s["spacing"])


def support(sc):
    w, _ = kernel_names(sc)
    return kernel_support(w, kernel_length(sc))


def fluid_height(sc):
    """The largest drop of any fluid onto the box's lowest face along gravity (0 without
    gravity): blocks from their top, emitters from their nozzle (plus the nozzle's speed)."""
    g = np.asarray(sc["scene"]["gravity"], float)
    if not np.any(g):
        return 0.0
    up = geo.up_vector(g)
    box = sc["box"]
    floor = min(float(np.dot(c, up)) for c in _corners(box))
    tops = [max(float(np.dot(c, up)) for c in _corners({"lo": np.maximum(b["lo"], box["lo"]),
                                                        "hi": np.minimum(b["hi"], box["hi"])}))
            for b in sc["fluid"]]
    tops += [float(np.dot(e["center"], up)) for e in sc["emitters"]]
    return max([t - floor for t in tops] + [0.0])


def _corners(box):
    lo, hi = np.asarray(box["lo"], float), np.asarray(box["hi"], float)
    return [np.array([(hi if (c >> a) & 1 else lo)[a] for a in range(3)]) for c in range(8)]


def expected_speed(sc):
    """The largest speed the scene should reach: [sph] max_velocity, else sqrt(2 |g| H) for its
    highest fall H, the emitters' speeds and the blocks' initial velocities."""
    s = sc["sph"]
    if s["max_velocity"] is not None:
        return float(s["max_velocity"])
    g = float(np.linalg.norm(sc["scene"]["gravity"]))
    v = math.sqrt(2 * g * fluid_height(sc))
    for e in sc["emitters"]:
        v = max(v, math.sqrt(e["speed"] ** 2 + 2 * g * fluid_height(sc)))
    for b in sc["fluid"]:
        v = max(v, float(np.linalg.norm(b["velocity"])) + math.sqrt(2 * g * fluid_height(sc)))
    return v


def sound_speed(sc):
    s = sc["sph"]
    if s["sound_speed"] is not None:
        return float(s["sound_speed"])
    if s["solver"] == "mueller" and s["stiffness"] is not None:
        return math.sqrt(float(s["stiffness"]))
    v = expected_speed(sc)
    return MACH_FACTOR * v if v > 0 else 1.0


def default_viscosity(sc):
    """Mueller's mu when not given: the viscosity alpha = 0.1 artificial viscosity amounts to,
    mu = rho0 alpha h c0 / (2 (d + 2)) (Monaghan 2005), with h the support / 2."""
    s = sc["sph"]
    return float(s["rest_density"]) * 0.1 * 0.5 * support(sc) * sound_speed(sc) / (2 * (s["dims"] + 2))


def time_step_limit(sc, vmax, amax):
    """The largest stable step: CFL ``cfl (support/2) / (c0 + vmax)``, force
    ``0.25 sqrt((support/2) / amax)`` and (Mueller) viscous ``0.125 (support/2)^2 / nu``."""
    s = sc["sph"]
    he = 0.5 * support(sc)
    lim = s["cfl"] * he / (sound_speed(sc) + vmax)
    if amax > 0:
        lim = min(lim, FORCE_LIMIT * math.sqrt(he / amax))
    if s["solver"] == "mueller":
        mu = s["viscosity"] if s["viscosity"] is not None else default_viscosity(sc)
        nu = mu / float(s["rest_density"])
        if nu > 0:
            lim = min(lim, VISCOUS_LIMIT * he * he / nu)
    return lim


@register_model("sph")
class SPHModel(Engine):
    """Lagrangian fluid: fluid particles on lattice blocks or from emitters, boundary particles
    for the walls and obstacles (docs/sph.md)."""

    sections = {"sph": SPH}
    array_sections = ARRAY_SECTIONS
    conserves_energy = False  # artificial viscosity and inflows

    # -- scene checks ----------------------------------------------------------------------------
    @classmethod
    def check_scene(cls, sc):
        src, s = sc.source, sc["sph"]
        if s["spacing"] is None:
            raise SceneError(src, "sph", "spacing", "is required (the fluid lattice's particle spacing)")
        if s["dims"] not in (2, 3):
            raise SceneError(src, "sph", "dims", f"must be 2 or 3, got {s['dims']}")
        dx = float(s["spacing"])
        h = kernel_length(sc)
        if h < dx * (1 - 1e-9):
            raise SceneError(src, "sph", "h", f"{h:g} is smaller than the particle spacing {dx:g}: the kernel "
                                              "would see almost no neighbours (use h >= spacing)")
        for k, b in enumerate(sc["fluid"]):
            for key in ("lo", "hi"):
                if b[key] is None:
                    raise SceneError(src, f"fluid #{k}", key, "is required")
            if np.any(b["hi"][:s["dims"]] <= b["lo"][:s["dims"]]):
                raise SceneError(src, f"fluid #{k}", "hi", "must exceed lo on every axis")
        for k, e in enumerate(sc["emitters"]):
            for key in ("center", "radius", "speed"):
                if e[key] is None:
                    raise SceneError(src, f"emitters #{k}", key, "is required")
            if s["dims"] == 2 and abs(e["direction"][2]) > 1e-12:
                raise SceneError(src, f"emitters #{k}", "direction", "must lie in the x-y plane in 2-D")
        if not sc["fluid"] and not sc["emitters"]:
            raise SceneError(src, "fluid", None, "the scene has no fluid: give a [[fluid]] block or an [[emitters]]")
        box = sc["box"]
        cut = support(sc) + (s["skin"] if s["skin"] is not None else 0.1 * support(sc))
        ext = box["hi"] - box["lo"]
        for a in range(3):
            if box["boundary"][a] == "periodic" and ext[a] < 2 * cut and (a < s["dims"]):
                raise SceneError(src, "box", "boundary", f"a periodic axis must be at least twice the kernel "
                                                         f"support plus skin ({cut:g}) long, got {ext[a]:g}")
        v = expected_speed(sc)
        c0 = sound_speed(sc)
        if s["solver"] == "wcsph" and s["sound_speed"] is not None and c0 < MACH_FACTOR * v * (1 - 1e-9):
            raise SceneError(src, "sph", "sound_speed",
                             f"{c0:g} is too low for this scene: its fluid can reach {v:.4g} (sqrt(2 g H) for its "
                             f"fall of {fluid_height(sc):.4g}, or [sph] max_velocity), and a weakly compressible "
                             f"fluid needs c0 >= {MACH_FACTOR:g} x that = {MACH_FACTOR * v:.4g} (density within 1 %)")
        if s["solver"] == "mueller" and s["stiffness"] is not None and math.sqrt(s["stiffness"]) < MACH_FACTOR * v:
            warnings.warn(f"{src}: [sph] stiffness {s['stiffness']:g}: the speed of sound sqrt(k) = "
                          f"{math.sqrt(s['stiffness']):.4g} is below {MACH_FACTOR:g} x the expected top speed "
                          f"{v:.4g}: the fluid will compress noticeably", TimeStepWarning, stacklevel=2)
        if not s["adaptive_dt"]:
            g = float(np.linalg.norm(sc["scene"]["gravity"]))
            lim = time_step_limit(sc, v, g)
            if sc["scene"]["dt"] > lim * (1 + 1e-9):
                raise SceneError(src, "scene", "dt", f"{sc['scene']['dt']:g} exceeds the SPH time-step limit "
                                                     f"{lim:.4g} (CFL {s['cfl']:g}, c0 = {c0:.4g}); lower dt or "
                                                     "set [sph] adaptive_dt = true")

    # -- set-up ------------------------------------------------------------------------------------
    def setup(self, substeps):
        sc = self.scene
        s, box = sc["sph"], sc["box"]
        self.dims = int(s["dims"])
        self.solver = s["solver"]
        self.dt = float(sc["scene"]["dt"])
        self.substeps = 1
        self.dx = dx = float(s["spacing"])
        self.rho0 = float(s["rest_density"])
        self.h = kernel_length(sc)
        self.support = support(sc)
        self.c0 = sound_speed(sc)
        self.continuity = self.solver == "wcsph" and s["density"] == "continuity"
        self.up = geo.up_vector(sc["scene"]["gravity"])
        self.gravity = np.asarray(sc["scene"]["gravity"], float)
        if self.dims == 2:
            self.gravity = self.gravity.copy()
            self.gravity[2] = 0.0
        wk, gk = kernel_names(sc)
        eos = "eos_linear" if self.solver == "mueller" else "eos_tait"
        self.model_bindings = {"sph_w": f"{wk}_w", "sph_dw": f"{gk}_dw", "sph_eos": eos}
        self.ks = self.kernel_set({})
        self.layers = int(s["boundary_layers"]) if s["boundary_layers"] is not None else \
            (1 if s["boundary_volume"] == "akinci" else int(math.ceil(self.support / dx - 1e-9)))

        # -- particles: fluid blocks, then boundary particles ---------------------------------
        fluid, fvel, frho = [], [], []
        mass = self.rho0 * dx ** self.dims
        self.mass = mass
        stiffness = self._stiffness()
        for b in sc["fluid"]:
            p = geo.fluid_block(b, box, self.dims, dx)
            fluid.append(p)
            fvel.append(np.tile(np.asarray(b["velocity"], float) * ([1, 1, 0] if self.dims == 2 else 1), (len(p), 1)))
            frho.append(self._hydrostatic(p, b, stiffness))
        fluid = np.concatenate(fluid) if fluid else np.zeros((0, 3))
        fvel = np.concatenate(fvel) if fvel else np.zeros((0, 3))
        frho = np.concatenate(frho) if frho else np.zeros(0)
        lid_axis, lid_side = geo.lid_face(sc, self.dims)
        bnd = [geo.wall_particles(box, self.dims, dx, self.layers, lid_axis, lid_side)]
        for sp in (s["spheres"] if s["spheres"] is not None else ()):
            bnd.append(geo.sphere_particles(box, self.dims, dx, self.layers, sp))
        for gl in (s["glasses"] if s["glasses"] is not None else ()):
            bnd.append(geo.glass_particles(box, self.dims, dx, gl, self.up))
        bnd = np.concatenate(bnd)
        nf, nb = len(fluid), len(bnd)
        self.n_fluid0, self.n_boundary = nf, nb
        n = nf + nb
        pos = np.concatenate([fluid, bnd])
        vel = np.concatenate([fvel, np.zeros((nb, 3))])
        kind = np.concatenate([np.zeros(nf, np.int64), np.ones(nb, np.int64)])
        m = np.full(n, mass)
        rho = np.concatenate([frho, np.full(nb, self.rho0)])
        attrs = ["pos", "vel", "id", "inv_mass", "sph_kind", "sph_mass", "sph_rho", "sph_p", "sph_acc", "sph_drho"]
        self.pc = s["integrator"] == "predictor-corrector"
        self.integrator = f"{self.solver} {s['integrator']}" + (" adaptive dt" if s["adaptive_dt"] else "")
        if self.pc:
            attrs += ["sph_x0", "sph_v0", "sph_r0"]
        self.state = ParticleState(self.be, self.dtype, max(n, 1), attrs)
        self.state.set(n, pos=pos, vel=vel, id=np.arange(n, dtype=np.int64), inv_mass=1.0 / m, sph_kind=kind,
                       sph_mass=m, sph_rho=rho, sph_p=np.zeros(n), sph_acc=np.zeros((n, 3)),
                       sph_drho=np.zeros(n))
        self.next_id = n
        self.emitted = [0] * len(sc["emitters"])
        self._offsets = [geo.disc_offsets(e["direction"], e["radius"], dx, self.dims) for e in sc["emitters"]]

        # -- integration: the clamp sits at the outer face of the wall layers ------------------
        lo, hi = np.array(box["lo"], float), np.array(box["hi"], float)
        for a in geo.walled_axes(box, self.dims):
            lo[a] -= self.layers * dx
            if not (a == lid_axis and lid_side == 1):
                hi[a] += self.layers * dx
        codes = [{"reflect": 0, "periodic": 1, "open": OPEN}[b] for b in box["boundary"]]
        if self.dims == 2:
            codes[2] = OPEN
        self.bc = self.be.asarray(codes, np.int64)
        self._ip_host = np.concatenate([[self.dt], self.gravity, [1.0, box["wall_restitution"]], lo, hi])
        self.ip = self.be.asarray(self._ip_host, self.dtype)
        self._ip_dt = self.dt

        # -- parameters ------------------------------------------------------------------------
        mp = np.zeros(K.SPH_N)
        mp[K.SPH_H] = self.h
        mp[K.SPH_SW] = kernel_sigma(wk, self.dims, self.h)
        mp[K.SPH_SDW] = kernel_sigma(gk, self.dims, self.h)
        mp[K.SPH_SLAP] = kernel_sigma("viscosity_laplacian", self.dims, self.h)
        mp[K.SPH_SPOLY] = kernel_sigma("poly6", self.dims, self.h)
        mp[K.SPH_RHO0] = self.rho0
        mp[K.SPH_B] = stiffness
        mp[K.SPH_GAMMA] = s["gamma"]
        mp[K.SPH_C0] = self.c0
        mp[K.SPH_ALPHA] = s["alpha"]
        mp[K.SPH_DELTA] = s["delta"] if self.continuity else 0.0
        self.mu = (s["viscosity"] if s["viscosity"] is not None else default_viscosity(sc)) \
            if self.solver == "mueller" else 0.0
        mp[K.SPH_MU] = self.mu
        mp[K.SPH_ST] = s["surface_tension"] if self.solver == "mueller" else 0.0
        mp[K.SPH_STTH] = s["surface_threshold"] if s["surface_threshold"] is not None else 0.5 / self.support
        mp[K.SPH_DIM] = float(self.dims)
        hav = 0.5 * self.support
        mp[K.SPH_ETA2] = 0.01 * hav * hav
        mp[K.SPH_HAV] = hav
        mp[K.SPH_WALLV] = s["wall_viscosity"]
        clamp = s["clamp_pressure"] if s["clamp_pressure"] is not None else not self.continuity
        mp[K.SPH_CLAMP] = 1.0 if clamp else 0.0
        mp[K.SPH_GX:K.SPH_GX + 3] = self.gravity
        # clamped pressures: a short-range wall repulsion as strong as the expected top speed's
        # kinetic energy (stops a splash within 0.3 spacings of the first layer)
        vmax = expected_speed(sc)
        mp[K.SPH_REP] = max(vmax, 0.1 * self.c0) ** 2 if clamp else 0.0
        mp[K.SPH_R02] = dx * dx
        self.mp = self.be.asarray(mp, self.dtype)

        # -- neighbours ------------------------------------------------------------------------
        skin = float(s["skin"]) if s["skin"] is not None else 0.1 * self.support
        periodic = [b == "periodic" for b in box["boundary"]]
        if self.dims == 2:
            periodic[2] = False  # the plane: one layer of cells in z, never wrapped
        self.nlist = scene_list(self.be, self.precision, sc.source, "sph", self.support, skin,
                                {**box, "boundary": tuple("periodic" if p else "reflect" for p in periodic)})
        self.grid = UniformGrid(self.be, self.kernel_set, box["lo"], box["hi"], self.support + skin, periodic,
                                s["grid"], s["hash"], self.dtype, max(n, 1), s["max_per_cell"], s["x_split"])
        self.last_dt = self.dt
        self.last_substeps = 0
        self._amax = float(np.linalg.norm(self.gravity))
        self.passes = 0
        self._boundary_masses()

    def _stiffness(self):
        s = self.scene["sph"]
        if self.solver == "mueller":
            return float(s["stiffness"]) if s["stiffness"] is not None else self.c0 ** 2
        return self.c0 ** 2 * self.rho0 / float(s["gamma"])

    def _hydrostatic(self, p, block, stiffness):
        """Initial densities of a block: rho0, or (continuity WCSPH with ``hydrostatic_init``)
        the Tait density of the hydrostatic pressure rho0 |g| (top - height)."""
        s = self.scene["sph"]
        g = float(np.linalg.norm(self.gravity))
        if not (self.continuity and s["hydrostatic_init"] and g > 0 and len(p)):
            return np.full(len(p), self.rho0)
        top = float(np.max(p @ self.up)) + 0.5 * self.dx
        depth = np.maximum(top - p @ self.up, 0.0)
        return self.rho0 * (1 + self.rho0 * g * depth / stiffness) ** (1.0 / float(s["gamma"]))

    def _boundary_masses(self):
        """``[sph] boundary_volume = "akinci"``: psi_b = rho0 / sum_b' W_bb' of every boundary
        particle, from its boundary neighbours (before the first step, on the whole state).
        "lattice" (the default) keeps psi_b = rho0 dx^d: the boundary particles are sites of the
        fluid's own lattice, layered as deep as the kernel reaches, so each stands for the volume
        of a fluid particle (Akinci's weights, made for one layer, over-weight such walls)."""
        st = self.state
        if self.n_boundary == 0 or self.scene["sph"]["boundary_volume"] != "akinci":
            return
        ks, gp, table, order, data = self.pair_view(
            {"pos": st["pos"], "sph_mass": st["sph_mass"], "sph_kind": st["sph_kind"]},
            {"pair_init": "sph_bvol_init", "pair_term": "sph_bvol_term"}, reuse=False)
        ks.launch("k_sph_boundary_mass", st.n, gp, self.grid.gi, table, order, data, self.mp, st["sph_mass"])
        h = st.to_host(("sph_mass",))
        st.set(st.n, **{**st.to_host(), "inv_mass": 1.0 / h["sph_mass"]})
        if self.nlist is not None:
            self.nlist.invalidate()

    # -- the step ------------------------------------------------------------------------------------
    _DENSITY = {"pair_init": "sph_density_init", "pair_term": "sph_density_term"}
    _FORCES = {"mueller": ({"pair_init": "sph_mueller_init", "pair_term": "sph_mueller_term"},
                           "k_sph_forces_mueller"),
               "wcsph": ({"pair_init": "sph_wcsph_init", "pair_term": "sph_wcsph_term"}, "k_sph_forces_wcsph")}

    _CONTINUITY = {"pair_init": "sph_continuity_init", "pair_term": "sph_continuity_term"}

    def compute_forces(self, advance_density=False):
        """The passes at the current state, in one pair-pass block: the density pass (summation:
        density and pressure; continuity with ``advance_density``: d rho / dt, then the density
        advanced by dt and its pressure; else the pressure of the carried density), the ghosts'
        density and pressure refreshed, then the force pass (accelerations, and for WCSPH
        d rho / dt, of every fluid particle)."""
        st = self.state
        with self.ctx.pair_pass(("vel", "sph_rho")) as reuse:
            again = False
            if not self.continuity or advance_density:
                if self.continuity:
                    arrays = {"pos": st["pos"], "vel": st["vel"], "sph_rho": st["sph_rho"], "sph_mass": st["sph_mass"],
                              "sph_kind": st["sph_kind"]}
                    bind, name, out = self._CONTINUITY, "k_sph_continuity", (st["sph_drho"],)
                else:
                    arrays = {"pos": st["pos"], "sph_mass": st["sph_mass"], "sph_kind": st["sph_kind"]}
                    bind, name, out = self._DENSITY, "k_sph_density", (st["sph_rho"], st["sph_p"])
                ks, gp, table, order, data = self.pair_view(arrays, bind, reuse=reuse, timer=self.timer)
                with self.timer.phase("density"):
                    ks.launch(name, st.n, gp, self.grid.gi, table, order, data, self.mp, *out)
                    if self.continuity:
                        self.ks.launch("k_sph_advance_density", st.n, st["sph_rho"], st["sph_drho"], st["sph_kind"],
                                       self.ip, self.mp, st["sph_p"])
                # the ghosts' sums lack their far neighbours: their owners' values
                self.ctx.refresh(("sph_rho", "sph_p"))
                again = True
                self.passes += 1
            else:
                with self.timer.phase("density"):
                    self.ks.launch("k_sph_pressure", st.n, st["sph_rho"], st["sph_kind"], self.mp, st["sph_p"])
            bind, name = self._FORCES[self.solver]
            arrays = {"pos": st["pos"], "vel": st["vel"], "sph_rho": st["sph_rho"], "sph_p": st["sph_p"],
                      "sph_mass": st["sph_mass"], "sph_kind": st["sph_kind"]}
            ks, gp, table, order, data = self.pair_view(arrays, bind, reuse=None if again else reuse,
                                                        timer=self.timer, again=again)
            with self.timer.phase("forces"):
                ks.launch(name, st.n, gp, self.grid.gi, table, order, data, self.mp, st["sph_acc"], st["sph_drho"])
            self.passes += 1

    def _max_acceleration(self):
        tile, nt = self._tiles()
        out = self.be.zeros(nt, self.dtype)
        self.ks.launch("k_tile_max_speed2", nt, self.state["sph_acc"], self.state.n, tile, out)
        a2 = float(np.max(self.be.to_host(out))) if self.state.n else 0.0
        return math.sqrt(self.ctx.allreduce(a2, "max")) + float(np.linalg.norm(self.gravity))

    def _set_dt(self, dt):
        if dt != self._ip_dt:
            self._ip_host[0] = dt
            self.ip = self.be.asarray(self._ip_host, self.dtype)
            self._ip_dt = dt

    def _integrate(self, kernel, *extra):
        st = self.state
        cont = 1 if (self.continuity and self.pc) else 0
        with self.timer.phase("integrate"):
            self.ks.launch(kernel, st.n, st["pos"], st["vel"], st["sph_acc"], st["sph_kind"], st["sph_rho"],
                           st["sph_drho"], cont, self.ip, self.bc, *extra)

    def _step_once(self):
        self._emit()
        adaptive = self.scene["sph"]["adaptive_dt"]
        left = self.dt
        taken = 0
        while left > 0:
            dt = left
            if adaptive:
                # the fastest particle now, the largest acceleration of the last pass
                lim = time_step_limit(self.scene, self.max_speed(), self._amax)
                k = max(1, int(math.ceil(left / lim - 1e-9)))
                dt = left / k
            self._set_dt(dt)
            if self.pc:
                self.compute_forces()
                st = self.state
                self._integrate("k_sph_predict", st["sph_x0"], st["sph_v0"], st["sph_r0"])
                self.compute_forces()
                st = self.state
                self._integrate("k_sph_correct", st["sph_x0"], st["sph_v0"], st["sph_r0"])
            else:
                # symplectic Euler: (continuity) density, then velocity, then position
                self.compute_forces(advance_density=True)
                self._integrate("k_sph_symplectic")
            if adaptive:
                self._amax = self._max_acceleration()
            taken += 1
            self.last_dt = dt
            left = 0.0 if dt >= left * (1 - 1e-12) else left - dt
        self.last_substeps = taken

    # -- inflow --------------------------------------------------------------------------------------
    def _emit(self):
        """Births of the step starting now: every emitter layer due by this time (a layer every
        spacing / speed), placed where it has flowed to since; this rank makes its share."""
        sc = self.scene
        if not sc["emitters"]:
            return
        t = self.step_count * self.dt
        pos, vel = [], []
        for e, em in enumerate(sc["emitters"]):
            period = self.dx / em["speed"]
            while True:
                tk = em["start"] + self.emitted[e] * period
                if tk > t + 1e-12 * max(1.0, t) or (em["stop"] is not None and tk >= em["stop"]):
                    break
                d = np.asarray(em["direction"], float)
                off = self._offsets[e]
                pos.append(em["center"] + off + d * em["speed"] * (t - tk))
                vel.append(np.tile(d * em["speed"], (len(off), 1)))
                self.emitted[e] += 1
        if not pos:
            return
        pos, vel = np.concatenate(pos), np.concatenate(vel)
        m = len(pos)
        k0, k1 = self.ctx.share(m)
        if k1 > k0:
            q = k1 - k0
            self.state.append(pos=pos[k0:k1], vel=vel[k0:k1], id=self.next_id + np.arange(k0, k1, dtype=np.int64),
                              inv_mass=np.full(q, 1.0 / self.mass), sph_kind=np.zeros(q, np.int64),
                              sph_mass=np.full(q, self.mass), sph_rho=np.full(q, self.rho0))
        self.next_id += m

    # -- diagnostics ---------------------------------------------------------------------------------
    def fluid_host(self, names=("pos",)):
        """Host arrays of this process's fluid particles."""
        h = self.state.to_host(tuple(names) + ("sph_kind",))
        keep = h["sph_kind"] == 0
        return {k: v[keep] for k, v in h.items() if k != "sph_kind"}

    def leak_count(self):
        """Fluid particles of this process past a wall surface or inside an obstacle."""
        p = self.fluid_host()["pos"]
        return int(np.count_nonzero(geo.leaked(p, self.scene, self.dims, self.up)))

    def leaks(self):
        """Leaked fluid particles of the whole system (collective)."""
        return int(self.ctx.allreduce(self.leak_count()))

    def fluid_count(self):
        return int(np.count_nonzero(self.state.to_host(("sph_kind",))["sph_kind"] == 0))

    def observables(self):
        h = self.fluid_host(("pos", "vel", "sph_rho", "sph_p"))
        nf = len(h["pos"])
        v2 = np.einsum("ij,ij->i", h["vel"].astype(np.float64), h["vel"].astype(np.float64))
        rho = h["sph_rho"].astype(np.float64)
        obs = {"particle_count": float(self.state.n), "fluid_count": float(nf),
               "fluid_mass": float(nf * self.mass), "kinetic_energy": float(0.5 * self.mass * v2.sum()),
               "leaks": float(np.count_nonzero(geo.leaked(h["pos"], self.scene, self.dims, self.up))),
               "substep_dt": float(self.last_dt), "substeps": float(self.last_substeps)}
        if nf:
            obs.update(density_max=float(rho.max() / self.rho0), density_mean=float(rho.mean() / self.rho0),
                       front_x=float(h["pos"][:, 0].max()), speed_max=float(math.sqrt(v2.max())))
        return obs

    frame_names = ("pos", "vel", "id", "sph_rho", "sph_p", "sph_kind")

    def frame_extra(self, h):
        return {"density": h["sph_rho"], "pressure": h["sph_p"], "boundary": h["sph_kind"].astype(np.int8)}

    # -- checkpoints ---------------------------------------------------------------------------------
    def checkpoint_extra(self):
        # the largest acceleration of the last pass chooses the next adaptive substep: a resumed
        # run takes the same substeps as the run that wrote the checkpoint
        return {**super().checkpoint_extra(), "sph_next_id": np.array([self.next_id], np.int64),
                "sph_emitted": np.array(self.emitted + [0], np.int64), "sph_amax": np.array([self._amax])}

    def restore_extra(self, extra):
        super().restore_extra(extra)
        if "sph_next_id" in extra:
            self.next_id = int(np.asarray(extra["sph_next_id"])[0])
            self.emitted = [int(x) for x in np.asarray(extra["sph_emitted"])[:len(self.emitted)]]
        if "sph_amax" in extra:
            self._amax = float(np.asarray(extra["sph_amax"])[0])
