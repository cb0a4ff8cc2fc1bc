"""Brute-force n-body gravity: every body attracts every other (Plummer-softened), in N-body
units (G = 1).

``[scene] model = "nbody"``, section ``[nbody]`` (:mod:`.schema`). There is no grid: each
force pass is the all-pairs sum of :mod:`.kernels`. Integrators: kick-drift-kick leapfrog
(one force pass per step) and Yoshida's fourth-order composition of three leapfrog steps
(three passes). Under MPI the slab decomposition assigns bodies to ranks by position as for
any model; the force pass is the ring (systolic) algorithm: each rank's owned bodies travel
around the ranks in j-blocks (non-blocking send and receive posted before the block's pass
and waited on after it), so every rank sees every body while holding O(N/P) of them.
"""
import math

import numpy as np

from ...engine import Engine
from ...model_registry import register_model
from ...state import ParticleState, register_attribute
from . import kernels as K
from .initial import initial_bodies
from .schema import SECTION, check_nbody

register_attribute("nbody_mass", 1, "real", "persistent")    # mass (N-body units)
register_attribute("nbody_acc", 3, "real", "persistent")     # acceleration at the current positions

#: Yoshida (1990) fourth-order weights: leapfrog steps w1 dt, w0 dt, w1 dt
_CBRT2 = 2.0 ** (1.0 / 3.0)
YOSHIDA_W1 = 1.0 / (2.0 - _CBRT2)
YOSHIDA_W0 = -_CBRT2 / (2.0 - _CBRT2)


@register_model("nbody")
class NBodyModel(Engine):
    """Self-gravitating bodies, all pairs, in open space.

    State: ``pos``, ``vel`` (3, n), ``nbody_mass``, ``inv_mass`` (n,), ``nbody_acc`` (3, n), ``id``.
    Energy: kinetic + the pair potential ``-sum_{i<j} m_i m_j / sqrt(r^2 + eps^2)``, the latter
    by the same kernels as the force (:meth:`interaction_energy`).
    """

    sections = {"nbody": SECTION}
    conserves_energy = True

    @classmethod
    def check_scene(cls, sc):
        check_nbody(sc)

    # -- setup ---------------------------------------------------------------------------------
    def setup(self, substeps):
        sc = self.scene
        nb = sc["nbody"]
        self.dt = sc["scene"]["dt"]
        self.substeps = 1
        self.integrator = nb["integrator"]
        self.eps2 = float(nb["softening"]) ** 2
        self.accumulate = nb["accumulate"]
        self.work_dtype = np.dtype(np.float64) if self.accumulate == "float64" else self.dtype
        self.model_bindings = {"nbody_acc": "nbody_acc_f64"} if self.accumulate == "float64" else {}
        self.ks = self.kernel_set({})
        pos, vel, mass, ids = initial_bodies(sc)
        n = len(pos)
        self.state = ParticleState(self.be, self.dtype, n, ("pos", "vel", "nbody_mass", "inv_mass",
                                                            "nbody_acc", "id"))
        self.state.set(n, pos=pos, vel=vel, nbody_mass=mass, inv_mass=1.0 / mass,
                       nbody_acc=np.zeros_like(pos), id=ids)
        self._work = {}
        self._src = None
        self.grid = None
        self.compute_forces()

    # -- the field pass ------------------------------------------------------------------------
    def _work_array(self, key):
        """A zeroed (4, capacity) accumulator in the accumulation type (key: which one)."""
        cap = max(self.state.capacity, 1)
        w = self._work.get(key)
        if w is None or w.shape[1] < cap:
            w = self.be.zeros((4, cap), self.work_dtype)
            self._work[key] = w
        self.ks.launch("k_nbody_zero", self.state.n, w)
        return w

    def _block(self, pos, n_i, src, n_j, self_off, work):
        """work[:, :n_i] += the field at ``pos`` from one packed j-block ``src`` ((4, >= n_j):
        x, y, z, mass), by the tile kernel (cache blocks on the CPU, shared-memory tiles on CUDA)."""
        if n_i == 0 or n_j == 0:
            return
        self.ks.launch_tiles("k_nbody_field", n_i, src, n_j, pos, self_off, self.eps2, work)

    def _packed(self):
        """The state's bodies as a packed (4, capacity) j-source (x, y, z, mass)."""
        st = self.state
        cap = max(st.capacity, 1)
        src = self._src
        if src is None or src.shape[1] < cap:
            src = self._src = self.be.zeros((4, cap), self.dtype)
        self.ks.launch("k_nbody_pack", st.n, st["pos"], st["nbody_mass"], src)
        return src

    def field(self, key="force", ring=True):
        """The (4, capacity) field of this process's bodies: acceleration (rows 0-2, length/time^2)
        and potential (row 3, energy per mass), from every body of the run: under MPI (``ring``)
        collectively, by the ring algorithm; otherwise from the bodies this state holds."""
        st = self.state
        n = st.n
        work = self._work_array(key)
        with self.timer.phase("gravity"):
            if ring and self.ctx.parallel and self.ctx.size > 1:
                self._ring(work)
            else:
                self._block(st["pos"], n, self._packed(), n, 0, work)
        return work

    def _ring(self, work):
        """The systolic pass: P stages; at stage s this rank holds the bodies of rank
        (rank - s) mod P, posts the hand-on of that block to rank + 1 and the receipt of the
        next from rank - 1, computes the block's field, then waits. Collective."""
        from mpi4py import MPI
        comm, P, r = self.ctx.comm, self.ctx.size, self.ctx.rank
        st, be = self.state, self.be
        n = st.n
        counts = comm.allgather(n)
        cur = np.empty((4, n), self.dtype)
        cur[:3] = be.to_host(st["pos"])[:, :n]
        cur[3] = be.to_host(st["nbody_mass"])[:n]
        for s in range(P):
            reqs = []
            nxt = None
            if s < P - 1:
                nxt = np.empty((4, counts[(r - s - 1) % P]), self.dtype)
                reqs = [comm.Irecv(nxt, source=(r - 1) % P, tag=77 + s),
                        comm.Isend(cur, dest=(r + 1) % P, tag=77 + s)]
            m = cur.shape[1]
            if m:
                blk = cur if be.name == "cpu" else be.asarray(cur)
                self._block(st["pos"], n, blk, m, 0 if s == 0 else K.NBODY_NO_SELF, work)
            MPI.Request.Waitall(reqs)
            cur = nxt

    def compute_forces(self):
        """nbody_acc = the acceleration at the current positions (the bodies that left their
        slab migrate first under MPI)."""
        self.ctx.migrate()
        work = self.field("force")
        st = self.state
        self.ks.launch("k_nbody_store", st.n, work, st["nbody_acc"])

    # -- the step ------------------------------------------------------------------------------
    def _kick(self, h):
        st = self.state
        self.ks.launch("k_nbody_kick", st.n, st["vel"], st["nbody_acc"], h)

    def _leapfrog(self, h):
        """Kick-drift-kick over h (time); the acceleration at the start is the one stored."""
        st = self.state
        self._kick(0.5 * h)
        self.ks.launch("k_nbody_drift", st.n, st["pos"], st["vel"], h)
        self.compute_forces()
        self._kick(0.5 * h)

    def _step_once(self):
        if self.integrator == "leapfrog":
            self._leapfrog(self.dt)
        else:
            for w in (YOSHIDA_W1, YOSHIDA_W0, YOSHIDA_W1):
                self._leapfrog(w * self.dt)

    # -- observables ---------------------------------------------------------------------------
    def _potential(self, work):
        st = self.state
        tile, nt = self._tiles()
        out = self.be.zeros(nt, self.work_dtype)
        self.ks.launch("k_nbody_tile_potential", nt, work, st["nbody_mass"], st.n, tile, out)
        return float(np.sum(self.be.to_host(out), dtype=np.float64)) if st.n else 0.0

    def interaction_energy(self):
        """The pair potential energy of the whole system, sum_{i<j} -m_i m_j / sqrt(r^2 + eps^2)
        (collective under MPI: the ring pass, then a sum over the ranks)."""
        return self.ctx.allreduce(self._potential(self.field("energy")))

    def potential_energy(self):
        """The pair potential energy of the bodies this state holds, among themselves (no
        collective: what observables use on the gathered state)."""
        return self._potential(self.field("energy", ring=False))

    def observables(self):
        k = self.kinetic_energy()
        w = self.potential_energy()
        p = self.momentum()
        return {"kinetic_energy": k, "potential_energy": w, "total_energy": k + w,
                "virial_ratio": 2.0 * k / abs(w) if w else 0.0, "momentum_x": float(p[0]),
                "momentum_y": float(p[1]), "momentum_z": float(p[2]), "particle_count": float(self.state.n)}

    def _energy_blown(self, ref, e, limit):
        """The total energy, negative for a bound system, has moved from its value at the first
        check's reference by more than ``energy_growth_limit - 1`` times its magnitude, or is not
        finite (a close encounter under-resolved by dt and the softening)."""
        if not getattr(self, "_energy_first", None):
            self._energy_first = ref
        step0, e0 = self._energy_first
        if math.isfinite(e) and abs(e - e0) <= (limit - 1.0) * abs(e0):
            return None
        return f"total energy went from {e0:.6g} at step {step0} to {e:.6g} at step {self.step_count}"

    def _instability_hint(self):
        return ("dt is too large for the closest encounters; reduce [scene] dt or raise "
                "[nbody] softening (each step should move a body less than about eps / 2)")
