"""Backends: where arrays live and which compiler builds the kernels.

>>> be = get_backend("cpu")
>>> ks = be.kernel_set("float64", {"cell_hash": "linear_hash"})
"""
import numba
import numpy as np

from .compiler import KernelSet
from .targets import CPUTarget, CUDATarget

BACKENDS = ("cpu", "cuda")
REALS = {"float32": numba.float32, "float64": numba.float64}


class Backend:
    """Array allocation and transfers for one target.

    CPU arrays are NumPy arrays; CUDA arrays are numba device arrays (real GPU or simulator).
    """

    def __init__(self, name):
        if name not in BACKENDS:
            raise ValueError(f"unknown backend {name!r}; choose one of {', '.join(BACKENDS)}")
        self.name = name
        self.target = CPUTarget() if name == "cpu" else CUDATarget()
        self._sets = {}

    @property
    def simulator(self):
        return getattr(self.target, "simulator", False)

    def kernel_set(self, precision, bindings=None):
        """The compiled algorithm set for ``precision`` and these name bindings (cached)."""
        key = (precision, tuple(sorted((bindings or {}).items())))
        ks = self._sets.get(key)
        if ks is None:
            ks = KernelSet(self.target, REALS[precision], bindings)
            self._sets[key] = ks
        return ks

    # -- arrays --------------------------------------------------------------------------
    def empty(self, shape, dtype):
        if self.name == "cpu":
            return np.empty(shape, dtype)
        return self.target.cuda.device_array(shape, dtype)

    def zeros(self, shape, dtype):
        if self.name == "cpu":
            return np.zeros(shape, dtype)
        return self.target.cuda.to_device(np.zeros(shape, dtype))

    def asarray(self, a, dtype=None):
        """Copy a host array to this backend (always a copy)."""
        a = np.ascontiguousarray(a, dtype=dtype)
        if self.name == "cpu":
            return a.copy()
        return self.target.cuda.to_device(a)

    def to_host(self, a):
        if self.name == "cpu":
            return np.asarray(a)
        return a.copy_to_host()

    def copy_into(self, dst, src, n=None):
        """dst[..., :n] = src[..., :n] on the device (n=None: whole arrays)."""
        if self.name == "cpu":
            if n is None:
                dst[...] = src
            else:
                dst[..., :n] = src[..., :n]
            return
        if n is None:
            dst.copy_to_device(src)
        else:
            dst[..., :n].copy_to_device(src[..., :n])

    def synchronize(self):
        if self.name == "cuda":
            self.target.cuda.synchronize()


_BACKENDS = {}


def get_backend(name="cpu"):
    """The process-wide :class:`Backend` called ``name`` ('cpu' or 'cuda')."""
    be = _BACKENDS.get(name)
    if be is None:
        be = Backend(name)
        _BACKENDS[name] = be
    return be
