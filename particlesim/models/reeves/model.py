"""Reeves (1983) particle systems: emitters, stochastic attributes, life cycle and division.

A scene with ``[scene] model = "reeves"`` runs :class:`ReevesSimulation`. Particles are
born from ``[[emitters]]``, move under ``[[forces]]``, change colour/transparency/size over
their age, die by the ``[death]`` criteria and may divide (``[[division]]``) into children
drawn by another emitter. See ``docs/reeves.md`` for every key.

One step::

    emit      per emitter: N = floor(mean + variance (2u - 1) + u') births (host scalars from the
              counter-based generator); k_reeves_emit writes slots n .. n+N-1, ids next_id + k
    dynamics  k_reeves_step: forces, ground bounce, age, attribute changes, keep / division flags
    divide    k_reeves_child_count, prefix sum (tiles), k_reeves_children appends after n; a
              child's id derives from its parent's id and its index (no counter)
    compact   ParticleState.compact(keep): stable removal of the dead
    exchange  ctx.migrate(): no force pass (the particles do not interact); under MPI the
              particles that left the rank's slab move to their owners

Under MPI every rank computes every emitter's count (the same numbers), advances
``next_id`` by it, and creates the births ``k`` of its share ``ctx.share(N)`` (``N r / P ..
N (r + 1) / P``): a birth's id, random numbers and
attributes depend on ``k`` and the step only, children on their parent only, so the union
over the ranks is the serial set for every P, with no communication for ids.

Host work per step is per emitter and per phase, never per particle; the device values the
host reads are the kept count inside ``compact`` and, when there are division rules, the
children total and the child-id overflow flag.
"""
import math

import numpy as np

from ... import rng, tunables
from ...engine import Engine, SimulationError
from ...model_registry import register_model
from ...scan import prefix_sum
from ...scene import SceneError
from ...state import ParticleState, register_attribute
from . import emitters as E
from . import lifecycle as L
from .schema import ARRAY_SECTIONS, SECTIONS

register_attribute("age", 1)          # time since birth
register_attribute("lifetime", 1)     # age at which the particle dies
register_attribute("color", 3)        # linear RGB in [0, 1]
register_attribute("alpha", 1)        # opacity in [0, 1] (transparency = 1 - alpha)
register_attribute("size", 1)         # length
register_attribute("shape", 1, np.int32)   # 0 point, 1 blob, 2 streak
register_attribute("group", 1, np.int32)   # emitter (group) index: selects the dynamics rules
register_attribute("divided", 1, np.int32)  # 1 once divided (only with alpha/brightness division events)

OPTIONAL = ("color", "alpha", "size", "shape")
_GEN = {"point": E.RV_GEN_POINT, "sphere": E.RV_GEN_SPHERE, "box": E.RV_GEN_BOX, "disc": E.RV_GEN_DISC,
        "cone": E.RV_GEN_CONE, "line": E.RV_GEN_LINE}
_PSHAPE = {"point": 0, "blob": 1, "streak": 2}
_DIST = {"uniform": E.RV_DIST_UNIFORM, "normal": E.RV_DIST_NORMAL}
_EVENT = {"death": L.RV_EV_DEATH, "age": L.RV_EV_AGE, "alpha": L.RV_EV_ALPHA, "brightness": L.RV_EV_BRIGHT}
#: emitter keys that keyframes may animate (numbers and 3-vectors)
KEYFRAMABLE = ("center", "normal", "radius", "height", "extent", "end", "rate_mean", "rate_variance",
               "direction", "cone_angle", "speed_mean", "speed_spread", "lifetime_mean", "lifetime_spread",
               "color_mean", "color_spread", "alpha_mean", "alpha_spread", "size_mean", "size_spread",
               "inherit_velocity", "velocity")
_BIG = 1e30


def user_attribute(name):
    """State attribute name of the user-defined attribute ``name``."""
    return f"user_{name}"


def shape_area(em):
    """Area of an emitter's generation shape (for ``per_area`` rates)."""
    s, r = em["shape"], em["radius"]
    if s == "sphere":
        return 4 * math.pi * r * r
    if s == "disc":
        return math.pi * r * r
    if s == "box":
        x, y, z = em["extent"]
        return 2 * (x * y + y * z + z * x)
    if s == "cone":
        return math.pi * r * math.sqrt(r * r + em["height"] ** 2)
    raise ValueError(f"shape {s!r} has no area")


def emission_count(seed, e, step, mean, variance):
    """Births of emitter ``e`` at ``step``: floor(mean + variance (2u - 1) + u'), at least 0.

    Reeves' N = mean + Rand * variance with Rand uniform in [-1, 1], rounded stochastically
    so that the expected count is ``mean`` (when mean >= variance). Host draw from the same
    counter-based generator the kernels use, keyed on (emitter, step).
    """
    ident = np.array([e << 40], np.int64)
    u0 = float(rng.uniform(seed, ident, E.RV_PR_COUNT, step, 0)[0])
    u1 = float(rng.uniform(seed, ident, E.RV_PR_COUNT, step, 1)[0])
    x = mean + variance * (2 * u0 - 1) + u1
    return max(0, int(math.floor(x)))


def _interp_keyframes(em, t):
    """The emitter's parameters at time t: keyframed keys interpolated linearly, held outside."""
    kfs = em["keyframes"]
    if not kfs:
        return em
    out = dict(em)
    keys = {k for kf in kfs for k in kf if k != "time"}
    for k in keys:
        pts = sorted((kf["time"], kf[k]) for kf in kfs if k in kf)
        if isinstance(pts[0][1], str):  # direction = "normal"
            out[k] = pts[0][1]
            continue
        ts = [p[0] for p in pts]
        if t <= ts[0]:
            out[k] = pts[0][1]
        elif t >= ts[-1]:
            out[k] = pts[-1][1]
        else:
            j = int(np.searchsorted(ts, t, side="right"))
            t0, v0 = pts[j - 1]
            t1, v1 = pts[j]
            w = (t - t0) / (t1 - t0)
            out[k] = np.asarray(v0) + (np.asarray(v1) - np.asarray(v0)) * w
            if np.ndim(out[k]) == 0:
                out[k] = float(out[k])
    return out


def _unit(v):
    v = np.asarray(v, np.float64)
    n = np.linalg.norm(v)
    return v / n if n > 0 else np.array([0.0, 1.0, 0.0])


@register_model("reeves")
class ReevesSimulation(Engine):
    """Reeves particle systems on one backend (same API as every model,
    :class:`~particlesim.engine.Engine`).

    Allocates only pos, vel, id, age, lifetime, group, the optional attributes listed in
    ``[attributes] use`` and the user attributes of ``[attributes] user``; composes no grid
    and no collision kernel.
    """

    sections = SECTIONS
    array_sections = ARRAY_SECTIONS

    # -- scene checks (called by scene validation) -------------------------------------------
    @classmethod
    def check_scene(cls, sc):
        src = sc.source
        ems = sc["emitters"]
        if not ems:
            raise SceneError(src, "emitters", None, "a reeves scene needs at least one [[emitters]] entry")
        use = sc["attributes"]["use"]
        for a in use:
            if a not in OPTIONAL:
                raise SceneError(src, "attributes", "use", f"unknown attribute {a!r}; choose from {OPTIONAL}")
        users = sc["attributes"]["user"]
        if len(set(users)) != len(users) or not all(u.isidentifier() for u in users):
            raise SceneError(src, "attributes", "user", "names must be distinct identifiers")
        bad = [u for u in users if u in OPTIONAL + ("age", "lifetime", "group", "id", "position", "velocity")]
        if bad:
            raise SceneError(src, "attributes", "user", f"{bad[0]!r} is a built-in attribute name")
        names = []
        eschema = ARRAY_SECTIONS["emitters"]
        for k, em in enumerate(ems):
            where = f"emitters #{k}"
            if em["name"] is None:
                em["name"] = f"emitter{k}"
            if em["name"] in names:
                raise SceneError(src, where, "name", f"duplicate emitter name {em['name']!r}")
            names.append(em["name"])
            if em["shape"] == "line" and em["end"] is None:
                raise SceneError(src, where, "end", "is required for shape = 'line'")
            if em["per_area"] and em["shape"] in ("point", "line"):
                raise SceneError(src, where, "per_area", f"shape {em['shape']!r} has no area")
            if em["stop"] is not None and em["stop"] <= em["start"]:
                raise SceneError(src, where, "stop", "must exceed start")
            modes = [key for key in ("color_rate", "color_ramp", "distance_center") if em[key] is not None]
            if len(modes) > 1:
                raise SceneError(src, where, modes[1], f"give one of color_rate, color_ramp, distance_center "
                                                      f"(got {', '.join(modes)})")
            if em["distance_center"] is not None:
                for key in ("distance_radius", "color_near"):
                    if em[key] is None:
                        raise SceneError(src, where, key, "is required with distance_center")
            for a, keys in (("color", ("color_rate", "color_ramp", "distance_center", "inherit_color")),
                            ("alpha", ("alpha_rate", "alpha_ramp", "inherit_alpha")),
                            ("size", ("size_rate", "size_ramp", "inherit_size"))):
                for key in keys:
                    if em[key] is not None and em[key] is not False and a not in use:
                        raise SceneError(src, where, key, f"needs {a!r} in [attributes] use")
            for a in ("alpha", "size"):
                if em[f"{a}_rate"] is not None and em[f"{a}_ramp"] is not None:
                    raise SceneError(src, where, f"{a}_ramp", f"give {a}_rate or {a}_ramp, not both")
            for key in ("user_mean", "user_spread", "user_rate"):
                for u in (em[key] or {}):
                    if u not in users:
                        raise SceneError(src, where, key, f"{u!r} is not declared in [attributes] user")
            for j, kf in enumerate(em["keyframes"] or []):
                kw = f"{where} keyframes #{j}"
                if "time" not in kf:
                    raise SceneError(src, kw, "time", "is required")
                try:
                    kf["time"] = float(eschema["start"][0](kf["time"]))
                except ValueError as e:
                    raise SceneError(src, kw, "time", str(e)) from None
                for key in kf:
                    if key == "time":
                        continue
                    if key not in KEYFRAMABLE:
                        raise SceneError(src, kw, key, f"cannot be keyframed; keyframable: {', '.join(KEYFRAMABLE)}")
                    try:
                        kf[key] = eschema[key][0](kf[key])
                    except ValueError as e:
                        raise SceneError(src, kw, key, str(e)) from None
                    if key == "end" and em["shape"] != "line":
                        raise SceneError(src, kw, key, "only for shape = 'line'")
        parents = set()
        for k, dv in enumerate(sc["division"]):
            where = f"division #{k}"
            for key in ("parent", "children"):
                if dv[key] is None:
                    raise SceneError(src, where, key, "is required")
                if dv[key] not in names:
                    raise SceneError(src, where, key, f"no emitter named {dv[key]!r}; emitters: {', '.join(names)}")
            if dv["parent"] in parents:
                raise SceneError(src, where, "parent", f"emitter {dv['parent']!r} already has a division rule")
            parents.add(dv["parent"])
            if dv["event"] != "death" and dv["threshold"] is None:
                raise SceneError(src, where, "threshold", f"is required for event = {dv['event']!r}")
            need = {"alpha": "alpha", "brightness": "color"}.get(dv["event"])
            if need and need not in use:
                raise SceneError(src, where, "event", f"needs {need!r} in [attributes] use")
        for k, f in enumerate(sc["forces"]):
            where = f"forces #{k}"
            t = f["type"]
            if t is None:
                raise SceneError(src, where, "type", "is required")
            req = {"gravity": ("acceleration",), "drag": ("coefficient",), "wind": ("coefficient",),
                   "attractor": ("strength",), "repeller": ("strength",), "vortex": ("strength",)}[t]
            for key in req:
                if f[key] is None:
                    raise SceneError(src, where, key, f"is required for type = {t!r}")
        d = sc["death"]
        if (d["region_lo"] is None) != (d["region_hi"] is None):
            raise SceneError(src, "death", "region_hi" if d["region_hi"] is None else "region_lo",
                             "give region_lo and region_hi together")
        if d["region_lo"] is not None and np.any(d["region_hi"] <= d["region_lo"]):
            raise SceneError(src, "death", "region_hi", "must exceed region_lo on every axis")
        if d["alpha_below"] is not None and "alpha" not in use:
            raise SceneError(src, "death", "alpha_below", "needs 'alpha' in [attributes] use")
        if d["brightness_below"] is not None and "color" not in use:
            raise SceneError(src, "death", "brightness_below", "needs 'color' in [attributes] use")

    # -- composition ---------------------------------------------------------------------------
    def setup(self, substeps):
        # the state starts empty: particles come from the emitters, not from [particles]
        scene = self.scene
        s = scene["scene"]
        self.integrator = "symplectic-euler"
        self.dt = s["dt"]
        self.seed = int(s["seed"])
        self.substeps = 1 if substeps in (None, "auto") else int(substeps)

        at = scene["attributes"]
        self.use = tuple(a for a in OPTIONAL if a in at["use"])
        self.users = tuple(at["user"])
        names = ("pos", "vel", "id", "age", "lifetime", "group") + self.use
        # a division event that can recur (alpha / brightness ramps that rise again) divides once
        self._once = any(dv["event"] in ("alpha", "brightness") for dv in scene["division"])
        if self._once:
            names += ("divided",)
        for u in self.users:
            register_attribute(user_attribute(u), 1)
            names += (user_attribute(u),)
        self.state = ParticleState(self.be, self.dtype, at["capacity"], names)
        self.next_id = 0
        self._last = {"births": 0, "deaths": 0, "children": 0}
        self._pending = (0, 0)                  # (births, children) of the step whose deaths are unread

        be, dt = self.be, self.dtype
        self.flags = be.asarray([int(a in self.use) for a in OPTIONAL], np.int64)
        self._dummy_vec = be.zeros((3, 1), dt)
        self._dummy_scalar = be.zeros(1, dt)
        self._dummy_int = be.zeros(1, np.int32)
        self.emitters = scene["emitters"]
        self.enames = [em["name"] for em in self.emitters]
        self._keyframed = any(em["keyframes"] for em in self.emitters)
        self._pack_static()
        self._ep_host = None
        self._upload_emitters(0.0)
        self._alloc_scratch(self.state.capacity)

    def _pack_static(self):
        sc, be, dt = self.scene, self.be, self.dtype
        ne = len(self.emitters)
        gp = np.zeros((ne, L.RV_GP_N))
        gi = np.zeros((ne, L.RV_GI_N), np.int64)
        R = L.RV_RAMP_MAX
        for g, em in enumerate(self.emitters):
            if em["color_rate"] is not None:
                gi[g, L.RV_GI_CMODE] = L.RV_MODE_RATE
                gp[g, L.RV_GP_CRATE:L.RV_GP_CRATE + 3] = em["color_rate"]
            elif em["color_ramp"] is not None:
                r = em["color_ramp"]
                gi[g, L.RV_GI_CMODE] = L.RV_MODE_RAMP
                gi[g, L.RV_GI_CN] = len(r)
                for c in range(4):
                    gp[g, L.RV_GP_CRAMP + c * R:L.RV_GP_CRAMP + c * R + len(r)] = r[:, c]
            elif em["distance_center"] is not None:
                gi[g, L.RV_GI_CMODE] = L.RV_MODE_DIST
                gp[g, L.RV_GP_DIST:L.RV_GP_DIST + 3] = em["distance_center"]
                gp[g, L.RV_GP_DIST + 3] = em["distance_radius"]
                gp[g, L.RV_GP_DIST + 4:L.RV_GP_DIST + 7] = em["color_near"]
                gp[g, L.RV_GP_DIST + 7:L.RV_GP_DIST + 10] = em["color_far"]
            for a, mode_col, rate_col, ramp_col, n_col in (
                    ("alpha", L.RV_GI_AMODE, L.RV_GP_ARATE, L.RV_GP_ARAMP, L.RV_GI_AN),
                    ("size", L.RV_GI_SMODE, L.RV_GP_SRATE, L.RV_GP_SRAMP, L.RV_GI_SN)):
                if em[f"{a}_rate"] is not None:
                    gi[g, mode_col] = L.RV_MODE_RATE
                    gp[g, rate_col] = em[f"{a}_rate"]
                elif em[f"{a}_ramp"] is not None:
                    r = em[f"{a}_ramp"]
                    gi[g, mode_col] = L.RV_MODE_RAMP
                    gi[g, n_col] = len(r)
                    gp[g, ramp_col:ramp_col + len(r)] = r[:, 0]
                    gp[g, ramp_col + R:ramp_col + R + len(r)] = r[:, 1]
        rules = sc["division"]
        dv = np.zeros((max(len(rules), 1), 2))
        dvi = np.zeros(max(len(rules), 1), np.int64)
        for r, rule in enumerate(rules):
            p = self.enames.index(rule["parent"])
            gi[p, L.RV_GI_DIV_EVENT] = _EVENT[rule["event"]]
            gi[p, L.RV_GI_DIV_RULE] = r
            gp[p, L.RV_GP_DIV_T] = rule["threshold"] if rule["threshold"] is not None else 0.0
            dv[r] = rule["count_mean"], rule["count_variance"]
            dvi[r] = self.enames.index(rule["children"])
        self.nrules = len(rules)
        # child ids: the child index (+1) lives in a cb-bit chunk of the id (emitters.py)
        bound = max([int(math.ceil(rule["count_mean"] + abs(rule["count_variance"]) + 1)) for rule in rules],
                    default=1)
        self.child_bits = max(1, bound.bit_length())
        self._err = be.zeros(1, np.int32)
        # (children this step, id overflow, live count): one copy to the host
        self._div_out = be.zeros(3, np.int64)
        self._before = be.zeros(1, np.int64)    # the live count before this step's compaction
        self.gp, self.gi = be.asarray(gp, dt), be.asarray(gi, np.int64)
        self.dv, self.dvi = be.asarray(dv, dt), be.asarray(dvi, np.int64)

        forces = list(sc["forces"])
        g0 = sc["scene"]["gravity"]
        if np.any(g0 != 0):
            forces.insert(0, {"type": "gravity", "acceleration": g0})
        fp = np.zeros((max(len(forces), 1), L.RV_FP_N))
        fi = np.zeros(max(len(forces), 1), np.int64)
        for f, fo in enumerate(forces):
            t = fo["type"]
            if t == "gravity":
                fi[f] = L.RV_F_GRAVITY
                fp[f, :3] = fo["acceleration"]
            elif t in ("drag", "wind"):
                fi[f] = L.RV_F_WIND
                fp[f, :3] = fo["velocity"] if t == "wind" else 0.0
                fp[f, 3] = fo["coefficient"]
            elif t in ("attractor", "repeller"):
                fi[f] = L.RV_F_ATTRACT
                fp[f, :3] = fo["center"]
                fp[f, 3] = fo["strength"] * (1 if t == "attractor" else -1)
                fp[f, 4] = fo["softening"]
            else:
                fi[f] = L.RV_F_VORTEX
                fp[f, :3] = fo["center"]
                fp[f, 3:6] = fo["axis"]
                fp[f, 6] = fo["strength"]
                fp[f, 7] = fo["core"]
        self.nforces = len(forces)
        self.fp, self.fi = be.asarray(fp, dt), be.asarray(fi, np.int64)

        d = sc["death"]
        di = np.zeros(L.RV_DI_N, np.int64)
        dp = np.zeros(L.RV_DP_N)
        di[L.RV_DI_LIFETIME] = int(d["lifetime"])
        if d["region_lo"] is not None:
            di[L.RV_DI_ROI] = 1
            dp[L.RV_DP_ROI_LO:L.RV_DP_ROI_LO + 3] = d["region_lo"]
            dp[L.RV_DP_ROI_HI:L.RV_DP_ROI_HI + 3] = d["region_hi"]
        di[L.RV_DI_GROUND] = {"none": 0, "die": L.RV_GROUND_DIE, "bounce": L.RV_GROUND_BOUNCE}[d["ground"]]
        dp[L.RV_DP_GPOINT:L.RV_DP_GPOINT + 3] = d["ground_point"]
        dp[L.RV_DP_GNORMAL:L.RV_DP_GNORMAL + 3] = d["ground_normal"]
        dp[L.RV_DP_REST] = d["restitution"]
        dp[L.RV_DP_FRICTION] = d["friction"]
        if d["alpha_below"] is not None:
            di[L.RV_DI_ALPHA] = 1
            dp[L.RV_DP_ALPHA] = d["alpha_below"]
        if d["brightness_below"] is not None:
            di[L.RV_DI_BRIGHT] = 1
            dp[L.RV_DP_BRIGHT] = d["brightness_below"]
        self.di, self.dp = be.asarray(di, np.int64), be.asarray(dp, dt)

        # user attributes: up[e, u] = mean, spread, min, max; urate[u][g]
        nu = max(len(self.users), 1)
        up = np.zeros((ne, nu, 4))
        up[:, :, 3] = _BIG
        up[:, :, 2] = -_BIG
        urate = np.zeros((nu, ne))
        uinh = np.zeros(ne, np.int64)
        for e, em in enumerate(self.emitters):
            for u, name in enumerate(self.users):
                up[e, u, 0] = (em["user_mean"] or {}).get(name, 0.0)
                up[e, u, 1] = (em["user_spread"] or {}).get(name, 0.0)
                urate[u, e] = (em["user_rate"] or {}).get(name, 0.0)
            uinh[e] = int(em["inherit_user"])
        self.up = be.asarray(up, dt)
        self.ud = be.zeros((ne, nu), np.int64)
        self.uinherit = be.asarray(uinh, np.int64)
        self.urate = [be.asarray(urate[u], dt) for u in range(len(self.users))]
        self._urate_any = [bool(np.any(urate[u] != 0)) for u in range(len(self.users))]

    def _emitter_rows(self, t):
        ne = len(self.emitters)
        ep = np.zeros((ne, E.RV_EP_N))
        ei = np.zeros((ne, E.RV_EI_N), np.int64)
        rates = []
        for e, em0 in enumerate(self.emitters):
            em = _interp_keyframes(em0, t)
            ep[e, E.RV_EP_CX:E.RV_EP_CX + 3] = em["center"]
            nrm = _unit(em["normal"])
            ep[e, E.RV_EP_NX:E.RV_EP_NX + 3] = nrm
            ep[e, E.RV_EP_EX:E.RV_EP_EX + 3] = em["end"] if em["shape"] == "line" else em["extent"]
            ep[e, E.RV_EP_RADIUS] = em["radius"]
            ep[e, E.RV_EP_HEIGHT] = em["height"]
            if isinstance(em["direction"], str):
                ei[e, E.RV_EI_USE_NORMAL] = 1
                ep[e, E.RV_EP_DX:E.RV_EP_DX + 3] = nrm
            else:
                ep[e, E.RV_EP_DX:E.RV_EP_DX + 3] = _unit(em["direction"])
            ep[e, E.RV_EP_COSCONE] = math.cos(math.radians(em["cone_angle"]))
            for col, a in ((E.RV_EP_SPEED, "speed"), (E.RV_EP_LIFE, "lifetime"), (E.RV_EP_ALPHA, "alpha"),
                           (E.RV_EP_SIZE, "size")):
                ep[e, col] = em[f"{a}_mean"]
                ep[e, col + 1] = em[f"{a}_spread"]
                ep[e, col + 2] = em[f"{a}_min"]
                ep[e, col + 3] = em[f"{a}_max"] if em[f"{a}_max"] is not None else _BIG
            ep[e, E.RV_EP_COLOR:E.RV_EP_COLOR + 3] = em["color_mean"]
            ep[e, E.RV_EP_COLOR + 3:E.RV_EP_COLOR + 6] = em["color_spread"]
            ep[e, E.RV_EP_COLOR + 6] = em["color_min"]
            ep[e, E.RV_EP_COLOR + 7] = em["color_max"]
            ep[e, E.RV_EP_INHERIT_V] = em["inherit_velocity"]
            ep[e, E.RV_EP_VEL:E.RV_EP_VEL + 3] = em["velocity"]
            ei[e, E.RV_EI_SHAPE] = _GEN[em["shape"]]
            ei[e, E.RV_EI_SURFACE] = int(em["surface"])
            for j, a in enumerate(("speed", "lifetime", "color", "alpha", "size")):
                ei[e, E.RV_EI_DIST + j] = _DIST[em[f"{a}_dist"]]
            ei[e, E.RV_EI_PSHAPE] = _PSHAPE[em["particle_shape"]]
            ei[e, E.RV_EI_GROUP] = e
            ei[e, E.RV_EI_INHERIT:E.RV_EI_INHERIT + 3] = (em["inherit_color"], em["inherit_alpha"],
                                                          em["inherit_size"])
            rates.append(self._rate(em, t))
        return ep, ei, rates

    @staticmethod
    def _rate(em, t):
        """(mean, variance) of the births per step of emitter ``em`` (parameters at time t)."""
        if not (em["start"] <= t and (em["stop"] is None or t < em["stop"])):
            return 0.0, 0.0
        mean, var = em["rate_mean"], em["rate_variance"]
        if em["per_area"]:
            area = shape_area(em)
            mean, var = mean * area, var * area
        return mean, var

    def _rates(self, t):
        return [self._rate(em, t) for em in self.emitters]

    def _upload_emitters(self, t):
        ep, ei, rates = self._emitter_rows(t)
        self.rates = rates
        if self._ep_host is None or not np.array_equal(ep, self._ep_host) or not np.array_equal(ei, self._ei_host):
            self._ep_host, self._ei_host = ep, ei
            if getattr(self, "ep", None) is not None and self.ep.shape == ep.shape:
                # keyframes change the rows every step: copy into the device arrays, no allocation
                self.be.copy_into(self.ep, np.ascontiguousarray(ep, self.dtype))
                self.be.copy_into(self.ei, np.ascontiguousarray(ei, np.int64))
            else:
                self.ep = self.be.asarray(ep, self.dtype)
                self.ei = self.be.asarray(ei, np.int64)

    def _alloc_scratch(self, cap):
        """Per-particle scratch (flags, child counts, offsets) of ``cap`` entries, keeping contents."""
        be = self.be
        old = getattr(self, "keep", None)
        new = {"keep": be.zeros(cap, np.int32), "div": be.zeros(cap, np.int32),
               "cnt": be.zeros(cap, np.int64), "off": be.zeros(cap, np.int64)}
        if old is not None:
            for k, a in new.items():
                src = getattr(self, k)
                self.ks.launch("k_put_scalar", src.shape[0], src, a, 0)
        for k, a in new.items():
            setattr(self, k, a)
        self._scratch_cap = cap
        prefix_sum(be, self.ks).reserve(cap)   # the division scan's levels: no allocation in a step

    def _ensure_capacity(self, need):
        st = self.state
        if need > st.capacity:
            st.grow(max(2 * st.capacity, need))
        if st.capacity > self._scratch_cap:
            self._alloc_scratch(st.capacity)

    def _arrays(self):
        st = self.state
        u = self.use
        return (st["pos"], st["vel"], st["id"], st["lifetime"], st["age"], st["group"],
                st["color"] if "color" in u else self._dummy_vec,
                st["alpha"] if "alpha" in u else self._dummy_scalar,
                st["size"] if "size" in u else self._dummy_scalar,
                st["shape"] if "shape" in u else self._dummy_int)

    # -- the step ------------------------------------------------------------------------------
    def _step_once(self):
        # The live count stays on the device through the step (births at the device count,
        # deaths by deferred compaction; launches over the host's bound of it skip the slots
        # past it): a GPU step without division copies nothing to the host. Division reads its
        # children's count, which sizes the capacity, and the exact live count in that copy.
        st, ks, be = self.state, self.ks, self.be
        s, t = self.step_count, self.step_count * self.dt
        self._ensure_capacity(st.n_bound)  # the state may have grown outside the step (migration)
        if self._keyframed:
            self._upload_emitters(t)
        else:
            self.rates = self._rates(t)
        counts = [emission_count(self.seed, e, s, m, v) if m > 0 or v > 0 else 0
                  for e, (m, v) in enumerate(self.rates)]
        total = sum(counts)
        if self.nrules and self.next_id + total > (1 << E.RV_ID_EMIT_BITS):
            raise SimulationError(f"step {s}: emission id {self.next_id + total - 1} needs more than "
                                  f"{E.RV_ID_EMIT_BITS} bits (with [[division]] rules children take the "
                                  "higher id bits)")
        shares = [self.ctx.share(m) for m in counts]
        births = sum(k1 - k0 for k0, k1 in shares)
        with self.timer.phase("emit"):
            if total:
                st.reserve(births)
                self._ensure_capacity(st.capacity)
                pos, vel, ids, life, age, grp, color, alpha, size, shape = self._arrays()
                cnt, o = st.count(), 0     # birth slots: the device count plus o
                for e, m in enumerate(counts):
                    k0, k1 = shares[e]
                    if k1 > k0:
                        ks.launch("k_reeves_emit", k1 - k0, cnt, o, k0, self.next_id, self.seed, s, e, 0, self.ep,
                                  self.ei, pos, vel, ids, life, age, grp, color, alpha, size, shape, self.flags,
                                  self.keep)
                        for u, name in enumerate(self.users):
                            ks.launch("k_reeves_user_emit", k1 - k0, cnt, o, k0, self.seed, s, e, 0, u, self.up,
                                      self.ud, st[user_attribute(name)])
                        if self._once:
                            ks.launch("k_put_scalar_at_count", k1 - k0, self._zeros_int(k1 - k0), st["divided"],
                                      cnt, o)
                        o += k1 - k0
                    self.next_id += m
                st.add_deferred(o)
        n = st.n_bound
        pos, vel, ids, life, age, grp, color, alpha, size, shape = self._arrays()
        with self.timer.phase("integrate"):
            cnt = st.count()
            ks.launch("k_reeves_step", n, cnt, self.dtype.type(self.dt), self.nforces, self.fi, self.fp, self.gi,
                      self.gp, self.di, self.dp, pos, vel, age, life, grp, color, alpha, size, self.flags,
                      self.keep, self.div)
            for u, name in enumerate(self.users):
                if self._urate_any[u]:
                    ks.launch("k_reeves_user_rate", n, cnt, self.dtype.type(self.dt), grp, self.urate[u],
                              st[user_attribute(name)])
        children = 0
        if self.nrules and n:
            with self.timer.phase("divide"):
                children = self._divide(n)
        with self.timer.phase("compact"):
            # the count before compaction, kept on the device: deaths are read only if asked for
            ks.launch("k_copy_int", 1, st.count(), 0, self._before, 0)
            st.compact_deferred(self.keep)
        self._last = None
        self._pending = (births, children)
        # no force pass (the particles do not interact): under MPI the particles that left
        # this rank's slab move to their owners
        self.ctx.migrate()

    @property
    def last(self):
        """This step's events: ``{"births", "deaths", "children"}`` (ints). The deaths are the
        count before compaction less the count after: reading them after a deferred
        compaction copies both counts to the host."""
        if self._last is None:
            births, children = self._pending
            before = int(self.be.to_host(self._before)[0])
            self._last = {"births": births, "deaths": before - self.state.n, "children": children}
        return self._last

    @last.setter
    def last(self, value):
        self._last = value

    def _zeros_int(self, m):
        z = getattr(self, "_zi", None)
        if z is None or z.shape[0] < m:
            z = self._zi = self.be.zeros(max(m, 64), np.int32)
        return z

    def _divide(self, bound):
        st, ks, be = self.state, self.ks, self.be
        divided = st["divided"] if self._once else self._dummy_int
        cnt = st.count()
        ks.launch("k_reeves_child_count", bound, cnt, self.seed, self.div, st["id"], self.dv, self.cnt,
                  self.child_bits, 1 if self._once else 0, divided, self._err)
        total = prefix_sum(be, ks).offsets(self.cnt, bound, self.off)  # each parent's first child slot
        # the children's count, the id-overflow flag and the live count come back in one copy
        ks.launch("k_copy_int", 1, total, 0, self._div_out, 0)
        ks.launch("k_copy_int", 1, self._err, 0, self._div_out, 1)
        ks.launch("k_copy_int", 1, cnt, 0, self._div_out, 2)
        c, err, n = (int(x) for x in be.to_host(self._div_out))
        st.learn(n)
        if err:
            raise SimulationError(f"step {self.step_count}: a division child's id does not fit in 63 bits "
                                  f"(too many generations of division at {self.child_bits} bits per child index "
                                  f"above the {E.RV_ID_EMIT_BITS} emission bits)")
        if c == 0:
            return 0
        self._ensure_capacity(n + c)
        pos, vel, ids, life, age, grp, color, alpha, size, shape = self._arrays()
        ks.launch("k_reeves_children", n, n, self.child_bits, self.seed, self.div, self.cnt, self.off, self.dvi,
                  self.ep, self.ei, pos, vel, ids, life, age, grp, color, alpha, size, shape, self.flags, self.keep)
        for u, name in enumerate(self.users):
            ks.launch("k_reeves_user_children", n, n, self.seed, self.div, self.cnt, self.off, self.dvi, ids, u,
                      self.up, self.ud, self.uinherit, st[user_attribute(name)])
        if self._once:
            ks.launch("k_put_scalar", c, self._zeros_int(c), st["divided"], n)
        st.n = n + c
        return c

    def checkpoint_extra(self):
        return {**super().checkpoint_extra(), "reeves_next_id": np.array([self.next_id], np.int64)}

    def restore_extra(self, extra):
        super().restore_extra(extra)
        if "reeves_next_id" in extra:
            self.next_id = int(np.asarray(extra["reeves_next_id"])[0])

    # -- live-tunable parameters (particlesim/tunables.py) --------------------------------------
    def tunable_parameters(self):
        """``<emitter>.rate``: each emitter's mean births per step (per unit area with
        ``per_area``), from 0 to 10 times its scene value or 100; not for an emitter whose
        ``rate_mean`` is keyframed (the keyframes set it)."""
        out = []
        for g, em in enumerate(self.emitters):
            if any("rate_mean" in kf for kf in (em["keyframes"] or [])):
                continue
            unit = "per unit area per step" if em["per_area"] else "per step"
            out.append(tunables.Tunable(f"{em['name']}.rate", f"births {unit} of emitter {em['name']!r} (mean)",
                                        0.0, max(100.0, 10 * float(self.scene["emitters"][g]["rate_mean"])),
                                        lambda g=g: float(self.emitters[g]["rate_mean"]),
                                        lambda v, g=g: self._retune_rate(g, v)))
        return out

    def _retune_rate(self, g, value):
        # the run's own copy of the emitter tables: the Scene keeps the file's values
        self.emitters = [dict(em) for em in self.emitters]
        self.emitters[g]["rate_mean"] = value

    # -- output --------------------------------------------------------------------------------
    def observables(self):
        return {"particle_count": float(self.state.n), "kinetic_energy": self.kinetic_energy(),
                "births": float(self.last["births"]), "deaths": float(self.last["deaths"]),
                "children": float(self.last["children"])}

    @property
    def frame_names(self):
        return ("pos", "vel", "id", "age") + self.use + tuple(user_attribute(u) for u in self.users)

    def frame_fields(self):
        """Host arrays of one frame: pos, vel, id and the extra per-particle fields."""
        return self.state.to_host(self.frame_names)

    def frame_extra(self, h):
        extra = {k: h[k] for k in self.use}
        extra["age"] = h["age"]
        for u in self.users:
            extra[u] = h[user_attribute(u)]
        return extra
