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
#: all-pairs tile kernels (see :func:`tile_kernel`): name -> body, and name -> tile width
TILE_KERNELS = {}
TILE_WIDTH = {}
CONSTANTS = {}
#: kernels whose floating-point sums the CPU compiler may reassociate (see :func:`reassociable`)
REASSOCIABLE = set()
#: reassociable kernels whose float32 builds may also use approximate reciprocals (see :func:`approximate`)
APPROXIMATE = set()
#: device helpers the CPU compiler keeps as calls instead of inlining (:func:`outlined`)
OUTLINED = set()


def _constants_of(fn):
    mod = inspect.getmodule(fn)
    for k, v in vars(mod).items():
        if k.isupper() and isinstance(v, (int, float)) and not isinstance(v, bool):
            prev = CONSTANTS.get(k)
            if prev is not None and prev != v:
                raise ValueError(f"kernel constant {k} defined twice with different values")
            CONSTANTS[k] = v


def _registered(name):
    return name in DEVICE or name in KERNELS or name in TILE_KERNELS


def device(fn):
    """Register ``fn`` as a device helper callable from other algorithms."""
    if _registered(fn.__name__):
        raise ValueError(f"algorithm {fn.__name__!r} registered twice")
    DEVICE[fn.__name__] = fn
    _constants_of(fn)
    return fn


def kernel(fn):
    """Register ``fn(i, *args)`` as a per-element kernel body."""
    if _registered(fn.__name__):
        raise ValueError(f"algorithm {fn.__name__!r} registered twice")
    params = list(inspect.signature(fn).parameters)
    if not params or params[0] != "i":
        raise ValueError(f"kernel body {fn.__name__!r} must take the element index 'i' first")
    KERNELS[fn.__name__] = fn
    _constants_of(fn)
    return fn


def tile_kernel(width):
    """Register ``fn(i, tile, m, j0, *args)`` as an all-pairs tile kernel body.

    The body adds to element ``i``'s results the contribution of ``m`` source entries
    ``j0 .. j0 + m - 1``, whose ``width`` components are ``tile[0:width, 0:m]`` (entry ``j0 + t``
    in column ``t``). It is launched by ``KernelSet.launch_tiles(name, n, src, n_j, *args)``
    over ``i in range(n)`` and the columns of a ``(width, n_j)`` source array ``src`` in the
    run's float type, and each compiler stages the tiles its own way:

    * CPU: ``prange`` over blocks of ``TILE_I`` elements; for each ``TILE_J``-column slice of
      ``src`` (a view: no copy; it stays in L1 while the block's elements use it) the body runs
      for every element of the block.
    * CUDA (GPU Gems 3 ch. 31): each thread of a block loads one column into a shared-memory
      tile as wide as the block, the block synchronises, every thread runs the body against
      the whole tile, and synchronises again before the next tile is loaded; a source entry is
      read from global memory once per block instead of once per element.

    The body must read only ``tile[:, 0:m]`` and may write only element ``i``'s outputs.
    """
    def register(fn):
        if _registered(fn.__name__):
            raise ValueError(f"algorithm {fn.__name__!r} registered twice")
        params = list(inspect.signature(fn).parameters)
        if params[:4] != ["i", "tile", "m", "j0"]:
            raise ValueError(f"tile kernel body {fn.__name__!r} must take (i, tile, m, j0, ...)")
        TILE_KERNELS[fn.__name__] = fn
        TILE_WIDTH[fn.__name__] = int(width)
        _constants_of(fn)
        return fn
    return register


def reassociable(fn):
    """Let the CPU compiler reassociate this kernel's floating-point sums (``fastmath`` flags
    ``reassoc``, ``nsz`` and ``contract``; never ``nnan``/``ninf``, so NaN checks still see NaN).

    For kernels whose per-element result is a sum over a variable-length loop (a neighbour
    list): reassociation is what lets the loop be vectorised. The result changes by round-off
    only, and it is still the same for any thread count (each element's arithmetic is fixed
    by the compiled code). Apply it above ``@kernel``.
    """
    if fn.__name__ not in KERNELS and fn.__name__ not in TILE_KERNELS:
        raise ValueError(f"reassociable: {fn.__name__!r} is not a registered kernel")
    REASSOCIABLE.add(fn.__name__)
    return fn


def approximate(fn):
    """Let a reassociable kernel's float32 build use approximate reciprocals and functions too
    (``fastmath`` flags ``arcp`` and ``afn`` on top of :func:`reassociable`'s).

    LLVM then evaluates ``1 / sqrt(x)`` as the hardware's reciprocal square-root estimate
    refined by one Newton step (``vrsqrtps`` + FMAs: relative error about 1e-7, within a few
    float32 ulps) instead of a square root and a division, the two slowest instructions of an
    all-pairs pass. float64 builds are left exact (the float64 paths promise round-off
    agreement with a float64 direct sum). Apply it above ``@reassociable``.
    """
    if fn.__name__ not in REASSOCIABLE:
        raise ValueError(f"approximate: {fn.__name__!r} is not a reassociable kernel")
    APPROXIMATE.add(fn.__name__)
    return fn


def outlined(fn):
    """Keep this device helper a function call in CPU builds instead of inlining it at every
    call site (numba's ``inline="never"``; on CUDA, NVVM decides as for every helper).

    For large helpers whose work dwarfs a call: the renderer's glyph and blob footprints (pixel
    loops). Inlined, every call site compiles its own copy; outlined, a helper is compiled once
    per signature and process and linked into each kernel that calls it (k_render_splat and
    k_render_splat_private: 43 s of compiling inlined, 24 s with these two outlined; outlining
    the whole per-particle splat too gave 15 s but made atomic point splats 2.5x slower, so it
    stays inlined; measured, one thread). Small helpers in hot loops must stay inlined:
    outlining every helper made the DEM step 2.5x slower (integration 0.68 against 4.3 ms per
    step, 32,768 spheres). Apply it above ``@device``.
    """
    if fn.__name__ not in DEVICE:
        raise ValueError(f"outlined: {fn.__name__!r} is not a registered device helper")
    OUTLINED.add(fn.__name__)
    return fn
