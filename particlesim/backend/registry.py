"""The one algorithm set: plain-Python per-element functions, registered by name.

Every algorithm in :mod:`particlesim.kernels` is written once, as ordinary Python, and
marked with :func:`device` (a helper called from other algorithms) or :func:`kernel`
(a per-element body ``body(i, *args)`` launched over ``i in range(n)``). Nothing here
compiles anything; :mod:`particlesim.backend.compiler` clones each function into a
target-specific namespace and compiles it with ``numba.njit`` or ``numba.cuda.jit``.

Algorithms may reference only: ``math``, ``real`` (the run's float type, a callable
that casts), the primitives ``atomic_add`` / ``atomic_max``, module-level UPPERCASE
numeric constants, and other registered algorithms *by name*. Names can be re-bound
per scene (``bindings``), which is how a scene composes only the models it uses: the
collision body calls ``pair_term`` and the scene decides what ``pair_term`` is.
"""
import inspect

DEVICE = {}
KERNELS = {}
CONSTANTS = {}
#: kernels whose floating-point sums the CPU compiler may reassociate (see :func:`reassociable`)
REASSOCIABLE = set()


def _constants_of(fn):
    mod = inspect.getmodule(fn)
    for k, v in vars(mod).items():
        if k.isupper() and isinstance(v, (int, float)) and not isinstance(v, bool):
            prev = CONSTANTS.get(k)
            if prev is not None and prev != v:
                raise ValueError(f"kernel constant {k} defined twice with different values")
            CONSTANTS[k] = v


def device(fn):
    """Register ``fn`` as a device helper callable from other algorithms."""
    if fn.__name__ in DEVICE or fn.__name__ in KERNELS:
        raise ValueError(f"algorithm {fn.__name__!r} registered twice")
    DEVICE[fn.__name__] = fn
    _constants_of(fn)
    return fn


def kernel(fn):
    """Register ``fn(i, *args)`` as a per-element kernel body."""
    if fn.__name__ in DEVICE or fn.__name__ in KERNELS:
        raise ValueError(f"algorithm {fn.__name__!r} registered twice")
    params = list(inspect.signature(fn).parameters)
    if not params or params[0] != "i":
        raise ValueError(f"kernel body {fn.__name__!r} must take the element index 'i' first")
    KERNELS[fn.__name__] = fn
    _constants_of(fn)
    return fn


def reassociable(fn):
    """Let the CPU compiler reassociate this kernel's floating-point sums (``fastmath`` flags
    ``reassoc``, ``nsz`` and ``contract``; never ``nnan``/``ninf``, so NaN checks still see NaN).

    For kernels whose per-element result is a sum over a variable-length loop (a neighbour
    list): reassociation is what lets the loop be vectorised. The result changes by round-off
    only, and it is still the same for any thread count (each element's arithmetic is fixed
    by the compiled code). Apply it above ``@kernel``.
    """
    if fn.__name__ not in KERNELS:
        raise ValueError(f"reassociable: {fn.__name__!r} is not a registered kernel")
    REASSOCIABLE.add(fn.__name__)
    return fn
