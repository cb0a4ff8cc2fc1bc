"""Migration: particles whose position left the slab move to the owning rank with every travelling
attribute (:attr:`~particlesim.state.ParticleState.travelling_names`: persistent and ghost; a
model's scratch attributes stay behind and are undefined for the arrivals).

Each owned particle's route (signed hop count to its owner, the shorter way round a periodic
ring) is computed on the device; one ``Allreduce(MAX)`` of the longest route tells every rank
how many neighbour-exchange rounds this step needs (zero: nothing moves, no messages). In each
round a rank sends its right-bound particles right and its left-bound particles left
(``Sendrecv``, counts first); arrivals that are not its own travel on next round. The sender
deletes what it sent, the receiver keeps what is its own, and the owned particles are put back
in id order (the serial order: within a grid cell, neighbours are summed in the same order as
in the serial run). Nothing is lost or duplicated; the tests check it after every step.
"""
import numpy as np

from .halo import Packer, _select, sendrecv_message


class Migrator:
    def __init__(self, comm, decomp, state, traffic=None):
        self.comm, self.dec, self.state = comm, decomp, state
        self.traffic = traffic
        self.packer = Packer(state, state.travelling_names)
        self.ks = self.packer.ks
        self.be = state.be
        self._cap = 0
        self.cells = self.owners = self.route = self.flags = None
        self.rounds = 0
        self.moved = 0

    # -- scratch -------------------------------------------------------------------------------
    def _scratch(self, n):
        """Per-particle scratch for at least n particles, keeping what it holds."""
        if self._cap >= n and self.cells is not None:
            return
        cap = max(2 * n, 64)
        be = self.be
        new = {k: be.empty(cap, dt) for k, dt in (("cells", np.int64), ("owners", np.int64),
                                                   ("route", np.int64), ("flags", np.int32))}
        for k, a in new.items():
            old = getattr(self, k, None)
            if old is not None and self._cap:
                be.copy_into(a, old, self._cap)
            setattr(self, k, a)
        self._cap = cap

    def _lattice(self):
        """(ga, g, cell_owner) for the kernels: the serial grid's origin and inverse cell width."""
        return self.ga, self.dec.g, self.cell_owner_dev

    def set_lattice(self, ga, cell_owner):
        self.ga = ga
        self.cell_owner_dev = cell_owner

    def classify(self, lo, hi):
        """cells/owners for particles lo..hi-1 of the state."""
        n = hi - lo
        if n <= 0:
            return
        self._scratch(hi)
        ga, g, co = self._lattice()
        self.ks.launch("k_mpi_cells", n, self.state["pos"], lo, self.dec.axis, ga, g, co,
                       self.cells, self.owners)

    def _route(self, lo, hi):
        n = hi - lo
        if n <= 0:
            return 0
        d = self.dec
        self.ks.launch("k_mpi_route", n, self.owners, lo, d.rank, d.size, 1 if d.ring else 0, self.route)
        tile = max(64, -(-n // 256))
        nt = -(-n // tile)
        out = self.be.zeros(nt, np.int64)
        self.ks.launch("k_mpi_tile_max_abs", nt, self.route, lo, n, tile, out)
        return int(self.be.to_host(out).max())

    def _select_sign(self, lo, hi, sign):
        n = hi - lo
        if n <= 0:
            return self.be.zeros(1, np.int64), 0
        self.ks.launch("k_mpi_flag_sign", n, self.route, lo, sign, self.flags)
        idx, m = _select(self.be, self.ks, self.flags, n)
        if m and lo:
            h = self.be.to_host(idx)[:m] + lo
            idx = self.be.asarray(h, np.int64)
        return idx, m

    # -- the step ------------------------------------------------------------------------------
    def migrate(self, max_hops=None):
        """Move every owned particle to its owner. Collective. Returns the number of rounds."""
        from mpi4py import MPI
        st = self.state
        n0 = st.n
        self._scratch(n0)
        self.classify(0, n0)
        local = self._route(0, n0)
        hops = self.comm.allreduce(local, op=MPI.MAX)
        self.rounds = hops
        self.moved = 0
        if hops == 0:
            return 0
        if max_hops is not None and hops > max_hops:
            raise RuntimeError(f"migration needs {hops} hops (> {max_hops})")
        lo, hi = 0, n0           # the particles routed this round
        total = n0
        for rnd in range(hops):
            sends = {}
            for side in (+1, -1):
                sends[side] = self._select_sign(lo, hi, side) if self.dec.neighbour(side) is not None \
                    else (None, 0)
                if sends[side][1] and self.dec.neighbour(side) is None:
                    raise RuntimeError("a particle is routed past a wall")  # cannot happen: owners clamp
            got = 0
            for phase, side in enumerate((+1, -1)):
                idx, m = sends[side]
                self.moved += m
                buf = self.packer.pack(idx, m) if m else np.empty(0, np.uint8)
                rbuf, mr = sendrecv_message(self.comm, self.packer, buf, m, self.dec.neighbour(side),
                                            self.dec.neighbour(-side), 300 + 10 * rnd + 2 * phase,
                                            self.traffic, "migrate")
                if total + mr > st.capacity:
                    st.n = total
                    st.grow(max(2 * st.capacity, total + mr))
                self.packer.unpack(rbuf, mr, total)
                total += mr
                got += mr
            st.n = total
            self._scratch(total)
            lo, hi = total - got, total
            self.classify(lo, hi)
            self._route(lo, hi)
        self._finish(n0, total)
        return hops

    def _finish(self, n0, total):
        """Keep the particles routed 0 (stayers and arrivals that are ours), in id order."""
        st, be, ks = self.state, self.be, self.ks
        ks.launch("k_mpi_flag_sign", total, self.route, 0, 0, self.flags)
        idx, kept = _select(be, ks, self.flags, total)
        if kept == total and total == n0:
            return
        h = be.to_host(idx)[:kept]
        a = h[h < n0]                       # stayers: already in id order
        b = h[h >= n0]                      # arrivals
        if len(b):
            ids = be.to_host(st["id"])
            bid = ids[b]
            ob = np.argsort(bid, kind="stable")
            b, bid = b[ob], bid[ob]
            # where each arrival goes among the stayers: by id in the (sorted) original owned block
            at = np.searchsorted(ids[:n0], bid)
            pos = np.searchsorted(a, at)
            perm = np.insert(a, pos, b)
        else:
            perm = a
        self._gather(perm, kept)

    def _gather(self, perm_host, kept):
        """Keep the particles ``perm_host[:kept]`` (host int64 indices), in that order."""
        self.state.permute(perm_host, kept)
