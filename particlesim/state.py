"""Particle state: structure of arrays with a capacity and a live count.

Each attribute is one array on the backend: vectors are ``(k, capacity)`` (one contiguous
row per component, so a warp or a SIMD lane reads consecutive particles; k = 3 for
positions and velocities, any k >= 2 for a registered attribute), scalars ``(capacity,)``.
Particles ``0 .. n-1`` are live; births append, deaths compact, migration removes and
appends - all as array operations, never Python lists. A scene allocates only the
attributes its models use.

Every attribute has a *role* that says where it goes besides this state:

``"persistent"``
    part of the particle: checkpointed, migrated between MPI ranks, sent with ghosts.
``"ghost"``
    migrated and sent with ghosts, but not checkpointed: a quantity recomputed within each
    step that a neighbour's force evaluation still reads (the predicted velocity).
``"scratch"``
    capacity-sized work space of one model: never migrated, sent or checkpointed, and not
    moved by :meth:`ParticleState.permute` / :meth:`ParticleState.compact` (its contents are
    undefined after either; growth keeps the live part).
"""
import numpy as np

from .scan import prefix_sum, tile_layout

ROLES = ("persistent", "ghost", "scratch")

#: name -> (components, 'real' or a numpy integer dtype, role), with units in the comments
ATTRIBUTES = {
    "pos": (3, "real", "persistent"),       # position, length
    "vel": (3, "real", "persistent"),       # velocity, length/time
    "vel_pred": (3, "real", "persistent"),  # velocity predicted at the force evaluation (velocity Verlet;
    # checkpointed with the rest, so a checkpoint holds every attribute the state shows)
    "force": (3, "real", "persistent"),     # force, mass*length/time^2
    "radius": (1, "real", "persistent"),    # length
    "inv_mass": (1, "real", "persistent"),  # 1/mass
    "id": (1, np.int64, "persistent"),      # unique, never reused
}


def register_attribute(name, components, kind="real", role="persistent"):
    """Declare a per-particle attribute a model can allocate.

    ``components``: 1 for a scalar ``(capacity,)`` array, k > 1 for a ``(k, capacity)`` one;
    ``kind``: 'real' (the run's float type) or a NumPy integer dtype; ``role``: one of
    :data:`ROLES` (see the module docstring). Registering the same name again with the same
    declaration is a no-op (models register at import and may be imported twice); with a
    different one it is an error.
    """
    if role not in ROLES:
        raise ValueError(f"attribute {name!r}: role must be one of {ROLES}, not {role!r}")
    prev = ATTRIBUTES.get(name)
    if prev is not None and prev != (components, kind, role):
        raise ValueError(f"attribute {name!r} already registered as {prev}")
    ATTRIBUTES[name] = (components, kind, role)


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
        self._n = 0            # the live count on the host; None while only the device knows it
        self._bound = 0        # an upper bound of the live count, always known on the host
        self._count = backend.zeros(1, np.int64)   # the live count on the device
        self._count_stale = False                  # the host set n since the device last saw it
        self.arrays = {}
        self._spare = {}
        self._src = None
        self._offsets = None   # compaction's per-tile offsets (grown with the capacity)
        self.grow(capacity)

    def _shape_dtype(self, name, capacity):
        comps, kind, _ = ATTRIBUTES[name]
        dt = self.dtype if kind == "real" else np.dtype(kind)
        return ((comps, capacity) if comps > 1 else (capacity,)), dt

    # -- the live count -------------------------------------------------------------------
    # The count lives on the host and on the device. A step that changes it on the device
    # (births placed at the device count, compaction of deaths: :meth:`compact_deferred`,
    # :meth:`add_deferred`) leaves the host only an upper bound, and kernels launched over the
    # bound skip the slots past the device count. Reading ``n`` then copies the count back once;
    # a GPU step that never reads it never waits for the host (issue 18). On the CPU the two are
    # the same memory, so the host count is always exact.
    @property
    def n(self):
        """The number of live particles (int); reading it after a deferred change costs one
        device-to-host copy."""
        if self._n is None:
            self._n = self._bound = int(self.be.to_host(self._count)[0])
        return self._n

    @n.setter
    def n(self, value):
        self._n = self._bound = int(value)
        self._count_stale = True

    @property
    def n_bound(self):
        """An upper bound of :attr:`n` known without a copy (``n`` itself when exact)."""
        return self._n if self._n is not None else self._bound

    @property
    def n_known(self):
        """Whether :attr:`n` is known on the host without a copy."""
        return self._n is not None

    def learn(self, n):
        """The host learned the live count ``n`` from a copy of the device count it made (the
        device holds it already: no launch follows)."""
        self._n = self._bound = int(n)

    def count(self):
        """The live count on the device: an int64 array of one entry (kernels read ``[0]``)."""
        if self._count_stale:
            self._kernels().launch("k_set_count", 1, self._count, self._n)
            self._count_stale = False
        return self._count

    def add_deferred(self, m):
        """The live count grows by ``m`` on the device (births written at the device count);
        the host keeps the count if it knew it, else the bound grows by ``m``."""
        m = int(m)
        if m == 0:
            return
        self._kernels().launch("k_add_count", 1, self.count(), m)
        if self._n is not None:
            self._n += m
        self._bound += m

    def reserve(self, m):
        """Make room for ``m`` more particles than live now, reading the exact count only when
        the bound alone would need more than the capacity."""
        if self.n_bound + m > self.capacity and self.n + m > self.capacity:
            self.grow(max(2 * self.capacity, self.n + m))

    # -- roles ---------------------------------------------------------------------------
    def role(self, name):
        """The role of attribute ``name``: 'persistent', 'ghost' or 'scratch'."""
        return ATTRIBUTES[name][2]

    @property
    def persistent_names(self):
        """The attributes a checkpoint holds (tuple, in :attr:`names` order)."""
        return tuple(a for a in self.names if ATTRIBUTES[a][2] == "persistent")

    @property
    def travelling_names(self):
        """The attributes migration and the ghost exchange carry: persistent and ghost (tuple,
        in :attr:`names` order, which fixes the message layout)."""
        return tuple(a for a in self.names if ATTRIBUTES[a][2] != "scratch")

    @property
    def scratch_names(self):
        """The scratch attributes (tuple, in :attr:`names` order)."""
        return tuple(a for a in self.names if ATTRIBUTES[a][2] == "scratch")

    def grow(self, capacity):
        """Make room for ``capacity`` particles, keeping the live ones (device-to-device copy,
        every attribute, scratch included)."""
        capacity = int(capacity)
        if capacity <= self.capacity:
            return
        self._spare = {}       # compaction's spare arrays have the old capacity
        for name in self.names:
            shape, dt = self._shape_dtype(name, capacity)
            new = self.be.zeros(shape, dt)
            old = self.arrays.get(name)
            if old is not None and self.n_bound:
                # the bound: the slots past the live count are copied too, a copy cheaper
                # than a wait for the exact count
                self._put(old, new, 0, self.n_bound)
            self.arrays[name] = new
        self.capacity = capacity
        self._reserve_compaction()
        if self.be.name != "cpu":
            # a device allocation waits for the device: the arrays compaction gathers into are
            # made with the capacity, not at the first death inside a step (the CPU makes them
            # at the first permutation, so a scene without deaths never holds them)
            self._source_index()
            for name in self.names:
                if ATTRIBUTES[name][2] != "scratch":
                    self._spare[name] = self.be.empty(*self._shape_dtype(name, capacity))

    def _reserve_compaction(self):
        """Compaction's tile offsets and scan levels for the capacity: compaction runs every
        step, and allocates only when the capacity grows."""
        # a CPU layout has at most 256 tiles, and a smaller n may have more than the capacity
        nt = max(tile_layout(self.capacity, self.be.name)[1], 256)
        self._offsets = self.be.empty(nt + 1, np.int64)
        prefix_sum(self.be, self._kernels()).reserve(nt)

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
        """dst[..., offset:offset+m] = src[..., :m] on the device, for any row count."""
        if src.ndim == 1:
            k = "k_put_scalar"
        else:
            # the unrolled 3-row kernel for the common vectors, the row loop for any other k
            k = "k_put_vec" if src.shape[0] == 3 else "k_put_rows"
        self._kernels().launch(k, m, src, dst, offset)

    @staticmethod
    def _gather_kernel(a):
        if a.ndim == 1:
            return "k_gather_scalar"
        return "k_gather_vec" if a.shape[0] == 3 else "k_gather_rows"

    def permute(self, index, m):
        """Reorder and select the particles: afterwards slot k holds what slot ``index[k]`` held,
        for k < m, and the live count is ``m``.

        ``index``: backend int64 array, or a host NumPy integer array, of at least ``m``
        entries, each in ``[0, n)`` (repeats are allowed: a copy of a particle). Every
        attribute but the scratch ones is gathered into a spare array kept from the previous
        permutation (births, deaths and migration happen every step), so afterwards hold no
        references to the state's old arrays - read them from the state again. Scratch
        attributes are not moved: their contents are undefined afterwards.
        """
        m = int(m)
        be = self.be
        if isinstance(index, np.ndarray):
            # a host index: the CPU kernels read it in place, a device needs a copy
            index = np.ascontiguousarray(index, np.int64) if be.name == "cpu" else be.asarray(index, np.int64)
        ks = self._kernels()
        for name in self.names:
            if ATTRIBUTES[name][2] == "scratch":
                continue
            a = self.arrays[name]
            dst = self._spare.get(name)
            if dst is None or dst.shape != a.shape or dst.dtype != a.dtype:
                dst = be.empty(a.shape, a.dtype)
            if m:
                ks.launch(self._gather_kernel(a), m, index, a, dst)
            self._spare[name] = a
            self.arrays[name] = dst
        self.n = m

    def compact(self, flags):
        """Keep the live particles whose ``flags[k] != 0``, in order (stable); returns the new count.

        ``flags``: backend int array of at least ``n`` entries. Deaths, migration (flag the
        particles that stay) and anything else that removes particles go through here.
        The particles move with :meth:`permute` (so scratch attributes are undefined
        afterwards, and no references to the state's old arrays may be held). Nothing moves
        when every particle is kept.
        """
        n = self.n
        if n == 0:
            return 0
        ks = self._kernels()
        tile, nt = tile_layout(n, self.be.name)
        if self._offsets is None or self._offsets.shape[0] < nt + 1:
            self._reserve_compaction()
        offsets = self._offsets
        ks.launch("k_tile_count_flags", nt, flags, n, tile, offsets)
        prefix_sum(self.be, ks).scan_in_place(offsets, nt)   # the multi-block scan; offsets[nt] = kept
        # the one device-to-host copy of a step with deaths: the next launches are sized by it
        kept = int(self.be.to_host(offsets[nt:nt + 1])[0])
        if kept == n:
            return n
        ks.launch("k_tile_compact_index", nt, flags, n, tile, offsets, self._source_index())
        self.permute(self._src, kept)
        return kept

    def _source_index(self):
        if self._src is None or self._src.shape[0] < self.capacity:
            self._src = self.be.empty(self.capacity, np.int64)
        return self._src

    def compact_deferred(self, flags):
        """:meth:`compact` with the new count left on the device: no device-to-host copy.

        ``flags``: backend int array of at least :attr:`n_bound` entries (only the first
        ``n`` are read). Every attribute but the scratch ones is gathered over the bound
        (the slots past the kept count receive copies of slot 0, dead data), so no launch
        waits for the count. On the CPU the count is read at once (it is host memory) and
        this is :meth:`compact`. Returns nothing: read :attr:`n` for the count (a copy).
        """
        if self.be.name == "cpu" or self._n is not None and self._n == 0:
            self.compact(flags)
            return
        bound = self.n_bound
        if bound == 0:
            return
        ks = self._kernels()
        tile, nt = tile_layout(bound, self.be.name)
        if self._offsets is None or self._offsets.shape[0] < nt + 1:
            self._reserve_compaction()
        offsets, cnt = self._offsets, self.count()
        ks.launch("k_tile_count_flags_live", nt, flags, cnt, tile, offsets)
        prefix_sum(self.be, ks).scan_in_place(offsets, nt)   # offsets[nt] = kept, on the device
        src = self._source_index()
        ks.launch("k_tile_compact_index_live", nt, flags, cnt, tile, offsets, src)
        ks.launch("k_index_tail", bound, offsets, nt, src)   # slots kept .. bound - 1 read slot 0
        ks.launch("k_copy_int", 1, offsets, nt, cnt, 0)      # the device count is the kept count
        self.permute(src, bound)
        self._n, self._bound, self._count_stale = None, bound, False

    def append(self, **host_arrays):
        """Append particles given as host arrays (``pos=(m, 3)``, ``id=(m,)``, a k-component
        attribute ``(m, k)``); grows capacity by doubling. Attributes not given are zero for
        the new particles."""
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
        """dict name -> NumPy copy of the live particles; vectors as ``(n, k)``."""
        out = {}
        for name in names or self.names:
            a = self.be.to_host(self.arrays[name])
            out[name] = a[:, :self.n].T.copy() if a.ndim == 2 else a[:self.n].copy()
        return out

    def nbytes_per_particle(self):
        return sum(np.prod(self._shape_dtype(n, 1)[0]) * self._shape_dtype(n, 1)[1].itemsize
                   for n in self.names)
