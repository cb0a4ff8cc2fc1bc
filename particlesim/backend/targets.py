"""The two compilers behind the one algorithm set."""
import os

import numba
import numpy as np

from . import cache

from .atomics import atomic_add as _cpu_atomic_add
from .atomics import atomic_max as _cpu_atomic_max

#: LLVM vectorises a loop over several arrays only behind run-time checks that they do not
#: overlap (numba cannot tell it), and gives up past a budget of such checks. The velocity-Verlet
#: drift (positions, velocities and predicted velocities written; forces, masses, radii and the
#: parameters read) was over it in a plain loop: 4.5x slower than vectorised (0.92 against
#: 0.20 ms at 65,536 spheres, one thread; measured). A parfor is not checked (numba marks its
#: arrays as not aliasing), so only the one-thread builds lost. The checks keep the result
#: exact: a loop whose arrays overlap runs the scalar code. Process-wide, set once, before any
#: kernel compiles; :attr:`CPUTarget.variant` names it, so machine code cached without it is
#: not reused.
LLVM_OPTIONS = ("-vectorize-memory-check-threshold=512",)
_CODEGEN = "/vmc512"


def _set_llvm_options():
    import llvmlite.binding as llvm
    for opt in LLVM_OPTIONS:
        llvm.set_option("particlesim", opt)


_set_llvm_options()


class CPUTarget:
    """``numba.njit`` device functions, ``prange`` launchers."""

    name = "cpu"

    def primitives(self):
        return {"atomic_add": _cpu_atomic_add, "atomic_max": _cpu_atomic_max, "prange": numba.prange}

    @property
    def parallel(self):
        """Launchers are parallel loops unless numba may never run more than one thread
        (``NUMBA_NUM_THREADS=1``, e.g. one MPI rank per core): a one-thread parfor buys nothing
        and takes 2.2x longer to compile (the cube scene's 19 launchers, 21 s against 47 s,
        measured). The machine code differs, so it is another cache entry (:attr:`variant`)."""
        return numba.config.NUMBA_NUM_THREADS > 1

    @property
    def variant(self):
        return ("" if self.parallel else "/serial") + _CODEGEN

    def device(self, fn):
        # error_model="numpy": no zero-division checks in the hot loops (the kernels
        # guard their divisions themselves)
        from . import registry
        inline = "never" if fn.__name__ in registry.OUTLINED else "always"
        return numba.njit(fn, error_model="numpy", nogil=True, inline=inline)

    def finalize(self, ns):
        pass

    #: ``fastmath`` flags of reassociable kernels (registry.reassociable)
    REASSOC_FLAGS = frozenset({"reassoc", "nsz", "contract"})

    #: added to REASSOC_FLAGS for approximate float32 kernels (registry.approximate)
    APPROX_FLAGS = frozenset({"arcp", "afn"})

    def make_launcher(self, name, args, ns, digest=None, reassoc=False, approx=False):
        a = ", ".join(args)
        src = (f"def launch_{name}(_n_{', ' if a else ''}{a}):\n"
               f"    for i in prange(_n_):\n"
               f"        {name}(i{', ' if a else ''}{a})\n")
        # a real file named by the digest of everything the code depends on lets numba
        # cache the machine code on disk (see backend/cache.py)
        path = cache.launcher_path(digest, name, src) if digest else None
        loc = {}
        exec(compile(src, path or f"<particlesim launcher {name}>", "exec"), ns, loc)
        return numba.njit(loc[f"launch_{name}"], parallel=self.parallel, error_model="numpy", nogil=True,
                          cache=path is not None, fastmath=self._fastmath(reassoc, approx))

    #: elements per block and source columns per tile of tile kernels (4 x 1024 float32 columns
    #: are 16 KiB: they stay in L1 while the block's 64 elements use them)
    TILE_I = 64
    TILE_J = 1024

    def make_tile_launcher(self, name, args, ns, width, digest=None, reassoc=False, approx=False):
        # each block of TILE_I elements copies a slice of TILE_J source columns into a
        # contiguous tile of its own (the CPU's shared memory), then every element of the block
        # sums against it. A view of the source's columns instead (src[:, j0:j0 + m]) is a
        # non-contiguous array to numba: its rows are strided loads that LLVM does not
        # vectorise (n-body: 0.2 against 2.0 G interactions/s on one AVX2 core, measured)
        a = "".join(f", {x}" for x in args)
        src = (f"def launch_{name}(_n_, _src_, _nj_{a}):\n"
               f"    for _b_ in prange((_n_ + {self.TILE_I - 1}) // {self.TILE_I}):\n"
               f"        _i0_ = _b_ * {self.TILE_I}\n"
               f"        _i1_ = min(_i0_ + {self.TILE_I}, _n_)\n"
               f"        _tile_ = _np_.empty(({width}, {self.TILE_J}), _src_.dtype)\n"
               f"        for _j0_ in range(0, _nj_, {self.TILE_J}):\n"
               f"            _m_ = min({self.TILE_J}, _nj_ - _j0_)\n"
               f"            for _c_ in range({width}):\n"
               f"                for _t_ in range(_m_):\n"
               f"                    _tile_[_c_, _t_] = _src_[_c_, _j0_ + _t_]\n"
               f"            for i in range(_i0_, _i1_):\n"
               f"                {name}(i, _tile_, _m_, _j0_{a})\n")
        ns.setdefault("_np_", np)
        path = cache.launcher_path(digest, name, src) if digest else None
        loc = {}
        exec(compile(src, path or f"<particlesim tile launcher {name}>", "exec"), ns, loc)
        return numba.njit(loc[f"launch_{name}"], parallel=self.parallel, error_model="numpy", nogil=True,
                          cache=path is not None, fastmath=self._fastmath(reassoc, approx))

    def _fastmath(self, reassoc, approx):
        if not reassoc:
            return False
        return set(self.REASSOC_FLAGS | (self.APPROX_FLAGS if approx else frozenset()))

    def run(self, launcher, n, args):
        if n == 1 and self.parallel:
            # one element cannot use a second thread, but a parfor wakes every thread for it:
            # 18 us against 5 us on the calling thread alone (a flag cleared, a scan's top level,
            # a count copied; measured at 2 threads with the passive wait policy)
            k = numba.get_num_threads()
            if k > 1:
                numba.set_num_threads(1)
                try:
                    launcher(n, *args)
                finally:
                    numba.set_num_threads(k)
                return
        launcher(n, *args)


class CUDATarget:
    """``numba.cuda.jit`` device functions and grid-stride-free launchers (one thread per element).

    Works on a real GPU and under the CUDA simulator (``NUMBA_ENABLE_CUDASIM=1``).
    """

    name = "cuda"

    def __init__(self, require_device=True):
        # require_device=False: a target that only compiles (particlesim.backend.ptx_check
        # builds PTX for real GPUs on a machine without one); launching on it fails
        from numba import cuda

        self.cuda = cuda
        self.simulator = bool(int(os.environ.get("NUMBA_ENABLE_CUDASIM", "0")))
        if require_device and not self.simulator and not cuda.is_available():
            raise RuntimeError("backend 'cuda': no CUDA GPU is available "
                               "(set NUMBA_ENABLE_CUDASIM=1 to run on the CUDA simulator)")
        self.threads = 64 if self.simulator else 128
        if not self.simulator:
            try:   # numba-cuda >= 0.2x has a caching module of its own; older ones use numba's
                from numba.cuda.core import caching as cuda_caching
                cache.tolerate_failed_saves(cuda_caching.Cache)
            except ImportError:
                pass

    def _cached_source(self, digest, name, src, what):
        """(path or None, code): a launcher's source compiled from a file in the disk cache
        named by the kernel digest, so numba-cuda can cache its device code as the CPU target
        does its machine code (compiling a launcher for the GPU takes 0.1-1 s; a run reaches
        20-60 of them). None on the simulator, which has no cache, or with the cache off."""
        path = cache.launcher_path(digest, name, src) if digest and not self.simulator else None
        return path, compile(src, path or f"<particlesim {what} {name}>", "exec")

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

    def make_launcher(self, name, args, ns, digest=None, reassoc=False, approx=False):
        # reassoc and approx are ignored: CUDA's fastmath means approximate division and square roots,
        # a different trade; the GPU's sums run in thread order already
        a = ", ".join(args)
        src = (f"def launch_{name}(_n_{', ' if a else ''}{a}):\n"
               f"    i = cuda.grid(1)\n"
               f"    if i < _n_:\n"
               f"        {name}(i{', ' if a else ''}{a})\n")
        loc = {}
        path, code = self._cached_source(digest, name, src, "launcher")
        exec(code, ns, loc)
        lk = self.cuda.jit(loc[f"launch_{name}"], cache=path is not None)
        if self.simulator:
            lk._particlesim_body = ns[name]   # what :meth:`run` calls element by element
        return lk

    def make_tile_launcher(self, name, args, ns, width, digest=None, reassoc=False, approx=False):
        # the tile is as wide as the block: every thread stages one source column
        a = "".join(f", {x}" for x in args)
        T = self.threads
        src = (f"def launch_{name}(_n_, _src_, _nj_{a}):\n"
               f"    i = cuda.grid(1)\n"
               f"    _t_ = cuda.threadIdx.x\n"
               f"    _tile_ = cuda.shared.array(({width}, {T}), real)\n"
               f"    for _j0_ in range(0, _nj_, {T}):\n"
               f"        _j_ = _j0_ + _t_\n"
               f"        if _j_ < _nj_:\n"
               f"            for _c_ in range({width}):\n"
               f"                _tile_[_c_, _t_] = _src_[_c_, _j_]\n"
               # every thread of the block reaches both barriers: the loop bounds are uniform
               f"        cuda.syncthreads()\n"
               f"        if i < _n_:\n"
               f"            {name}(i, _tile_, min({T}, _nj_ - _j0_), _j0_{a})\n"
               f"        cuda.syncthreads()\n")
        loc = {}
        path, code = self._cached_source(digest, name, src, "tile launcher")
        exec(code, ns, loc)
        return self.cuda.jit(loc[f"launch_{name}"], cache=path is not None)

    def run(self, launcher, n, args):
        blocks = (n + self.threads - 1) // self.threads
        body = getattr(launcher, "_particlesim_body", None)
        if body is not None and _SIMULATOR_API is not None:
            _run_elements(body, n, blocks, self.threads, args)
            return
        launcher[blocks, self.threads](n, *args)


def _simulator_api():
    try:
        from numba.cuda.simulator.cudadrv.devicearray import FakeCUDAArray
        from numba.cuda.simulator.kernel import _push_kernel_context
        from numba.cuda.simulator.kernelapi import FakeCUDAModule, swapped_cuda_module
    except ImportError:   # not the simulator, or a numba-cuda that moved these: thread per thread
        return None
    return FakeCUDAArray, _push_kernel_context, FakeCUDAModule, swapped_cuda_module


_SIMULATOR_API = _simulator_api() if int(os.environ.get("NUMBA_ENABLE_CUDASIM", "0")) else None


def _run_elements(body, n, blocks, threads, args):
    """A per-element launcher on the CUDA simulator, elements one after another.

    The simulator runs every CUDA thread as an OS thread (to honour ``syncthreads``): most of a
    simulated launch is starting threads. A per-element kernel has no barrier and no shared
    memory, and running its elements in index order is one of the schedules a GPU may pick, so
    it runs here in one thread, through the same Python body, device functions and simulated
    atomics, inside the same simulated kernel context (grid and block shape). Tile kernels,
    which synchronise, keep the simulator's threads.
    """
    FakeCUDAArray, push_context, FakeCUDAModule, swapped = _SIMULATOR_API
    fake = FakeCUDAModule((blocks, 1, 1), (threads, 1, 1), 0)

    def unwrap(a):   # device arrays, also inside the tuples of grid arrays, as NumPy arrays
        if isinstance(a, FakeCUDAArray):
            return a._ary
        if isinstance(a, tuple):
            items = [unwrap(x) for x in a]
            return a._make(items) if hasattr(a, "_make") else tuple(items)
        return a
    raw = [unwrap(a) for a in args]
    fn = body.fn
    with push_context(fake), swapped(fn, fake):
        for i in range(n):
            fn(i, *raw)
