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
    "force": (3, "real"),     # force, mass*length/time^2
    "radius": (1, "real"),    # length
    "inv_mass": (1, "real"),  # 1/mass
    "id": (1, np.int64),      # unique, never reused
}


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
        for name in self.names:
            shape, dt = self._shape_dtype(name, capacity)
            new = self.be.zeros(shape, dt)
            old = self.arrays.get(name)
            if old is not None and self.n:
                self.be.copy_into(new, old, self.n)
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
