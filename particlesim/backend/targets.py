"""The two compilers behind the one algorithm set."""
import os

import numba
import numpy as np

from . import cache

from .atomics import atomic_add as _cpu_atomic_add
from .atomics import atomic_max as _cpu_atomic_max


class CPUTarget:
    """``numba.njit`` device functions, ``prange`` launchers."""

    name = "cpu"

    def primitives(self):
        return {"atomic_add": _cpu_atomic_add, "atomic_max": _cpu_atomic_max, "prange": numba.prange}

    def device(self, fn):
        # error_model="numpy": no zero-division checks in the hot loops (the kernels
        # guard their divisions themselves)
        return numba.njit(fn, error_model="numpy", nogil=True, inline="always")

    def finalize(self, ns):
        pass

    #: ``fastmath`` flags of reassociable kernels (registry.reassociable)
    REASSOC_FLAGS = frozenset({"reassoc", "nsz", "contract"})

    def make_launcher(self, name, args, ns, digest=None, reassoc=False):
        a = ", ".join(args)
        src = (f"def launch_{name}(_n_{', ' if a else ''}{a}):\n"
               f"    for i in prange(_n_):\n"
               f"        {name}(i{', ' if a else ''}{a})\n")
        # a real file named by the digest of everything the code depends on lets numba
        # cache the machine code on disk (see backend/cache.py)
        path = cache.launcher_path(digest, name, src) if digest else None
        loc = {}
        exec(compile(src, path or f"<particlesim launcher {name}>", "exec"), ns, loc)
        return numba.njit(loc[f"launch_{name}"], parallel=True, error_model="numpy", nogil=True,
                          cache=path is not None, fastmath=set(self.REASSOC_FLAGS) if reassoc else False)

    def run(self, launcher, n, args):
        launcher(n, *args)


class CUDATarget:
    """``numba.cuda.jit`` device functions and grid-stride-free launchers (one thread per element).

    Works on a real GPU and under the CUDA simulator (``NUMBA_ENABLE_CUDASIM=1``).
    """

    name = "cuda"

    def __init__(self):
        from numba import cuda

        self.cuda = cuda
        self.simulator = bool(int(os.environ.get("NUMBA_ENABLE_CUDASIM", "0")))
        if not self.simulator and not cuda.is_available():
            raise RuntimeError("backend 'cuda': no CUDA GPU is available "
                               "(set NUMBA_ENABLE_CUDASIM=1 to run on the CUDA simulator)")
        self.threads = 64 if self.simulator else 128

    def primitives(self):
        # defined by exec in a namespace whose ``cuda`` is the module itself: the CUDA
        # simulator swaps module globals named ``cuda`` for its fake, which closures escape
        ns = {"cuda": self.cuda}
        exec("def atomic_add(ary, idx, val):\n    return cuda.atomic.add(ary, idx, val)\n"
             "def atomic_max(ary, idx, val):\n    return cuda.atomic.max(ary, idx, val)\n", ns)
        return {"atomic_add": ns["atomic_add"], "atomic_max": ns["atomic_max"], "cuda": self.cuda}

    def finalize(self, ns):
        """Bind the primitives to the kernel namespace and compile them as device functions."""
        import types as pytypes
        for name in ("atomic_add", "atomic_max"):
            f = ns[name]
            ns[name] = self.cuda.jit(device=True)(pytypes.FunctionType(f.__code__, ns, name))

    def device(self, fn):
        return self.cuda.jit(device=True)(fn)

    def make_launcher(self, name, args, ns, digest=None, reassoc=False):
        # reassoc is ignored: CUDA's fastmath means approximate division and square roots,
        # a different trade; the GPU's sums run in thread order already
        a = ", ".join(args)
        src = (f"def launch_{name}(_n_{', ' if a else ''}{a}):\n"
               f"    i = cuda.grid(1)\n"
               f"    if i < _n_:\n"
               f"        {name}(i{', ' if a else ''}{a})\n")
        loc = {}
        exec(compile(src, f"<particlesim launcher {name}>", "exec"), ns, loc)
        return self.cuda.jit(loc[f"launch_{name}"])

    def run(self, launcher, n, args):
        blocks = (n + self.threads - 1) // self.threads
        launcher[blocks, self.threads](n, *args)
