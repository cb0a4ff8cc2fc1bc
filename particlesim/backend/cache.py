"""The on-disk cache of compiled kernels (CPU launchers; CUDA launchers on a real GPU).

Numba can cache a compiled function next to its source file, but it keys the cache on the
function's own file only: a change in a device function it calls, or a different binding of
``pair_term``, would load stale machine code. The launchers are therefore written out as
small generated modules whose *file name* is a digest of everything the machine code
depends on:

- the code of every registered algorithm the kernel reaches (through the scene's bindings),
  the kernel constants, and the backend's own source;
- the target, the float type and the scene's bindings;
- the numba and Python versions.

A different digest is a different file, so a stale entry can never be loaded; numba's own
index (keyed on the launcher's bytecode and signature) does the rest. Several processes
(pytest workers, MPI ranks) may share the directory: files are written to a temporary name
and renamed, and identical content is never rewritten, so numba's source stamp stays valid.

CUDA launchers are cached the same way (numba-cuda's cache stores the device code and keys
it on the GPU's compute capability too); the CUDA simulator has no cache.

``PARTICLESIM_CACHE_DIR`` chooses the directory (default ``$XDG_CACHE_HOME/particlesim`` or
``~/.cache/particlesim``); ``PARTICLESIM_CACHE=0`` turns the cache off.
"""
import hashlib
import os
import sys
import types

import numba

_FINGERPRINTS = {}
#: cache writes that failed in this process (a full disk, a file-size limit): the kernels ran,
#: only the next process compiles them again
WRITE_FAILURES = []


def tolerate_failed_saves(cache_class=None):
    """A kernel that cannot be saved to the cache (ENOSPC, EFBIG under ``ulimit -f``, a read-only
    directory) must not fail the run that compiled it: numba's save raises the OSError into the
    compiling call, which would end a simulation over a cache. Saved or not, the compiled code
    is in memory; the failure is recorded in :data:`WRITE_FAILURES`. ``cache_class``: numba's
    ``Cache`` (the default) or numba-cuda's, which is a class of its own."""
    if cache_class is None:
        from numba.core import caching
        cache_class = caching.Cache

    if getattr(cache_class.save_overload, "_particlesim", False):
        return
    orig = cache_class.save_overload

    def save_overload(self, sig, data):
        try:
            orig(self, sig, data)
        except OSError as e:
            WRITE_FAILURES.append(f"{getattr(e, 'filename', None) or getattr(self, '_cache_path', '?')}: {e.strerror or e}")

    save_overload._particlesim = True
    cache_class.save_overload = save_overload


tolerate_failed_saves()


def enabled():
    return os.environ.get("PARTICLESIM_CACHE", "1") not in ("0", "", "no", "false")


def directory():
    d = os.environ.get("PARTICLESIM_CACHE_DIR")
    if not d:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        d = os.path.join(base, "particlesim")
    return os.path.join(d, f"kernels-py{sys.version_info[0]}{sys.version_info[1]}-numba{numba.__version__}")


def _names(code):
    out = set(code.co_names)
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            out |= _names(c)
    return out


#: backend modules that take no part in compiling (left out of the fingerprint)
_NOT_COMPILER = frozenset({"ptx_check.py"})


def _backend_fingerprint():
    key = "backend"
    if key not in _FINGERPRINTS:
        here = os.path.dirname(os.path.abspath(__file__))
        h = hashlib.sha256()
        for f in sorted(os.listdir(here)):
            # the compile check only reads the kernels: its edits change no machine code
            if f.endswith(".py") and f not in _NOT_COMPILER:
                with open(os.path.join(here, f), "rb") as fh:
                    h.update(f.encode() + b"\0" + fh.read())
        _FINGERPRINTS[key] = h.hexdigest()
    return _FINGERPRINTS[key]


def kernel_digest(name, bindings, set_digest):
    """Digest of everything kernel ``name``'s machine code depends on.

    That is the code of every registered algorithm it reaches through the names its
    code uses (following the scene's bindings), the kernel constants, the backend's own
    source, and ``set_digest`` (target, float type, bindings). An edit to an algorithm the
    kernel does not call leaves its cache entry valid.
    """
    from . import registry
    h = hashlib.sha256(set_digest.encode())
    h.update(_backend_fingerprint().encode())
    h.update(repr(sorted(registry.CONSTANTS.items())).encode())
    seen, expanded, stack = set(), set(), [name]
    while stack:
        alias = stack.pop()
        target = bindings.get(alias, alias)
        if target not in registry.DEVICE and target not in registry.KERNELS:
            continue  # math, real, a primitive, a constant
        seen.add((alias, target))
        if target not in expanded:
            expanded.add(target)
            fn = registry.DEVICE.get(target) or registry.KERNELS.get(target)
            stack.extend(_names(fn.__code__))
    for alias, target in sorted(seen):
        fn = registry.DEVICE.get(target) or registry.KERNELS.get(target)
        h.update(f"{alias}->{target}{' (outlined)' if target in registry.OUTLINED else ''}\0".encode())
        _code_digest(fn.__code__, h)
    return h.hexdigest()


def _code_digest(code, h):
    """Feed what ``code`` executes into ``h``: bytecode, names and constants, nested code too.

    The code object, not the source file: a file edited after import must not be mistaken
    for the code that was compiled.
    """
    h.update(code.co_code)
    h.update(repr((code.co_names, code.co_varnames, code.co_freevars)).encode())
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            _code_digest(c, h)
        else:
            h.update(repr((type(c).__name__, c)).encode())


def launcher_path(set_digest, name, src):
    """Write ``src`` (a generated launcher module) to the cache; return its path or None.

    None when the cache is off or the directory cannot be written: the caller then compiles
    without caching, which is slower but correct.
    """
    if not enabled():
        return None
    d = directory()
    digest = hashlib.sha256((set_digest + "\0" + src).encode()).hexdigest()[:24]
    path = os.path.join(d, f"{name}_{digest}.py")
    try:
        if os.path.exists(path):
            with open(path) as fh:
                if fh.read() == src:
                    return path
        os.makedirs(d, exist_ok=True)
        tmp = f"{path}.tmp-{os.getpid()}"
        with open(tmp, "w") as fh:
            fh.write(src)
        if os.path.exists(path):
            # another process wrote it meanwhile; keep theirs so its stamp stays valid
            os.unlink(tmp)
        else:
            os.replace(tmp, path)
    except OSError:
        return None
    return path
