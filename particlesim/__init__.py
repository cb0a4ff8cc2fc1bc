"""particlesim: particle systems on the CPU (numba prange), CUDA, and MPI slabs.

The main entry points::

    load_scene(name_or_path, overrides)  -> Scene
    Simulation(scene, backend="cpu"|"cuda", precision=None)
    particlesim.io.Trajectory(path)      -> read frames back
"""
__version__ = "0.1.0"

# -- threads: defaults that survive a shared machine -------------------------------------------
#
# numba's ``prange`` kernels run on its threading layer; without TBB installed that is the
# OpenMP layer (GNU libgomp). libgomp's default wait policy lets an idle thread *spin* for
# a while at the end of every parallel region before it sleeps. A step here is a dozen short
# parallel regions, so with every core busy - another job on one of the two cores - a
# spinning thread holds the core that the thread it waits for needs, and a 2-thread run
# becomes 15-30 times slower than a 1-thread run (docs/performance.md, *Threads on a shared
# machine*). With ``OMP_WAIT_POLICY=PASSIVE`` the idle threads sleep at once: a small cost
# per region on a quiet machine, and no collapse on a busy one.
#
# :func:`configure_threads` (called when :mod:`particlesim` is imported, before numba starts its
# threading layer, which it does at the first parallel launch) sets these defaults in the
# process environment, and never changes a variable the user has set:
#
# ``OMP_WAIT_POLICY=PASSIVE``
#     libgomp (and Intel's OpenMP) sleeps instead of spinning when a thread waits.
# ``KMP_BLOCKTIME=0``
#     the same for Intel's OpenMP runtime (libiomp5), should numba load that one.
#
# ``PARTICLESIM_THREAD_DEFAULTS=0`` turns these defaults off (OpenMP's own then apply).
#
# The thread count stays numba's: ``NUMBA_NUM_THREADS`` if set, else the cores this process
# may run on (``os.sched_getaffinity``). Under MPI the driver gives each rank
# ``cores / ranks on the node`` threads, so ranks x threads never exceeds the cores
# (:func:`rank_threads` is that count from the affinity mask). The knobs, and what each costs and buys, are in docs/performance.md.

import os as _os
import sys as _sys

#: environment defaults (set only where the user has not set the variable)
THREAD_DEFAULTS = {"OMP_WAIT_POLICY": "PASSIVE", "KMP_BLOCKTIME": "0"}

#: what :func:`configure_threads` set in this process (name -> value); empty where the user chose
THREAD_DEFAULTS_APPLIED = {}


def configure_threads(environ=None):
    """Set :data:`THREAD_DEFAULTS` in ``environ`` (the process environment) for every variable that is
    not set there; returns what was set. Effective only before numba's threading layer starts
    (OpenMP reads its environment once, when the layer is loaded): a layer already running
    keeps its settings, and then nothing is set and an empty dict is returned."""
    env = _os.environ if environ is None else environ
    if env.get("PARTICLESIM_THREAD_DEFAULTS", "1") == "0" or (environ is None and _layer_started()):
        return {}
    done = {}
    for k, v in THREAD_DEFAULTS.items():
        if k not in env:
            env[k] = v
            done[k] = v
    if environ is None:
        THREAD_DEFAULTS_APPLIED.update(done)
    return done


def _layer_started():
    """Has numba loaded its threading layer in this process (its settings then fixed)?"""
    par = _sys.modules.get("numba.np.ufunc.parallel")
    return bool(par is not None and getattr(par, "_is_initialized", False))


def available_cores():
    """The cores this process may run on (its affinity mask; ``_os.cpu_count()`` where the
    platform has no affinity call)."""
    try:
        return max(1, len(_os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, _os.cpu_count() or 1)


def rank_threads(ranks_on_node):
    """Threads for one of ``ranks_on_node`` MPI ranks sharing this node's available cores:
    ``cores // ranks`` (at least 1), so ranks x threads <= cores."""
    return max(1, available_cores() // max(1, int(ranks_on_node)))


def thread_summary():
    """One line for a run summary: the threading layer, the thread count, and the wait policy,
    e.g. ``"2 threads (omp, OMP_WAIT_POLICY=PASSIVE)"``. Starts the layer if it has not
    started (numba names a layer only once it runs)."""
    import numba
    n = numba.get_num_threads()
    try:
        layer = numba.threading_layer()
    except ValueError:
        layer = "not started"
    extra = ""
    if layer == "omp":
        extra = f", OMP_WAIT_POLICY={_os.environ.get('OMP_WAIT_POLICY', 'unset')}"
    return f"{n} thread{'s' if n != 1 else ''} ({layer}{extra})"


# before anything launches a parallel kernel, which starts numba's threading layer
configure_threads()

from .scene import Scene, SceneError, builtin_scenes, load_scene  # noqa: E402,F401
from .simulation import Simulation, SimulationError, TimeStepWarning, make_simulation  # noqa: E402,F401
