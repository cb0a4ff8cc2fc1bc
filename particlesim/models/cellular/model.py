"""Cellular growth after Christoph Klemmt's "Cellular Design" (``[scene] model = "cellular"``).

Cells are points at an intended distance ``d`` from their neighbours. One step::

    pass     k_cell_pass on the shared grid (one 27-cell loop): repel closer than d, attract
             out to the attract radius, the neighbour count and centroid within the neighbour
             radius, and the planarity pull toward the plane of the 3 nearest neighbours
             (kernels.py); the summed rule velocity is the cell's velocity (overdamped)
    move     k_cell_move: x += v dt, box walls
    divide   k_cell_want (boundary cells: min_neighbours .. max_neighbours neighbours, past
             the cool-down, a draw below 1 - exp(-rate dt)), an exclusive prefix sum of the
             flags (particlesim/scan.py), the maximum count, then k_cell_divide appends each
             daughter at slot n + offset, d/2 from its parent (outward from the neighbours'
             centroid, or along a counter-based random direction)

Ids: one counter, ``next_id``, the same on every rank. This step's dividing parents, taken in
id order over the whole system, get ``next_id, next_id + 1, ...`` for their daughters, so
ids never run out (int64, one per cell ever made) and depend neither on the thread count nor
on the ranks. Serially the cells are in id order in the state (daughters are appended with
ids above every other), so a parent's place is its prefix-sum offset, on the device. Under
MPI each rank holds its owned cells in id order too; the ranks exchange this step's dividing
parents' ids (``ctx.allreduce`` of per-rank counts, then of the ids placed at each rank's
exclusive offset), and each parent's place is its rank in the merged, sorted list. The
maximum count keeps the first places, so serial and MPI runs keep the same parents.

The nutrient rule (Lomas, ``[nutrient] enabled = true``) adds a per-cell amount ``cell_nut``
(persistent: migrated, sent with the ghosts, checkpointed) and changes three parts of the
step: the pass also sums each cell's exchange with its neighbours (``k_cell_pass_nut``, the
ghosts' nutrient read through the halo like their positions), ``k_cell_feed`` after the move
applies exchange, source and consumption, and division also asks for the threshold, the
parent sharing its nutrient with its daughter in halves. Without the rule none of these
kernels, bindings or arrays is in the run.
"""
import math

import numpy as np

from ... import rng
from ...engine import Engine
from ...grid import UniformGrid
from ...model_registry import register_model
from ...scan import exclusive_offsets
from ...scene import SceneError
from ...state import ParticleState, register_attribute
from . import kernels as K
from .schema import CELLULAR, NUTRIENT

register_attribute("cell_gen", 1, np.int32)                    # divisions in the cell's lineage
register_attribute("cell_born", 1, np.int64)                   # step of the cell's last birth or division
register_attribute("cell_nbr", 1, np.int32, "scratch")         # neighbours within the neighbour radius
register_attribute("cell_out", 3, "real", "scratch")           # position minus the neighbours' centroid, length
register_attribute("cell_want", 1, np.int32, "scratch")        # 1: divides this step
register_attribute("cell_off", 1, np.int64, "scratch")         # prefix sum of cell_want
register_attribute("cell_cand", 1, np.int64, "scratch")        # the dividing parents' ids, in slot order
register_attribute("cell_nut", 1, "real")                      # nutrient (amount), with [nutrient] only
register_attribute("cell_lap", 1, "real", "scratch")           # sum of (neighbour's - own) nutrient

ATTRIBUTES = ("pos", "vel", "id", "cell_gen", "cell_born", "cell_nbr", "cell_out", "cell_want", "cell_off",
              "cell_cand")
NUTRIENT_ATTRIBUTES = ("cell_nut", "cell_lap")
#: the nutrient rule's pair terms, bound in its pass instead of the model's
NUTRIENT_BINDINGS = {"pair_init": "cell_nut_init", "pair_term": "cell_nut_term"}
#: the largest D dt: a cell's nutrient stays >= 0 while dt (D neighbours + consumption) <= 1, so
#: with up to 1 / (D dt) = 20 neighbours and no consumption
MAX_DIFFUSION_DT = 0.05


def derived_radii(c):
    """``(attract_radius, neighbour_radius)`` of a validated ``[cellular]`` section (length)."""
    r_att = c["attract_radius"] if c["attract_radius"] is not None else 1.5 * c["distance"]
    r_nbr = c["neighbour_radius"] if c["neighbour_radius"] is not None else r_att
    return r_att, r_nbr


def initial_cells(c, seed):
    """The first cells' positions, ``(n, 3)`` float64, in id order.

    ``disc``: a hexagonal lattice of spacing ``distance`` in the plane z = center z, the
    sites within ``init_radius`` of ``center`` (rows by y, then x); ``ring``: ``init_count``
    cells on a circle in the xy plane, neighbours ``distance`` apart along the circle;
    ``explicit``: ``positions``. ``jitter`` (in-plane, or radial for a ring) and
    ``normal_jitter`` (z) displace them by up to that fraction of ``distance``, drawn from
    the counter-based generator (cell id, ``rng.JITTER``)."""
    d, ctr = c["distance"], np.asarray(c["center"], np.float64)
    if c["init"] == "explicit":
        return np.asarray(c["positions"], np.float64).copy()
    if c["init"] == "disc":
        R = c["init_radius"]
        m = int(math.ceil(R / d)) + 1
        j, i = np.mgrid[-m:m + 1, -m:m + 1]
        x = (i + 0.5 * j).ravel() * d
        y = (j * math.sqrt(3) / 2).ravel() * d
        keep = x * x + y * y <= R * R * (1 + 1e-9)
        x, y = x[keep], y[keep]
        order = np.lexsort((x, y))
        pos = np.stack([x[order], y[order], np.zeros(len(order))], axis=1)
        ids = np.arange(len(pos), dtype=np.int64)
        if c["jitter"]:
            for a in range(2):
                pos[:, a] += c["jitter"] * d * (2 * rng.uniform(seed, ids, rng.JITTER, 0, a) - 1)
        if c["normal_jitter"]:
            pos[:, 2] += c["normal_jitter"] * d * (2 * rng.uniform(seed, ids, rng.JITTER, 0, 2) - 1)
        return pos + ctr
    n = c["init_count"]
    R = n * d / (2 * math.pi)
    ids = np.arange(n, dtype=np.int64)
    r = np.full(n, R)
    if c["jitter"]:
        r += c["jitter"] * d * (2 * rng.uniform(seed, ids, rng.JITTER, 0, 0) - 1)
    t = 2 * math.pi * ids / n
    pos = np.stack([r * np.cos(t), r * np.sin(t), np.zeros(n)], axis=1)
    if c["normal_jitter"]:
        pos[:, 2] += c["normal_jitter"] * d * (2 * rng.uniform(seed, ids, rng.JITTER, 0, 2) - 1)
    return pos + ctr


@register_model("cellular")
class CellularModel(Engine):
    """Klemmt's cellular growth: neighbour rules, planarity, division of boundary cells.

    State per cell: ``pos``, ``vel`` (the rules' velocity, length/time), ``id``,
    ``cell_gen`` (generation), ``cell_born`` (step of its last division or birth), and the
    pass's scratch (neighbour count, centroid offset, division flags and offsets).
    """

    sections = {"cellular": CELLULAR, "nutrient": NUTRIENT}
    model_bindings = {"pair_init": "cell_init", "pair_term": "cell_term"}
    frame_names = ("pos", "vel", "id", "cell_gen")

    @classmethod
    def check_scene(cls, sc):
        src, c, box = sc.source, sc["cellular"], sc["box"]
        d = c["distance"]
        r_att, r_nbr = derived_radii(c)
        if r_att <= d:
            raise SceneError(src, "cellular", "attract_radius", f"must exceed distance ({d:g}), got {r_att:g}")
        if c["max_neighbours"] < c["min_neighbours"]:
            raise SceneError(src, "cellular", "max_neighbours",
                             f"must be >= min_neighbours ({c['min_neighbours']}), got {c['max_neighbours']}")
        if c["init"] == "explicit":
            if c["positions"] is None:
                raise SceneError(src, "cellular", "positions", "is required when init = 'explicit'")
        elif c["positions"] is not None:
            raise SceneError(src, "cellular", "positions", "only used with init = 'explicit'")
        if c["dims"] == 2 and c["normal_jitter"]:
            raise SceneError(src, "cellular", "normal_jitter", "must be 0 with dims = 2 (cells stay in their plane)")
        pos = initial_cells(c, sc["scene"]["seed"])
        if len(pos) == 0:
            raise SceneError(src, "cellular", "init_radius", f"{c['init_radius']:g} holds no lattice site")
        periodic = np.array([b == "periodic" for b in box["boundary"]])
        out = np.nonzero(~np.all(((pos >= box["lo"]) & (pos <= box["hi"])) | periodic, axis=1))[0]
        if len(out):
            key = "positions" if c["init"] == "explicit" else ("init_radius" if c["init"] == "disc" else "init_count")
            raise SceneError(src, "cellular", key, f"cell {out[0]} at {pos[out[0]].tolist()} lies outside the box")
        cls._check_nutrient(sc)
        if c["max_cells"] < len(pos):
            raise SceneError(src, "cellular", "max_cells", f"is {c['max_cells']}, below the {len(pos)} first cells")
        ext = box["hi"] - box["lo"]
        if np.any(periodic & (ext < 2 * max(r_att, r_nbr))):
            raise SceneError(src, "box", "hi", "a periodic axis must be at least twice the larger of "
                                               f"attract_radius and neighbour_radius ({max(r_att, r_nbr):g}) long")

    @staticmethod
    def _check_nutrient(sc):
        src, nu, dt = sc.source, sc["nutrient"], sc["scene"]["dt"]
        if not nu["enabled"]:
            return
        if nu["diffusion"] * dt > MAX_DIFFUSION_DT:
            raise SceneError(src, "nutrient", "diffusion",
                             f"diffusion * dt must be at most {MAX_DIFFUSION_DT:g} (the explicit exchange keeps "
                             f"nutrient >= 0 for up to {1 / MAX_DIFFUSION_DT:g} neighbours without consumption), got "
                             f"{nu['diffusion']:g} * {dt:g} = {nu['diffusion'] * dt:g}")
        if nu["consumption"] * dt > 1.0:
            raise SceneError(src, "nutrient", "consumption",
                             f"consumption * dt must be at most 1, got {nu['consumption'] * dt:g}")
        if nu["source"] == "light" and not np.linalg.norm(nu["light_direction"]) > 0:
            raise SceneError(src, "nutrient", "light_direction", "must not be zero with source = 'light'")

    # -- composition ---------------------------------------------------------------------------
    def setup(self, substeps):
        sc = self.scene
        c, box = sc["cellular"], sc["box"]
        self.dt = sc["scene"]["dt"]
        # x += v dt with v the rules' velocity (no inertia): named for the CLI's summary line
        self.integrator = "overdamped-euler"
        self.seed = int(sc["scene"]["seed"])
        self.substeps = 1 if substeps in (None, "auto") else int(substeps)
        self.distance = d = c["distance"]
        r_att, r_nbr = derived_radii(c)
        self.dims = c["dims"]
        self.max_cells = int(c["max_cells"])
        pos = initial_cells(c, self.seed)
        n = len(pos)
        cap = max(n, int(c["capacity"] or 0), 1)
        nu = sc["nutrient"]
        self.nutrient = bool(nu["enabled"])
        names = ATTRIBUTES + (NUTRIENT_ATTRIBUTES if self.nutrient else ())
        self.state = ParticleState(self.be, self.dtype, cap, names)
        first = {"cell_nut": np.full(n, nu["initial"])} if self.nutrient else {}
        self.state.set(n, pos=pos, vel=np.zeros_like(pos), id=np.arange(n, dtype=np.int64),
                       cell_gen=np.zeros(n, np.int32), cell_born=np.zeros(n, np.int64), **first)
        if self.nutrient:
            self.frame_names = CellularModel.frame_names + ("cell_nut",)
        self.next_id = n
        be = self.be
        mp = np.zeros(K.CELL_MP_N)
        mp[K.CELL_MP_D] = d
        mp[K.CELL_MP_REP] = c["repel_weight"]
        mp[K.CELL_MP_ATT] = c["attract_weight"]
        mp[K.CELL_MP_ATT2] = r_att * r_att
        mp[K.CELL_MP_NBR2] = r_nbr * r_nbr
        mp[K.CELL_MP_PLAN] = c["planarity_weight"] if self.dims == 3 else 0.0
        mp[K.CELL_MP_DIMS] = self.dims
        mp[K.CELL_MP_TARGET] = 1.0 if c["planarity_target"] == "centroid" else 0.0
        self.mp = be.asarray(mp, self.dtype)
        mpd = np.zeros(K.CELL_DP_N)
        mpd[K.CELL_DP_PROB] = -math.expm1(-c["division_rate"] * self.dt)
        mpd[K.CELL_DP_HALF] = 0.5 * d
        self.mpd = be.asarray(mpd, self.dtype)
        ipd = np.zeros(K.CELL_DI_N, np.int64)
        ipd[K.CELL_DI_NMIN] = c["min_neighbours"]
        ipd[K.CELL_DI_NMAX] = c["max_neighbours"]
        ipd[K.CELL_DI_COOL] = int(math.ceil(c["cooldown"] / self.dt - 1e-9))
        ipd[K.CELL_DI_DIMS] = self.dims
        ipd[K.CELL_DI_OUTWARD] = 1 if c["direction"] == "outward" else 0
        self.ipd = be.asarray(ipd, np.int64)
        if self.nutrient:
            mn = np.zeros(K.CELL_NP_N)
            mn[K.CELL_NP_DT] = self.dt
            mn[K.CELL_NP_DIFF] = nu["diffusion"]
            mn[K.CELL_NP_RATE] = nu["source_rate"]
            if nu["source"] == "light":
                mn[K.CELL_NP_LIGHT] = 1.0
                mn[K.CELL_NP_LX:K.CELL_NP_LZ + 1] = nu["light_direction"] / np.linalg.norm(nu["light_direction"])
            mn[K.CELL_NP_CONS] = nu["consumption"]
            mn[K.CELL_NP_THR] = nu["threshold"]
            mn[K.CELL_NP_HALFD] = 0.5 * d
            self.mn = be.asarray(mn, self.dtype)
        self.ip, self.bc = self._box_parameters(self.dt)
        self._no_g = be.zeros(1, np.int64)
        periodic = [b == "periodic" for b in box["boundary"]]
        self.grid = UniformGrid(be, self.kernel_set, box["lo"], box["hi"], max(r_att, r_nbr), periodic, "sort",
                                "linear", self.dtype, cap, 16)
        self.last = {"births": 0}

    # -- the step ------------------------------------------------------------------------------
    def neighbour_pass(self):
        """The rules' pass over the live cells (owned + ghosts under MPI): ``vel``, ``cell_nbr``,
        ``cell_out`` of every cell, and with the nutrient rule ``cell_lap``. Afterwards
        ``state.n`` is the owned count."""
        with self.ctx.pair_pass(()) as reuse:
            st = self.state
            if self.nutrient:
                ks, gp, table, order, data = self.pair_view(
                    {"pos": st["pos"], "id": st["id"], "cell_nut": st["cell_nut"]}, NUTRIENT_BINDINGS, reuse=reuse,
                    timer=self.timer)
                with self.timer.phase("rules"):
                    ks.launch("k_cell_pass_nut", st.n, gp, self.grid.gi, table, order, data, self.mp, st["vel"],
                              st["cell_nbr"], st["cell_out"], st["cell_lap"])
                return
            ks, gp, table, order, data = self.pair_view({"pos": st["pos"], "id": st["id"]}, reuse=reuse,
                                                        timer=self.timer)
            with self.timer.phase("rules"):
                ks.launch("k_cell_pass", st.n, gp, self.grid.gi, table, order, data, self.mp, st["vel"],
                          st["cell_nbr"], st["cell_out"])

    def _step_once(self):
        self.neighbour_pass()
        st = self.state
        with self.timer.phase("move"):
            self.ks.launch("k_cell_move", st.n, st["pos"], st["vel"], self.ip, self.bc)
        if self.nutrient and st.n:
            with self.timer.phase("nutrient"):
                self.ks.launch("k_cell_feed", st.n, self.mn, st["cell_nut"], st["cell_lap"], st["cell_out"])
        with self.timer.phase("divide"):
            self.last = {"births": self.divide()}

    def divide(self):
        """Divide this step's boundary cells (after :meth:`neighbour_pass`, over the owned cells);
        returns the daughters this process appended. Collective under MPI."""
        st, ks, be, ctx = self.state, self.ks, self.be, self.ctx
        n = st.n
        total = ctx.allreduce(n)
        allowed = self.max_cells - total
        if allowed <= 0:
            return 0
        step = self.step_count
        if n and self.nutrient:
            ks.launch("k_cell_want_nut", n, self.seed, step, self.mpd, self.ipd, st["id"], st["cell_nbr"],
                      st["cell_born"], st["cell_nut"], self.mn, st["cell_want"])
        elif n:
            ks.launch("k_cell_want", n, self.seed, step, self.mpd, self.ipd, st["id"], st["cell_nbr"],
                      st["cell_born"], st["cell_want"])
        local = exclusive_offsets(be, ks, st["cell_want"], n, st["cell_off"])
        if ctx.size > 1:
            counts = np.zeros(ctx.size, np.int64)
            counts[ctx.rank] = local
            counts = ctx.allreduce(counts)
            every = int(counts.sum())
            if every == 0:
                return 0
            start = int(counts[:ctx.rank].sum())
            own = np.zeros(0, np.int64)
            if local:
                ks.launch("k_cell_candidates", n, st["cell_want"], st["cell_off"], st["id"], st["cell_cand"])
                own = be.to_host(st["cell_cand"])[:local].astype(np.int64)
            merged = np.zeros(every, np.int64)
            merged[start:start + local] = own
            merged = np.sort(ctx.allreduce(merged))
            place = np.searchsorted(merged, own).astype(np.int64)
            # own parents are in id order, so their places rise: the kept ones are a prefix
            births = int(np.searchsorted(place, allowed))
            gidx, use_g = (be.asarray(place, np.int64) if local else self._no_g), 1
        else:
            every = local
            births = min(local, allowed)
            gidx, use_g = self._no_g, 0
        if births:
            if n + births > st.capacity:
                st.grow(max(2 * st.capacity, n + births))
            ks.launch("k_cell_divide", n, n, self.seed, step, self.next_id, births, use_g, gidx, st["cell_want"],
                      st["cell_off"], self.mpd, self.ipd, st["pos"], st["vel"], st["id"], st["cell_gen"],
                      st["cell_born"], st["cell_out"])
            if self.nutrient:
                ks.launch("k_cell_split_nut", n, n, births, st["cell_want"], st["cell_off"], st["cell_nut"])
            st.n = n + births
        self.next_id += min(every, allowed)
        return births

    # -- queries -------------------------------------------------------------------------------
    def nearest3(self):
        """The ids of each cell's 3 nearest neighbours within the grid cutoff, ``(n, 3)`` int64
        (-1 where it has fewer), in state order: the k-nearest query of the planarity rule on its
        own. Serial runs only (it reads no ghosts)."""
        st = self.state
        ks, gp, table, order, data = self.pair_view({"pos": st["pos"], "id": st["id"]},
                                                    {"pair_init": "cell_knn3_init", "pair_term": "cell_knn3_term"})
        out = self.be.zeros((3, max(st.n, 1)), np.int64)
        ks.launch("k_cell_knn3", st.n, gp, self.grid.gi, table, order, data, self.mp, out)
        return self.be.to_host(out)[:, :st.n].T.copy()

    # -- checkpoints and output ----------------------------------------------------------------
    def checkpoint_extra(self):
        return {**super().checkpoint_extra(), "cellular_next_id": np.array([self.next_id], np.int64)}

    def restore_extra(self, extra):
        super().restore_extra(extra)
        if "cellular_next_id" in extra:
            self.next_id = int(np.asarray(extra["cellular_next_id"])[0])

    def observables(self):
        st = self.state
        gen = st.to_host(("cell_gen",))["cell_gen"]
        out = {"particle_count": float(st.n), "kinetic_energy": self.kinetic_energy(),
               "births": float(self.last["births"]),
               "max_generation": float(gen.max()) if len(gen) else 0.0}
        if self.nutrient:
            out["total_nutrient"] = self.total_nutrient()
        return out

    def total_nutrient(self):
        """The nutrient of this process's cells, summed in float64 (0 without the rule)."""
        if not self.nutrient:
            return 0.0
        return float(np.sum(self.state.to_host(("cell_nut",))["cell_nut"], dtype=np.float64))

    def frame_extra(self, h):
        """``generation``, and for the renderer ``color`` and ``size`` (radius d/2). The colour is
        by generation (blue to red over this frame's range), or with the nutrient rule by
        nutrient (the ramp over the 1st to 99th percentile of this frame's amounts, written as
        ``nutrient`` too)."""
        from ...render.files import color_range, ramp
        gen = h["cell_gen"].astype(np.float64)
        out = {"generation": h["cell_gen"], "size": np.full(len(gen), 0.5 * self.distance)}
        if self.nutrient:
            nut = h["cell_nut"].astype(np.float64)
            lo, hi = color_range(nut)
            out["nutrient"] = h["cell_nut"]
            out["color"] = ramp((nut - lo) / (hi - lo))
            return out
        top = gen.max() if len(gen) else 0.0
        out["color"] = ramp(gen / top if top > 0 else gen)
        return out
