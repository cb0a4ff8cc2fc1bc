"""Particle state: structure of arrays with a capacity and a live count.

Each attribute is one array on the backend: vectors are ``(3, capacity)`` (one
contiguous row per component, so a warp or a SIMD lane reads consecutive particles),
scalars ``(capacity,)``. Particles ``0 .. n-1`` are live; births append, deaths compact,
migration removes and appends - all as array operations, never Python lists.
A scene allocates only the attributes its models use.
"""
import numpy as np

#: name -> (components, 'real' or a numpy integer dtype), with units in the docs
ATTRIBUTES = {
    "pos": (3, "real"),       # position, length
    "vel": (3, "real"),       # velocity, length/time
    "vel_pred": (3, "real"),  # velocity predicted at the force evaluation (velocity Verlet)
    "force": (3, "real"),     # force, mass*length/time^2
    "radius": (1, "real"),    # length
    "inv_mass": (1, "real"),  # 1/mass
    "id": (1, np.int64),      # unique, never reused
}


def register_attribute(name, components, kind="real"):
    """Declare a per-particle attribute a model can allocate (``kind``: 'real' or a NumPy int dtype)."""
    prev = ATTRIBUTES.get(name)
    if prev is not None and prev != (components, kind):
        raise ValueError(f"attribute {name!r} already registered as {prev}")
    ATTRIBUTES[name] = (components, kind)


class ParticleState:
    """Live particles on one backend.

    Parameters
    ----------
    backend : Backend
    dtype : numpy float type of real attributes (float32 or float64)
    capacity : int
    attributes : iterable of names from :data:`ATTRIBUTES`
    """

    def __init__(self, backend, dtype, capacity, attributes=("pos", "vel", "force", "radius", "inv_mass", "id")):
        self.be = backend
        self.dtype = np.dtype(dtype)
        self.names = tuple(attributes)
        for a in self.names:
            if a not in ATTRIBUTES:
                raise KeyError(f"unknown particle attribute {a!r}")
        self.capacity = 0
        self.n = 0
        self.arrays = {}
        self._spare = {}
        self._src = None
        self.grow(capacity)

    def _shape_dtype(self, name, capacity):
        comps, kind = ATTRIBUTES[name]
        dt = self.dtype if kind == "real" else np.dtype(kind)
        return ((comps, capacity) if comps > 1 else (capacity,)), dt

    def grow(self, capacity):
        """Make room for ``capacity`` particles, keeping the live ones (device-to-device copy)."""
        capacity = int(capacity)
        if capacity <= self.capacity:
            return
        self._spare = {}       # compaction's spare arrays have the old capacity
        for name in self.names:
            shape, dt = self._shape_dtype(name, capacity)
            new = self.be.zeros(shape, dt)
            old = self.arrays.get(name)
            if old is not None and self.n:
                self._put(old, new, 0, self.n)
            self.arrays[name] = new
        self.capacity = capacity

    def __getitem__(self, name):
        return self.arrays[name]

    def set(self, n, **host_arrays):
        """Replace the live particles with host data: ``pos=(n, 3)``, ``radius=(n,)`` ..."""
        n = int(n)
        self.grow(max(n, 1))
        self.n = n
        for name, a in host_arrays.items():
            shape, dt = self._shape_dtype(name, self.capacity)
            full = np.zeros(shape, dt)
            a = np.asarray(a)
            if len(shape) == 2:
                full[:, :n] = a.T
            else:
                full[:n] = a
            self.arrays[name] = self.be.asarray(full)

    def _kernels(self):
        if getattr(self, "_ks", None) is None:
            self._ks = self.be.kernel_set(self.dtype.name)
        return self._ks

    def _put(self, src, dst, offset, m):
        """dst[..., offset:offset+m] = src[..., :m] on the device."""
        self._kernels().launch("k_put_vec" if src.ndim == 2 else "k_put_scalar", m, src, dst, offset)

    def compact(self, flags):
        """Keep the live particles whose ``flags[k] != 0``, in order (stable); returns the new count.

        ``flags``: backend int array of at least ``n`` entries. Deaths, migration (flag the
        particles that stay) and anything else that removes particles go through here.
        The gathers write into spare arrays kept from the previous compaction (births and
        deaths happen every step in emitter scenes): after a compaction, hold no
        references to the state's old arrays - read them from the state again.
        """
        n = self.n
        if n == 0:
            return 0
        ks = self._kernels()
        tile = max(64, -(-n // 256))
        nt = -(-n // tile)
        offsets = self.be.zeros(nt + 1, np.int64)
        ks.launch("k_tile_count_flags", nt, flags, n, tile, offsets)
        ks.launch("k_scan_exclusive", 1, offsets, nt)
        kept = int(self.be.to_host(offsets[nt:nt + 1])[0])
        if kept == n:
            return n
        if self._src is None or self._src.shape[0] < self.capacity:
            self._src = self.be.empty(self.capacity, np.int64)
        ks.launch("k_tile_compact_index", nt, flags, n, tile, offsets, self._src)
        for name in self.names:
            a = self.arrays[name]
            dst = self._spare.get(name)
            if dst is None or dst.shape != a.shape or dst.dtype != a.dtype:
                dst = self.be.empty(a.shape, a.dtype)
            ks.launch("k_gather_vec" if a.ndim == 2 else "k_gather_scalar", kept, self._src, a, dst)
            self._spare[name] = a
            self.arrays[name] = dst
        self.n = kept
        return kept

    def append(self, **host_arrays):
        """Append particles given as host arrays (``pos=(m, 3)``, ``id=(m,)`` ...); grows capacity
        by doubling. Attributes not given are zero for the new particles."""
        m = len(next(iter(host_arrays.values())))
        if m == 0:
            return self.n
        n0 = self.n
        if n0 + m > self.capacity:
            self.grow(max(2 * self.capacity, n0 + m))
        for name in self.names:
            a = self.arrays[name]
            shape, dt = self._shape_dtype(name, m)
            block = np.zeros(shape, dt)
            if name in host_arrays:
                v = np.asarray(host_arrays[name])
                block[...] = v.T if len(shape) == 2 else v
            self._put(self.be.asarray(block), a, n0, m)
        self.n = n0 + m
        return self.n

    def to_host(self, names=None):
        """dict name -> NumPy copy of the live particles; vectors as ``(n, 3)``."""
        out = {}
        for name in names or self.names:
            a = self.be.to_host(self.arrays[name])
            out[name] = a[:, :self.n].T.copy() if a.ndim == 2 else a[:self.n].copy()
        return out

    def nbytes_per_particle(self):
        return sum(np.prod(self._shape_dtype(n, 1)[0]) * self._shape_dtype(n, 1)[1].itemsize
                   for n in self.names)
