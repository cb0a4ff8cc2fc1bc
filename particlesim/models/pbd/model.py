"""Position-based dynamics (``[scene] model = "pbd"``): cloth and ropes by constraint projection.

Mueller et al. 2007's loop with XPBD compliance (Macklin et al. 2016), as Jacobi iterations
(kernels.py has the equations). One step, written once against the step context::

    pair_pass block (under MPI: migration, then the ghosts arrive)
        predict       v <- damp v + dt g, p = x + dt v (owned rows and ghosts alike)
        id table      (id, row) of every row, radix-sorted; each bond slot's partner id ->
                      its row by binary search (the topology is by id, so it survives
                      compaction, permutation and migration); multipliers reset
        neighbours    the shared grid built once, on p (contacts only)
        iterations    contacts (pair pass, re-gathered), bonds, walls/planes/spheres; the
                      ghosts' p refreshed from their owners before every iteration after the first
        finish        v = (p - x) / dt, x = p (owned rows)

Bonds are per-particle slots (``pbd_bond`` partner ids, ``pbd_rest`` rest lengths; persistent
attributes, so checkpoints, permutation and migration carry them). The XPBD multipliers
(``pbd_lam``) live within one step (reset at its start, as XPBD does), so they are scratch.
Every bond must be shorter than the halo (the grid cutoff, which is also the MPI ghost width):
then each owned particle finds all its partners among the owned and ghost rows. A bond that
stretches past it stops the run (:class:`SimulationError`), serially as under MPI.
"""
import math

import numpy as np

from ...engine import Engine, SimulationError
from ...grid import UniformGrid
from ...model_registry import register_model
from ...radix import RadixSorter
from ...scene import SceneError
from ...state import ParticleState, register_attribute
from . import kernels as K
from . import topology as T
from .schema import PBD

register_attribute("pbd_bond", K.PBD_SLOTS, np.int64, "persistent")  # partner id per slot (-1: empty)
register_attribute("pbd_rest", K.PBD_SLOTS, "real", "persistent")    # rest length per slot, length
register_attribute("pbd_p", 3, "real", "ghost")                      # predicted / projected position
register_attribute("pbd_rows", K.PBD_SLOTS, np.int64, "scratch")     # partner row per slot this step
register_attribute("pbd_nb", 1, np.int32, "scratch")                 # bond count (topology)
register_attribute("pbd_lam", K.PBD_SLOTS, "real", "scratch")        # XPBD multiplier per slot
register_attribute("pbd_dp", 3, "real", "scratch")                   # correction of this iteration
register_attribute("pbd_dc", 3, "real", "scratch")                   # contact part of it

ATTRIBUTES = ("pos", "vel", "id", "inv_mass", "radius", "pbd_bond", "pbd_rest", "pbd_p", "pbd_rows", "pbd_nb",
              "pbd_lam", "pbd_dp", "pbd_dc")


def radius(s):
    """The collision radius: ``[pbd] radius``, or half the shortest link."""
    return float(s["radius"]) if s["radius"] is not None else 0.5 * T.link_length(s)


def halo(s):
    """The neighbour cutoff and MPI halo width: ``[pbd] halo``, or max(2 r + skin, 1.5 x the
    longest bond) (room for bonds to stretch by half)."""
    if s["halo"] is not None:
        return float(s["halo"])
    r = radius(s)
    skin = float(s["skin"]) if s["skin"] is not None else 0.5 * r
    return max(2 * r + skin, 1.5 * T.longest_bond(s))


@register_model("pbd")
class PBDModel(Engine):
    """A rope or a cloth of particles joined by distance constraints (docs/pbd.md)."""

    sections = {"pbd": PBD}
    conserves_energy = False  # damping, and constraint projection is dissipative
    frame_names = ("pos", "vel", "id", "radius", "inv_mass")

    # -- scene checks ----------------------------------------------------------------------------
    @classmethod
    def check_scene(cls, sc):
        src, s, box = sc.source, sc["pbd"], sc["box"]
        if s["body"] is None:
            raise SceneError(src, "pbd", "body", "is required: \"rope\" or \"cloth\"")
        need = ("count", "start", "end") if s["body"] == "rope" else ("origin", "u", "v", "nu", "nv")
        for key in need:
            if s[key] is None:
                raise SceneError(src, "pbd", key, f"is required for a {s['body']}")
        if s["body"] == "rope":
            if np.linalg.norm(s["end"] - s["start"]) == 0 and s["length"] is None:
                raise SceneError(src, "pbd", "end", "equals start: give a [pbd] length for the rope")
        else:
            for key in ("u", "v"):
                if np.linalg.norm(s[key]) == 0:
                    raise SceneError(src, "pbd", key, "must not be the zero vector")
            if np.linalg.norm(np.cross(s["u"], s["v"])) < 1e-12 * np.linalg.norm(s["u"]) * np.linalg.norm(s["v"]):
                raise SceneError(src, "pbd", "v", "is parallel to u: the sheet has no area")
        n = T.body_count(s)
        if n >= 2 ** 31:
            raise SceneError(src, "pbd", "count", f"{n} particles: ids must stay below 2^31")
        for p in (s["pins"] or ()):
            if not -n <= p < n:
                raise SceneError(src, "pbd", "pins", f"index {p} is outside the body's {n} particles")
        if any(b == "periodic" for b in box["boundary"]):
            raise SceneError(src, "box", "boundary", "periodic axes are not supported by the pbd model "
                                                     "(bonds would cross the wrap): use reflect or open")
        r = radius(s)
        h = halo(s)
        longest = T.longest_bond(s)
        if longest >= h:
            raise SceneError(src, "pbd", "halo", f"{h:g} is not longer than the longest bond ({longest:g}): "
                                                 "bonds must be shorter than the halo width")
        if 2 * r >= h:
            raise SceneError(src, "pbd", "halo", f"{h:g} must exceed the contact distance 2 radius = {2 * r:g}")
        pos = T.build(s)[0]
        for a in range(3):
            if box["boundary"][a] != "reflect":
                continue
            out = (pos[:, a] < box["lo"][a]) | (pos[:, a] > box["hi"][a])
            if np.any(out):
                k = int(np.argmax(out))
                raise SceneError(src, "pbd", "start" if s["body"] == "rope" else "origin",
                                 f"particle {k} at {pos[k].tolist()} lies outside the box")
        for key in ("spheres", "planes"):
            rows = s[key]
            if rows is None:
                continue
            for k, row in enumerate(rows):
                if key == "spheres" and row[3] <= 0:
                    raise SceneError(src, "pbd", key, f"entry {k}: the radius must be > 0, got {row[3]:g}")
                if key == "planes" and np.linalg.norm(row[:3]) == 0:
                    raise SceneError(src, "pbd", key, f"entry {k}: the normal must not be the zero vector")

    # -- set-up ------------------------------------------------------------------------------------
    def setup(self, substeps):
        sc = self.scene
        s, box = sc["pbd"], sc["box"]
        self.dt = float(sc["scene"]["dt"])
        self.substeps = 1
        self.iterations = int(s["iterations"])
        self.contacts = bool(s["self_collision"])
        pos, bond, rest = T.build(s)
        n = len(pos)
        self.n_total = n
        self.nbits = max(1, int(n - 1).bit_length())
        self.radius = radius(s)
        self.halo = halo(s)
        inv_mass = np.full(n, 1.0 / float(s["particle_mass"]))
        self.pins = T.pin_indices(s)
        inv_mass[self.pins] = 0.0
        vel = np.tile(np.asarray(s["velocity"], float), (n, 1))
        vel[self.pins] = 0.0
        self.state = ParticleState(self.be, self.dtype, max(n, 1), ATTRIBUTES)
        self.state.set(n, pos=pos, vel=vel, id=np.arange(n, dtype=np.int64), inv_mass=inv_mass,
                       radius=np.full(n, self.radius), pbd_bond=bond, pbd_rest=rest, pbd_p=pos)

        mp = np.zeros(K.PBD_N)
        mp[K.PBD_OMEGA] = s["omega"]
        mp[K.PBD_DT] = self.dt
        mp[K.PBD_DAMP] = math.exp(-float(sc["scene"]["global_damping"]) * self.dt)
        mp[K.PBD_GX:K.PBD_GX + 3] = sc["scene"]["gravity"]
        mp[K.PBD_HALO2] = self.halo * self.halo
        mp[K.PBD_MU] = s["friction"]
        spheres = s["spheres"] if s["spheres"] is not None else np.zeros((0, 4))
        planes = np.array(s["planes"], float) if s["planes"] is not None else np.zeros((0, 4))
        if len(planes):
            norm = np.linalg.norm(planes[:, :3], axis=1)
            planes = planes / norm[:, None]  # n . x >= d with a unit normal
        mp[K.PBD_NSPH] = len(spheres)
        mp[K.PBD_NPLANE] = len(planes)
        mp[K.PBD_LO:K.PBD_LO + 3] = box["lo"]
        mp[K.PBD_HI:K.PBD_HI + 3] = box["hi"]
        # XPBD: alpha~ = alpha / dt^2 per slot class
        alpha = np.where(np.arange(K.PBD_SLOTS) < T.BEND_SLOT0, s["compliance"], s["bend_compliance"])
        mp[K.PBD_ATILDE:K.PBD_ATILDE + K.PBD_SLOTS] = alpha / (self.dt * self.dt)
        self.mp = self.be.asarray(mp, self.dtype)
        self.spheres_host, self.planes_host = np.asarray(spheres, float), planes
        self.spheres = self.be.asarray(np.concatenate([spheres, np.zeros((1, 4))])[:max(len(spheres), 1)], self.dtype)
        self.planes = self.be.asarray(np.concatenate([planes, np.zeros((1, 4))])[:max(len(planes), 1)], self.dtype)
        self.bc = self.be.asarray([0 if b == "reflect" else 2 for b in box["boundary"]], np.int64)

        # the shared grid: contacts, and under MPI the ghost layers (one halo wide)
        self.grid = UniformGrid(self.be, self.kernel_set, box["lo"], box["hi"], self.halo, [False] * 3,
                                dtype=self.dtype, capacity=max(n, 1), max_per_cell=32)
        self._keys_cap = 0
        self._bad = self.be.zeros(2, np.int64)
        self.integrator = f"pbd jacobi x{self.iterations}"

    # -- the step ------------------------------------------------------------------------------------
    _CONTACT = {"pair_init": "pbd_contact_init", "pair_term": "pbd_contact_term"}

    def _id_table(self, n):
        """(keys, vals): the ids of rows 0..n-1 and their rows, sorted by id."""
        if n > self._keys_cap:
            cap = max(n, 2 * self._keys_cap)
            self._keys = self.be.empty(cap, np.int32)
            self._vals = self.be.empty(cap, np.int32)
            self.sorter = RadixSorter(self.be, self.ks, cap)
            self._keys_cap = cap
        self.ks.launch("k_pbd_id_keys", n, self.state["id"], self._keys, self._vals)
        return self.sorter.sort(self._keys, self._vals, n, self.nbits)

    def _resolve(self, n, n_owned):
        """Each slot's partner row (``pbd_rows``) and the bond counts; a missing or over-long bond
        of an owned particle stops the run on every rank (collective)."""
        st = self.state
        keys, vals = self._id_table(n)
        self._bad = self.be.zeros(2, np.int64)
        self.ks.launch("k_pbd_resolve", n, st["pbd_bond"], keys, vals, n, n_owned, st["pos"], self.mp,
                       st["pbd_rows"], st["pbd_nb"], self._bad)
        bad = self.be.to_host(self._bad)
        kind = int(self.ctx.allreduce(int(bad[0]), "max"))
        if kind:
            pid = int(self.be.to_host(st["id"])[int(bad[1])]) if bad[0] else -1
            pid = int(self.ctx.allreduce(pid, "max"))
            what = ("has a bond longer than the halo width" if kind == K.PBD_BAD_LONG
                    else "has a bond partner beyond the halo")
            raise SimulationError(f"step {self.step_count}: particle id {pid} {what} ({self.halo:g}): raise "
                                  "[pbd] halo, or lower dt / stiffen the bonds")

    def _step_once(self):
        st = self.state
        with self.ctx.pair_pass(()):
            n, n_owned = st.n, self.ctx.n_owned
            ks = self.ks
            with self.timer.phase("predict"):
                ks.launch("k_pbd_predict", n, st["pos"], st["vel"], st["inv_mass"], self.mp, st["pbd_p"])
                self._resolve(n, n_owned)
                ks.launch("k_pbd_zero_lambda", n, st["pbd_lam"])
                if not self.contacts:
                    ks.launch("k_pbd_zero3", n, st["pbd_dc"])
            for it in range(self.iterations):
                if it:
                    # the ghosts' copies lack their far partners' pull: their owners' values
                    self.ctx.refresh(("pbd_p",))
                if self.contacts:
                    arrays = {"pbd_p": st["pbd_p"], "inv_mass": st["inv_mass"], "radius": st["radius"],
                              "id": st["id"]}
                    pks, gp, table, order, data = self.pair_view(arrays, self._CONTACT, reuse=False,
                                                                 timer=self.timer, again=it > 0)
                    with self.timer.phase("contacts"):
                        pks.launch("k_pbd_contacts", n, gp, self.grid.gi, table, order,
                                   data + (st["pbd_bond"], order), self.mp, st["pbd_dc"])
                with self.timer.phase("bonds"):
                    ks.launch("k_pbd_bonds", n, st["pbd_p"], st["inv_mass"], st["pbd_rows"], st["pbd_rest"],
                              st["pbd_lam"], st["pbd_nb"], self.mp, st["pbd_dc"], st["pbd_dp"])
                    ks.launch("k_pbd_apply", n, st["pbd_p"], st["pbd_dp"], st["pos"], st["inv_mass"], st["radius"],
                              self.mp,
                              self.bc, self.planes, self.spheres)
            with self.timer.phase("integrate"):
                ks.launch("k_pbd_finish", n_owned, st["pos"], st["vel"], st["pbd_p"], self.mp)

    # -- diagnostics ---------------------------------------------------------------------------------
    def kinetic_energy(self):
        """sum of m |v|^2 / 2 over this process's free particles (pinned ones have no finite mass
        and no velocity)."""
        h = self.state.to_host(("vel", "inv_mass"))
        free = h["inv_mass"] > 0
        v = h["vel"][free].astype(np.float64)
        return float(0.5 * np.sum(np.einsum("ij,ij->i", v, v) / h["inv_mass"][free]))

    def strain(self):
        """Relative elongation of every bond of this process's particles (host, float64; each
        bond once). Needs both ends here: serially, or on the gathered state."""
        return T.bond_strain(self.state.to_host(("pos", "id", "pbd_bond", "pbd_rest")))

    def sphere_clearance(self):
        """min over particles and spheres of |x - c| - (R + r) (inf without spheres): negative
        means a particle is inside a sphere."""
        if not len(self.spheres_host):
            return math.inf
        h = self.state.to_host(("pos", "radius"))
        d = np.linalg.norm(h["pos"][:, None, :] - self.spheres_host[None, :, :3], axis=2)
        return float(np.min(d - self.spheres_host[None, :, 3] - h["radius"][:, None])) if len(d) else math.inf

    def observables(self):
        obs = {"kinetic_energy": self.kinetic_energy(), "particle_count": float(self.state.n)}
        e = self.strain()
        if len(e):
            obs.update(strain_max=float(np.max(np.abs(e))), strain_mean=float(np.mean(e)))
        if len(self.spheres_host):
            obs["sphere_clearance"] = self.sphere_clearance()
        return obs

    def frame_extra(self, h):
        # the renderer draws each particle at its collision radius; pinned ones in red
        color = np.tile([0.85, 0.85, 0.9], (len(h["id"]), 1))
        color[h["inv_mass"] == 0] = [0.9, 0.15, 0.1]
        return {"size": h["radius"], "color": color}
