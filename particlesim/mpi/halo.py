"""Packing particles into byte buffers, and the halo (ghost) exchange.

A message is one contiguous ``uint8`` buffer holding, for ``m`` particles, every travelling
attribute (``ParticleState.travelling_names``: the persistent and ghost ones, in ``names``
order) one after the other (each a C-ordered ``(k, m)`` or ``(m,)`` block, padded to 8 bytes),
so ghosts and migrants carry every attribute a model registered to travel (id, age, colour,
orientation, user attributes) and nothing is pickled: counts go first, then the buffers, with
``Sendrecv`` on NumPy memory. Scratch attributes never travel: unpacking leaves them as they
are.

The ghost exchange is the classic two-phase shift: every rank sends its top ghost cells to
the right and receives the left neighbour's, then sends its bottom cells to the left and
receives the right neighbour's. It works for any P, with P = 2 on a periodic axis (both
neighbours are the same rank) and with empty ranks. Ghosts keep their coordinates: a rank's
grid has the serial grid's periodic axes and minimum image, so a ghost from across the
periodic boundary is found exactly as the serial run finds it.
"""
import numpy as np

from ..state import ATTRIBUTES

_ALIGN = 8


def _select(be, ks, flags, n):
    """Indices (backend int64, ascending) of the nonzero flags among the first n, and their count."""
    if n <= 0:
        return be.zeros(1, np.int64), 0
    tile = max(64, -(-n // 256))
    nt = -(-n // tile)
    offsets = be.zeros(nt + 1, np.int64)
    ks.launch("k_tile_count_flags", nt, flags, n, tile, offsets)
    ks.launch("k_scan_exclusive", 1, offsets, nt)
    m = int(be.to_host(offsets[nt:nt + 1])[0])
    idx = be.empty(max(m, 1), np.int64)
    if m:
        ks.launch("k_tile_compact_index", nt, flags, n, tile, offsets, idx)
    return idx, m


class Layout:
    """Where each attribute of ``names`` (default: the state's travelling attributes) lies in a
    message of ``m`` particles."""

    def __init__(self, state, names=None):
        self.fields = []
        for name in (names or state.travelling_names):
            comps, kind, _ = ATTRIBUTES[name]
            dt = state.dtype if kind == "real" else np.dtype(kind)
            self.fields.append((name, comps, np.dtype(dt)))
        self.bytes_per_particle = sum(c * dt.itemsize for _, c, dt in self.fields)

    def nbytes(self, m):
        tot = 0
        for _, c, dt in self.fields:
            tot += -(-(c * dt.itemsize * m) // _ALIGN) * _ALIGN
        return tot

    def views(self, buf, m):
        """name -> NumPy view of ``buf`` holding that attribute's block: ``(k, m)`` or ``(m,)``."""
        out = {}
        off = 0
        for name, c, dt in self.fields:
            nb = c * dt.itemsize * m
            a = buf[off:off + nb].view(dt)
            out[name] = a.reshape(c, m) if c > 1 else a
            off += -(-nb // _ALIGN) * _ALIGN
        return out


class Packer:
    """Pack particles of a state into a message buffer and unpack messages into a state.

    ``names``: the attributes a message carries, in order (default
    ``state.travelling_names``; a ghost refresh names the few it re-sends).
    """

    def __init__(self, state, names=None):
        self.state = state
        self.be = state.be
        self.ks = state._kernels()
        self.layout = Layout(state, names)

    def pack(self, idx, m, buf=None):
        """The particles ``idx[:m]`` (backend int64 array) as one uint8 message."""
        lay, be, ks, st = self.layout, self.be, self.ks, self.state
        nb = lay.nbytes(m)
        if buf is None or len(buf) < nb:
            buf = np.empty(max(nb, _ALIGN), np.uint8)
        if m == 0:
            return buf[:0]
        views = lay.views(buf, m)
        for name, c, dt in lay.fields:
            src = st[name]
            dst = views[name]
            if be.name == "cpu":
                ks.launch("k_gather_rows" if c > 1 else "k_gather_scalar", m, idx, src, dst)
            else:
                tmp = be.empty(dst.shape, dt)
                ks.launch("k_gather_rows" if c > 1 else "k_gather_scalar", m, idx, src, tmp)
                dst[...] = be.to_host(tmp)
        return buf[:nb]

    def unpack(self, buf, m, offset):
        """Write the ``m`` particles of message ``buf`` into the state at ``offset .. offset+m-1``
        (the state must have the capacity; its live count is not changed)."""
        if m == 0:
            return
        st, be, ks = self.state, self.be, self.ks
        views = self.layout.views(buf, m)
        for name, c, dt in self.layout.fields:
            src = views[name]
            if be.name != "cpu":
                src = be.asarray(src)
            ks.launch("k_put_rows" if c > 1 else "k_put_scalar", m, src, st[name], offset)


class Traffic:
    """Bytes and particles this rank sent, per kind of message (for the scaling study)."""

    def __init__(self):
        self.reset()

    def reset(self):
        self.bytes = {"ghost": 0, "migrate": 0, "refresh": 0}
        self.particles = {"ghost": 0, "migrate": 0, "refresh": 0}
        self.messages = 0

    def add(self, kind, nbytes, m):
        self.bytes[kind] += int(nbytes)
        self.particles[kind] += int(m)
        self.messages += 1


def sendrecv_message(comm, packer, send, m_send, dest, source, tag, traffic=None, kind="ghost"):
    """Send ``m_send`` packed particles to ``dest`` and receive a message from ``source``
    (either may be None: nothing goes / comes). Counts go first. Returns (buffer, m_recv)."""
    from mpi4py import MPI
    dst = MPI.PROC_NULL if dest is None else dest
    src = MPI.PROC_NULL if source is None else source
    cnt_out = np.array([m_send if dest is not None else 0], np.int64)
    cnt_in = np.zeros(1, np.int64)
    comm.Sendrecv([cnt_out, MPI.INT64_T], dst, tag, [cnt_in, MPI.INT64_T], src, tag)
    m_recv = int(cnt_in[0])
    rbuf = np.empty(max(packer.layout.nbytes(m_recv), _ALIGN), np.uint8)
    sbuf = send if (dest is not None and m_send) else np.empty(0, np.uint8)
    comm.Sendrecv([sbuf, len(sbuf), MPI.BYTE], dst, tag + 1,
                  [rbuf, packer.layout.nbytes(m_recv), MPI.BYTE], src, tag + 1)
    if traffic is not None and dest is not None:
        traffic.add(kind, len(sbuf) + 8, int(cnt_out[0]))
    return rbuf, m_recv


class Halo:
    """The ghost exchange for one rank: ``exchange()`` appends ghosts after the owned particles,
    ``refresh(names)`` re-sends attributes of the same ghosts (two-pass models)."""

    def __init__(self, comm, decomp, state, traffic=None):
        self.comm, self.dec, self.state = comm, decomp, state
        self.traffic = traffic
        self.packer = Packer(state, state.travelling_names)
        self._plan = None
        self._flags = None

    def _flag_array(self, n):
        if self._flags is None or len(self._flags) < n:
            self._flags = self.state.be.empty(max(n, 1) * 2, np.int32)
        return self._flags

    def exchange(self, cells, n_owned):
        """Send the owned particles of the face cells as ghosts; receive the neighbours'.

        ``cells``: backend int64 array, the global slab-axis cell of each owned particle.
        Returns the number of ghosts (now at ``n_owned .. n_owned + n_ghost - 1``; the state's
        live count becomes ``n_owned + n_ghost``).
        """
        dec, st = self.dec, self.state
        ks = self.packer.ks
        plan = []
        sends = {}
        for side in (+1, -1):
            nb = dec.neighbour(side)
            if nb is None or n_owned == 0:
                sends[side] = (st.be.zeros(1, np.int64), 0)
                continue
            lo, hi = dec.ghost_send_cells(side)
            if dec.neighbour(-side) == nb:
                # P = 2 on a ring: both faces go to the same rank. Send each particle once (the
                # receiver's grid is periodic: a second copy would be counted twice).
                c0, c1 = dec.cells()
                if c1 - c0 <= 2 * dec.layers:
                    lo, hi = (c0, c1) if side > 0 else (c0, c0)
            flags = self._flag_array(n_owned)
            ks.launch("k_mpi_flag_range", n_owned, cells, lo, hi, flags)
            idx, m = _select(st.be, ks, flags, n_owned)
            sends[side] = (idx, m)
        offset = n_owned
        # phase 1: to the right, from the left; phase 2: to the left, from the right
        for phase, side in enumerate((+1, -1)):
            idx, m = sends[side]
            buf = self.packer.pack(idx, m)
            rbuf, mr = sendrecv_message(self.comm, self.packer, buf, m, dec.neighbour(side),
                                        dec.neighbour(-side), 100 + 2 * phase, self.traffic, "ghost")
            if offset + mr > st.capacity:
                st.n = offset
                st.grow(max(2 * st.capacity, offset + mr))
            self.packer.unpack(rbuf, mr, offset)
            plan.append((side, idx, m, offset, mr))
            offset += mr
        st.n = offset
        self._plan = plan
        return offset - n_owned

    def refresh(self, names):
        """Re-send attributes ``names`` of the current ghosts (same particles, same slots), e.g. the
        densities of SPH between its two passes. Collective over the communicator."""
        if self._plan is None:
            raise RuntimeError("refresh_ghosts before any halo exchange")
        packer = Packer(self.state, names)
        for phase, (side, idx, m, offset, mr) in enumerate(self._plan):
            buf = packer.pack(idx, m)
            rbuf, got = sendrecv_message(self.comm, packer, buf, m, self.dec.neighbour(side),
                                         self.dec.neighbour(-side), 200 + 2 * phase, self.traffic, "refresh")
            if got != mr:
                raise RuntimeError(f"ghost refresh: expected {mr} particles, received {got}")
            packer.unpack(rbuf, mr, offset)
