"""Position-based fluids (Macklin & Mueller 2013): incompressible liquid by density constraints.

``[scene] model = "pbf"``. The step, written once against the step context (serial or MPI):

1. predict: ``x0 = x``, ``v += dt g``, ``p = x + dt v`` (in ``pos``: the neighbourhood, the
   migration and the ghosts all follow the predicted positions);
2. inside one ``pair_pass`` block (the neighbourhood found once: a Verlet list with a skin, or
   one grid build, then re-gathered): ``iterations`` times {the lambda pass (density and
   ``lambda_i``), the ghosts' lambda refreshed; the position pass (``dp_i`` with the artificial
   pressure), ``p += dp`` on every owned particle at once (Jacobi), the ghosts' positions
   refreshed}; then ``v = (p - x0) / dt``, the ghosts' velocities refreshed; a pass for the
   density at the new positions, the XSPH change and the vorticity; and (with
   ``[pbf] vorticity > 0``) the confinement pass, after the ghosts' vorticity is refreshed.

The passes' kernels are in :mod:`.kernels`; the smoothing kernels (poly6, spiky) are the SPH
model's (:mod:`particlesim.kernels.sph`), and so are the walls and obstacles: boundary
particles (:mod:`particlesim.models.sph.geometry`) on the fluid's lattice, layered as deep as
the support reaches, fixed and in the same state as the fluid (``sph_kind = 1``). A boundary
particle counts in the density like a fluid particle and has no constraint of its own.
"""
import math

import numpy as np

from ...grid import UniformGrid
from ...kernels.integrate import OPEN
from ...kernels.sph import kernel_sigma
from ...engine import Engine
from ...model_registry import register_model
from ...neighbour_list import scene_list
from ...scene import SceneError
from ...state import ParticleState, register_attribute
from ..sph import geometry as geo
from ..sph.model import DEFAULT_H
from . import kernels as K
from .schema import ARRAY_SECTIONS, PBF

# the SPH model registers sph_kind, sph_mass (persistent) and sph_rho (persistent: the density
# at the step's end, written to the trajectory); these are the PBF ones
register_attribute("pbf_x0", 3, "real", "ghost")       # the position at the step's start
register_attribute("pbf_lambda", 1, "real", "ghost")   # the constraint's multiplier (refreshed)
register_attribute("pbf_dp", 3, "real", "scratch")     # the position correction of the last pass
register_attribute("pbf_dv", 3, "real", "scratch")     # the XSPH velocity change
register_attribute("pbf_omega", 3, "real", "ghost")    # the vorticity (refreshed for confinement)

#: a step may move the fastest particle at most this fraction of the kernel support
MAX_STEP_FRACTION = 0.5


def kernel_length(sc):
    """The support ``h`` of poly6 and spiky: [pbf] h, or the SPH model's Mueller default
    (2.4 x spacing: a lattice's summed density is then rho0 within 1 %)."""
    s = sc["pbf"]
    return float(s["h"]) if s["h"] is not None else DEFAULT_H["mueller"] * float(s["spacing"])


def skin_length(sc):
    s = sc["pbf"]
    return float(s["skin"]) if s["skin"] is not None else 0.1 * kernel_length(sc)


def expected_speed(sc):
    """The largest speed the scene should reach: sqrt(2 |g| H) for the highest block's fall H
    onto the box's lowest face, plus the blocks' initial speeds."""
    g = np.asarray(sc["scene"]["gravity"], float)
    gn = float(np.linalg.norm(g))
    box = sc["box"]
    up = geo.up_vector(g)
    lo, hi = np.asarray(box["lo"], float), np.asarray(box["hi"], float)
    corners = [np.where([(c >> a) & 1 for a in range(3)], hi, lo) for c in range(8)]
    floor = min(float(c @ up) for c in corners)
    v = 0.0
    for b in sc["fluid"]:
        blo, bhi = np.maximum(b["lo"], lo), np.minimum(b["hi"], hi)
        top = max(float(np.where([(c >> a) & 1 for a in range(3)], bhi, blo) @ up) for c in range(8))
        v = max(v, float(np.linalg.norm(b["velocity"])) + math.sqrt(2 * gn * max(top - floor, 0.0)))
    return v


def rest_denominator(dims, dx, h):
    """``(D0, N0)``: ``D0 = sum_k |grad_k C|^2`` of a particle inside the rest lattice (spacing
    ``dx``, spiky support ``h``) and its neighbour count ``N0``: the scales that make the
    relaxation and the artificial pressure dimensionless. ``lambda`` has units of length^2;
    ``s_corr = -k (W/W(dq))^n / (N0 D0)`` is the multiplier that a compression of
    ``k (W/W(dq))^n / N0`` would get there, so ``k`` is the compression that a full
    neighbourhood at ``|dq|`` stands for (with ``k = 0.1``, as Macklin & Mueller, the 2-D
    dam-break front runs 1.5-4 % further than with ``k = 0``; with ``k / D0`` alone the 3-D
    front ran up to 1.8x the experiment's, docs/pbf.md).
    Its own term ``|sum_j grad W|^2`` vanishes by symmetry; the neighbours' terms remain."""
    m = int(math.ceil(h / dx)) + 1
    k = np.arange(-m, m + 1) * dx
    g = np.meshgrid(*([k] * dims), indexing="ij")
    r = np.sqrt(sum(x * x for x in g)).ravel()
    r = r[(r > 0) & (r < h)]
    grad = 3 * kernel_sigma("spiky", dims, h) * (h - r) ** 2   # |grad W| of spiky
    return float(np.sum((dx ** dims * grad) ** 2)), len(r)


def geometry_scene(sc):
    """The keys the SPH geometry helpers read (``lid_face``, ``leaked``), from a PBF scene."""
    s = sc["pbf"]
    return {"scene": sc["scene"], "box": sc["box"],
            "sph": {"spacing": s["spacing"], "lid": s["lid"], "spheres": s["spheres"], "glasses": None}}


@register_model("pbf")
class PBFModel(Engine):
    """Position-based fluid: fluid particles on lattice blocks, boundary particles for the walls
    and sphere obstacles, density constraints projected ``iterations`` times a step
    (docs/pbf.md)."""

    sections = {"pbf": PBF}
    array_sections = ARRAY_SECTIONS
    conserves_energy = False  # position projection dissipates

    # -- scene checks ----------------------------------------------------------------------------
    @classmethod
    def check_scene(cls, sc):
        src, s = sc.source, sc["pbf"]
        if s["spacing"] is None:
            raise SceneError(src, "pbf", "spacing", "is required (the fluid lattice's particle spacing)")
        if s["dims"] not in (2, 3):
            raise SceneError(src, "pbf", "dims", f"must be 2 or 3, got {s['dims']}")
        dx = float(s["spacing"])
        h = kernel_length(sc)
        if h < 1.5 * dx * (1 - 1e-9):
            raise SceneError(src, "pbf", "h", f"{h:g} is below 1.5 x the particle spacing {dx:g}: the density "
                                              "sum would see too few neighbours (the default is 2.4 x spacing)")
        if not 0 < s["scorr_dq"] < 1:
            raise SceneError(src, "pbf", "scorr_dq", f"must lie in (0, 1) (a fraction of h; the paper uses "
                                                     f"0.1-0.3), got {s['scorr_dq']:g}")
        if not sc["fluid"]:
            raise SceneError(src, "fluid", None, "the scene has no fluid: give a [[fluid]] block")
        for k, b in enumerate(sc["fluid"]):
            for key in ("lo", "hi"):
                if b[key] is None:
                    raise SceneError(src, f"fluid #{k}", key, "is required")
            if np.any(b["hi"][:s["dims"]] <= b["lo"][:s["dims"]]):
                raise SceneError(src, f"fluid #{k}", "hi", "must exceed lo on every axis")
        box = sc["box"]
        cut = h + skin_length(sc)
        ext = box["hi"] - box["lo"]
        for a in range(s["dims"]):
            if box["boundary"][a] == "periodic" and ext[a] < 2 * cut:
                raise SceneError(src, "box", "boundary", f"a periodic axis must be at least twice the kernel "
                                                         f"support plus skin ({cut:g}) long, got {ext[a]:g}")
        v = expected_speed(sc)
        dt = float(sc["scene"]["dt"])
        if v * dt > MAX_STEP_FRACTION * h:
            raise SceneError(src, "scene", "dt", f"{dt:g} lets the fastest fluid particle (about {v:.3g}, "
                                                 f"sqrt(2 g H) for this scene) move {v * dt:.3g} a step, more than "
                                                 f"{MAX_STEP_FRACTION:g} x the kernel support {h:.3g}: the "
                                                 f"neighbourhood of the step's start would miss pairs "
                                                 f"(lower dt to at most {MAX_STEP_FRACTION * h / v:.3g})")

    # -- set-up ------------------------------------------------------------------------------------
    def setup(self, substeps):
        sc = self.scene
        s, box = sc["pbf"], sc["box"]
        self.dims = int(s["dims"])
        self.dt = float(sc["scene"]["dt"])
        self.substeps = 1
        self.dx = dx = float(s["spacing"])
        self.rho0 = float(s["rest_density"])
        self.h = self.support = kernel_length(sc)
        self.iterations = int(s["iterations"])
        self.geo_scene = geometry_scene(sc)
        self.up = geo.up_vector(sc["scene"]["gravity"])
        self.gravity = np.asarray(sc["scene"]["gravity"], float).copy()
        if self.dims == 2:
            self.gravity[2] = 0.0
        self.model_bindings = {"pbf_scorr_power": "pbf_power4" if int(s["scorr_n"]) == 4 else "pbf_power_n"}
        self.ks = self.kernel_set({})
        self.layers = int(s["boundary_layers"]) if s["boundary_layers"] is not None else \
            int(math.ceil(self.support / dx - 1e-9))
        self.integrator = f"pbf {self.iterations} iterations"

        # -- particles: fluid blocks, then boundary particles (the SPH model's) ---------------
        fluid, fvel = [], []
        self.mass = mass = self.rho0 * dx ** self.dims
        for b in sc["fluid"]:
            p = geo.fluid_block(b, box, self.dims, dx)
            fluid.append(p)
            fvel.append(np.tile(np.asarray(b["velocity"], float) * ([1, 1, 0] if self.dims == 2 else 1), (len(p), 1)))
        fluid, fvel = np.concatenate(fluid), np.concatenate(fvel)
        lid_axis, lid_side = geo.lid_face(self.geo_scene, self.dims)
        bnd = [geo.wall_particles(box, self.dims, dx, self.layers, lid_axis, lid_side)]
        for sp in (s["spheres"] if s["spheres"] is not None else ()):
            bnd.append(geo.sphere_particles(box, self.dims, dx, self.layers, sp))
        bnd = np.concatenate(bnd)
        nf, nb = len(fluid), len(bnd)
        self.n_fluid0, self.n_boundary = nf, nb
        n = nf + nb
        attrs = ["pos", "vel", "id", "inv_mass", "sph_kind", "sph_mass", "sph_rho", "pbf_x0", "pbf_lambda",
                 "pbf_dp", "pbf_dv", "pbf_omega"]
        self.state = ParticleState(self.be, self.dtype, max(n, 1), attrs)
        self.state.set(n, pos=np.concatenate([fluid, bnd]), vel=np.concatenate([fvel, np.zeros((nb, 3))]),
                       id=np.arange(n, dtype=np.int64), inv_mass=np.full(n, 1.0 / mass),
                       sph_kind=np.concatenate([np.zeros(nf, np.int64), np.ones(nb, np.int64)]),
                       sph_mass=np.full(n, mass), sph_rho=np.full(n, self.rho0),
                       pbf_x0=np.concatenate([fluid, bnd]), pbf_lambda=np.zeros(n), pbf_dp=np.zeros((n, 3)),
                       pbf_dv=np.zeros((n, 3)), pbf_omega=np.zeros((n, 3)))

        # -- the box: the walls' surface is also a position constraint (a PBD collision with the
        # plane: the prediction and every correction are projected back into the box), so a
        # splash cannot tunnel into the boundary particles, which only hold the density up; the
        # open face against gravity clamps at the outer face of the wall layers' height
        lo, hi = np.array(box["lo"], float), np.array(box["hi"], float)
        if lid_axis is not None and lid_side == 1:
            hi[lid_axis] += self.layers * dx
        codes = [{"reflect": 0, "periodic": 1, "open": OPEN}[b] for b in box["boundary"]]
        self.bc = self.be.asarray(codes, np.int64)
        self.ip = self.be.asarray(np.concatenate([[self.dt], self.gravity, [1.0, box["wall_restitution"]], lo, hi]),
                                  self.dtype)

        # -- parameters ------------------------------------------------------------------------
        h = self.h
        mp = np.zeros(K.PBF_N)
        mp[K.PBF_H] = h
        mp[K.PBF_SW] = sw = kernel_sigma("poly6", self.dims, h)
        mp[K.PBF_SDW] = kernel_sigma("spiky", self.dims, h)
        mp[K.PBF_RHO0] = self.rho0
        self.d0, self.n0 = d0, n0 = rest_denominator(self.dims, dx, h)
        mp[K.PBF_EPS] = float(s["relaxation"]) * d0
        mp[K.PBF_UNI] = 1.0 if s["unilateral"] else 0.0
        mp[K.PBF_SK] = s["scorr_k"] / (n0 * d0)
        mp[K.PBF_SN] = s["scorr_n"]
        dq = float(s["scorr_dq"]) * h
        mp[K.PBF_IWDQ] = 1.0 / (sw * (h * h - dq * dq) ** 3)
        mp[K.PBF_XSPH] = s["xsph"]
        mp[K.PBF_VORT] = s["vorticity"]
        self.vorticity = float(s["vorticity"]) > 0
        self.mp = self.be.asarray(mp, self.dtype)

        # -- neighbours: a Verlet list over the support plus a skin (the iterations move the
        # particles a little; each pass takes the pairs within the support at its positions) -
        skin = skin_length(sc)
        periodic = [b == "periodic" for b in box["boundary"]]
        if self.dims == 2:
            periodic[2] = False  # the plane: one layer of cells in z, never wrapped
        self.nlist = scene_list(self.be, self.precision, sc.source, "pbf", self.support, skin,
                                {**box, "boundary": tuple("periodic" if p else "reflect" for p in periodic)})
        self.grid = UniformGrid(self.be, self.kernel_set, box["lo"], box["hi"], self.support + skin, periodic,
                                s["grid"], s["hash"], self.dtype, max(n, 1), s["max_per_cell"], s["x_split"])
        self.passes = 0

    # -- the step ------------------------------------------------------------------------------------
    _LAMBDA = {"pair_init": "pbf_lambda_init", "pair_term": "pbf_lambda_term"}
    _DELTA = {"pair_init": "pbf_delta_init", "pair_term": "pbf_delta_term"}
    _VELOCITY = {"pair_init": "pbf_velocity_init", "pair_term": "pbf_velocity_term"}
    _VORTICITY = {"pair_init": "pbf_vorticity_init", "pair_term": "pbf_vorticity_term"}

    def _pass(self, arrays, bind, name, out, reuse, again, phase):
        st = self.state
        ks, gp, table, order, data = self.pair_view(arrays, bind, reuse=None if again else reuse,
                                                    timer=self.timer, again=again)
        with self.timer.phase(phase):
            ks.launch(name, st.n, gp, self.grid.gi, table, order, data, self.mp, *out)
        self.passes += 1

    def _step_once(self):
        st = self.state
        with self.timer.phase("predict"):
            self.ks.launch("k_pbf_predict", st.n, st["pos"], st["vel"], st["pbf_x0"], st["sph_kind"], self.ip,
                           self.bc)
        with self.ctx.pair_pass(("sph_mass", "sph_kind")) as reuse:
            again = False
            for _ in range(self.iterations):
                self._pass({"pos": st["pos"], "sph_mass": st["sph_mass"], "sph_kind": st["sph_kind"]},
                           self._LAMBDA, "k_pbf_lambda", (st["sph_rho"], st["pbf_lambda"]), reuse, again, "lambda")
                again = True
                # a ghost's sum lacks its far neighbours: its owner's lambda
                self.ctx.refresh(("pbf_lambda",))
                self._pass({"pos": st["pos"], "pbf_lambda": st["pbf_lambda"], "sph_mass": st["sph_mass"],
                            "sph_kind": st["sph_kind"]}, self._DELTA, "k_pbf_delta", (st["pbf_dp"],), reuse, again,
                           "positions")
                with self.timer.phase("positions"):
                    self.ks.launch("k_pbf_apply", self.ctx.n_owned, st["pos"], st["vel"], st["pbf_dp"],
                                   st["sph_kind"], self.ip, self.bc)
                self.ctx.refresh(("pos",))
            with self.timer.phase("velocity"):
                self.ks.launch("k_pbf_update_velocity", self.ctx.n_owned, st["pos"], st["vel"], st["pbf_x0"],
                               st["sph_kind"], self.ip, self.bc)
            self.ctx.refresh(("vel",))
            self._pass({"pos": st["pos"], "vel": st["vel"], "sph_mass": st["sph_mass"], "sph_kind": st["sph_kind"]},
                       self._VELOCITY, "k_pbf_velocity", (st["sph_rho"], st["pbf_dv"], st["pbf_omega"]), reuse, again,
                       "velocity")
            if self.vorticity:
                self.ctx.refresh(("pbf_omega",))
                self._pass({"pos": st["pos"], "pbf_omega": st["pbf_omega"], "sph_mass": st["sph_mass"],
                            "sph_kind": st["sph_kind"]}, self._VORTICITY, "k_pbf_vorticity",
                           (st["pbf_dv"], st["vel"], self.ip), reuse, True, "vorticity")
            else:
                with self.timer.phase("velocity"):
                    self.ks.launch("k_pbf_xsph", self.ctx.n_owned, st["vel"], st["pbf_dv"], st["sph_kind"])

    # -- diagnostics ---------------------------------------------------------------------------------
    def fluid_host(self, names=("pos",)):
        """Host arrays of this process's fluid particles."""
        h = self.state.to_host(tuple(names) + ("sph_kind",))
        keep = h["sph_kind"] == 0
        return {k: v[keep] for k, v in h.items() if k != "sph_kind"}

    def fluid_count(self):
        return int(np.count_nonzero(self.state.to_host(("sph_kind",))["sph_kind"] == 0))

    def leak_count(self):
        """Fluid particles of this process past a wall surface or inside a sphere obstacle."""
        return int(np.count_nonzero(geo.leaked(self.fluid_host()["pos"], self.geo_scene, self.dims, self.up)))

    def leaks(self):
        """Leaked fluid particles of the whole system (collective)."""
        return int(self.ctx.allreduce(self.leak_count()))

    def density_error(self):
        """``(mean, max)`` over this process's fluid particles of the compression
        ``max(rho/rho0 - 1, 0)`` at the positions the last step ended on (SPlisHSPlasH's
        measure: a free surface is under-dense, and that is no error of an incompressible
        solver)."""
        rho = self.fluid_host(("sph_rho",))["sph_rho"].astype(np.float64)
        if not len(rho):
            return 0.0, 0.0
        e = np.maximum(rho / self.rho0 - 1.0, 0.0)
        return float(e.mean()), float(e.max())

    def observables(self):
        h = self.fluid_host(("pos", "vel", "sph_rho"))
        nf = len(h["pos"])
        v2 = np.einsum("ij,ij->i", h["vel"].astype(np.float64), h["vel"].astype(np.float64))
        obs = {"particle_count": float(self.state.n), "fluid_count": float(nf), "fluid_mass": float(nf * self.mass),
               "kinetic_energy": float(0.5 * self.mass * v2.sum()),
               "leaks": float(np.count_nonzero(geo.leaked(h["pos"], self.geo_scene, self.dims, self.up)))}
        if nf:
            rho = h["sph_rho"].astype(np.float64) / self.rho0
            e = np.maximum(rho - 1.0, 0.0)
            obs.update(density_error_mean=float(e.mean()), density_error_max=float(e.max()),
                       density_mean=float(rho.mean()), density_max=float(rho.max()),
                       front_x=float(h["pos"][:, 0].max()), speed_max=float(math.sqrt(v2.max())))
        return obs

    frame_names = ("pos", "vel", "id", "sph_rho", "sph_kind")

    def frame_extra(self, h):
        return {"density": h["sph_rho"], "boundary": h["sph_kind"].astype(np.int8)}
