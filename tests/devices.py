"""Which backends the suite can run (imported by tests; conftest modules are not importable
by name reliably: tests/ and tests/mpi/ both have one)."""
import os


def cuda_available():
    if os.environ.get("NUMBA_ENABLE_CUDASIM", "0") == "1":
        return True
    try:
        from numba import cuda
        return cuda.is_available()
    except Exception:
        return False


def simulated():
    return os.environ.get("NUMBA_ENABLE_CUDASIM", "0") == "1"


_THREADS_CHILD = r"""
import sys, numpy as np, numba
sys.path.insert(0, {tests!r})
import {module} as m
out = {{}}
for t in {counts!r}:
    numba.set_num_threads(t)
    out.update({{f"{{t}}/{{k}}": v for k, v in m.{func}().items()}})
np.savez({path!r}, **out)
"""


def in_threads(tmp_path, module, func, counts=(1, 2)):
    """``{threads: module.func()}`` for each thread count, from a child interpreter whose numba
    may run ``max(counts)`` threads (so its launchers are parallel loops, whatever this
    process's ``NUMBA_NUM_THREADS``). ``func`` is a module-level function of no arguments
    returning a dict of arrays; the arrays come back bit for bit (an .npz file)."""
    import subprocess
    import sys

    import numpy as np

    path = str(tmp_path / f"{func}-threads.npz")
    tests = os.path.dirname(os.path.abspath(__file__))
    code = _THREADS_CHILD.format(tests=tests, module=module, func=func, counts=tuple(counts), path=path)
    env = dict(os.environ, NUMBA_NUM_THREADS=str(max(counts)))
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    with np.load(path) as z:
        out = {t: {} for t in counts}
        for key in z.files:
            t, k = key.split("/", 1)
            out[int(t)][k] = z[key]
    return out
