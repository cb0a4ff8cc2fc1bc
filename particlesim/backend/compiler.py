"""Compile the registered algorithm set for one target (CPU or CUDA).

A :class:`KernelSet` holds a namespace in which every registered algorithm name refers
to that target's compiled version. Functions are *cloned* with the namespace as their
globals, so one Python source serves both compilers; compilation itself is lazy (numba
types and compiles a function when a kernel that uses it is first launched), so a scene
pays only for what its step calls.

Kernel launchers are generated from each body's signature:

CPU::

    def launch(n, a, b):
        for i in prange(n):
            body(i, a, b)

CUDA::

    def launch(n, a, b):
        i = cuda.grid(1)
        if i < n:
            body(i, a, b)
"""
import hashlib
import time
import inspect
import math
import sys
import types as pytypes

import numba

from . import cache, registry


def _clone(fn, ns):
    return pytypes.FunctionType(fn.__code__, ns, fn.__name__, fn.__defaults__, fn.__closure__)


class CompileStats:
    """Seconds spent in the first call of each launcher (numba compiles it then, or loads it
    from the kernel cache), for this process: ``seconds``, ``kernels`` (how many first calls),
    and an optional ``listener(name, seconds)`` told after each one (the CLI's progress line)."""

    def __init__(self):
        self.seconds = 0.0
        self.kernels = 0
        self.listener = None

    def add(self, name, seconds):
        self.seconds += seconds
        self.kernels += 1
        if self.listener is not None:
            self.listener(name, seconds)


#: the process's compile statistics (CPU backend; CUDA dispatchers compile per launch shape)
COMPILE = CompileStats()

#: launchers of this process by (target, kernel digest), shared by every kernel set that
#: reaches the same code
_SHARED = {}


def _launcher_namespace(digest, ns):
    """A module named by the kernel digest whose dict is a copy of the kernel set's namespace.

    The launcher's globals. Numba's on-disk cache records the module of a function and
    re-imports it by name when a later process loads the machine code; a name made of the
    digest is the same in every process that reaches this code, whichever binding set it
    came from. (The kernel set's own module is named by all its bindings.)"""
    mod_name = f"_particlesim_launch_{digest[:24]}"
    mod = sys.modules.get(mod_name)
    if mod is None:
        mod = pytypes.ModuleType(mod_name)
        mod.__dict__.update({k: v for k, v in ns.items() if k != "__name__"})
        sys.modules[mod_name] = mod
    return mod.__dict__


class KernelSet:
    """All algorithms compiled for one (target, precision, bindings) combination.

    Parameters
    ----------
    target : CPUTarget or CUDATarget
    real : numba float type (``numba.float32`` or ``numba.float64``)
    bindings : dict name -> registered algorithm name; lets a scene choose which
        implementation a generic name (``cell_hash``, ``pair_term`` ...) refers to.
    """

    def __init__(self, target, real, bindings=None):
        # importing the kernels package and the model packages (each with its kernels beside
        # it) fills the registry
        from .. import kernels, models  # noqa: F401

        self.target = target
        self.real = real
        self.bindings = dict(bindings or {})
        self.digest = hashlib.sha256("\0".join(
            [target.name, str(real)] + [f"{k}={v}" for k, v in sorted(self.bindings.items())]
        ).encode()).hexdigest()
        # the namespace is a registered module's dict: numba's on-disk cache re-imports a
        # function's module by name when it loads the machine code in a later process
        mod = pytypes.ModuleType(f"_particlesim_kernels_{self.digest[:20]}")
        sys.modules.setdefault(mod.__name__, mod)
        mod = sys.modules[mod.__name__]
        ns = mod.__dict__
        ns.update({"__builtins__": __builtins__, "math": math, "real": real})
        ns.update(registry.CONSTANTS)
        ns.update(target.primitives())
        target.finalize(ns)
        self.ns = ns
        for name, fn in registry.DEVICE.items():
            ns[name] = target.device(_clone(fn, ns))
        for name, fn in registry.KERNELS.items():
            ns[name] = target.device(_clone(fn, ns))
        for name, fn in registry.TILE_KERNELS.items():
            ns[name] = target.device(_clone(fn, ns))
        for alias, name in self.bindings.items():
            if name not in registry.DEVICE and name not in registry.KERNELS:
                raise KeyError(f"binding {alias!r} -> unknown algorithm {name!r}")
            ns[alias] = ns[name]
        self._launchers = {}
        self._warm = {}  # name -> a launcher that has run (compiled)

    def launcher(self, name):
        name = self.bindings.get(name, name)
        lk = self._launchers.get(name)
        if lk is None:
            tiled = name in registry.TILE_KERNELS
            reassoc = name in registry.REASSOCIABLE
            # approximate reciprocals only in float32 builds (registry.approximate)
            approx = name in registry.APPROXIMATE and self.real == numba.float32
            # the digest names the target, the float type and the flags, and follows only the
            # bindings the kernel reaches: a generic kernel (a sort pass, a gather) is one
            # launcher for every scene, compiled once per process and cached once on disk
            digest = cache.kernel_digest(name, self.bindings, f"{self.target.name}{getattr(self.target, 'variant', '')}/{self.real}"
                                         + ("/reassoc" if reassoc else "") + ("/approx" if approx else ""))
            key = (id(self.target), digest)
            lk = _SHARED.get(key)
            if lk is None:
                body = registry.TILE_KERNELS[name] if tiled else registry.KERNELS[name]
                args = list(inspect.signature(body).parameters)[4 if tiled else 1:]
                # a CPU launcher's module is what numba's disk cache re-imports by name
                ns = _launcher_namespace(digest, self.ns) if self.target.name == "cpu" else self.ns
                if tiled:
                    lk = self.target.make_tile_launcher(name, args, ns, registry.TILE_WIDTH[name], digest,
                                                        reassoc, approx=approx)
                else:
                    lk = self.target.make_launcher(name, args, ns, digest, reassoc, approx=approx)
                _SHARED[key] = lk
            self._launchers[name] = lk
        return lk

    def launch(self, name, n, *args):
        """Run kernel body ``name`` for every ``i`` in ``range(n)``."""
        if n <= 0:
            return
        self._timed_run(name, self.target.run, int(n), args)

    def launch_tiles(self, name, n, src, n_j, *args):
        """Run tile kernel ``name`` (:func:`registry.tile_kernel`) for every ``i`` in ``range(n)``
        against the ``n_j`` columns of ``src`` (``(width, >= n_j)``, the run's float type)."""
        if n <= 0 or n_j <= 0:
            return
        self._timed_run(name, self.target.run, int(n), (src, int(n_j)) + tuple(args))

    def _timed_run(self, name, run, n, args):
        lk = self._warm.get(name)
        if lk is not None:
            # compiled already: no look at ``signatures`` (a numba dispatcher builds that list
            # afresh, 13 us a launch: a tenth of a 16,384-sphere step)
            run(lk, n, args)
            return
        lk = self.launcher(name)
        sigs = getattr(lk, "signatures", None)
        if sigs is None or sigs:
            run(lk, n, args)
            self._warm[name] = lk
            return
        # the launcher's first call compiles it (or loads it from the on-disk cache): timed
        # apart, so a run can report compile time and run time separately
        t = time.perf_counter()
        run(lk, n, args)
        COMPILE.add(name, time.perf_counter() - t)
        self._warm[name] = lk
