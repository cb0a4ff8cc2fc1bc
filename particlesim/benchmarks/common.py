"""Records, timing and machine description shared by the benchmark cases.

A record is one JSON object per line in ``docs/data/<case>.jsonl`` with at least::

    case, method, params (dict), error, error_kind, wall_s_min, wall_s_median, repeats,
    steps, n, backend, precision, threads

Wall times are taken after JIT warm-up (a first, untimed run compiles every kernel the case
launches), over ``repeats`` timed runs; only the stepping is timed, not scene set-up.
"""
import json
import os
import platform
import statistics
import time
from contextlib import contextmanager
from pathlib import Path

import numba
import numpy as np


def machine():
    """A description of the machine and of how loaded it was (other jobs share the cores)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu": cpu, "cpu_count": os.cpu_count(), "numba_threads": numba.config.NUMBA_NUM_THREADS,
            "numba": numba.__version__, "numpy": np.__version__, "python": platform.python_version(),
            "loadavg": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


@contextmanager
def threads(k):
    """Run with ``k`` numba threads (tiny-N cases: the launch overhead of waking threads
    dwarfs the work), restoring the previous count afterwards."""
    old = numba.get_num_threads()
    numba.set_num_threads(max(1, min(int(k), numba.config.NUMBA_NUM_THREADS)))
    try:
        yield numba.get_num_threads()
    finally:
        numba.set_num_threads(old)


def timed(run, repeats=3, setup=None):
    """Wall seconds of ``run(setup())`` over ``repeats`` runs, after one untimed warm-up run.

    Returns ``(min, median, last_result)``; ``setup`` (untimed) builds a fresh object per run.
    """
    obj = setup() if setup is not None else None
    result = run(obj)              # warm-up: compiles everything the run launches
    walls = []
    for _ in range(max(1, repeats)):
        obj = setup() if setup is not None else None
        t = time.perf_counter()
        result = run(obj)
        walls.append(time.perf_counter() - t)
    return min(walls), statistics.median(walls), result


class Recorder:
    """Collects records of one case and writes them as JSON lines."""

    def __init__(self, case, out_dir):
        self.case = case
        self.path = Path(out_dir) / "data" / f"{case}.jsonl"
        self.records = []

    def add(self, method, params, error, error_kind, wall_min, wall_median, repeats, steps, n,
            backend="cpu", precision="float64", **extra):
        rec = {"case": self.case, "method": method, "params": params, "error": error,
               "error_kind": error_kind, "wall_s_min": wall_min, "wall_s_median": wall_median,
               "repeats": repeats, "steps": steps, "n": n, "backend": backend, "precision": precision,
               "threads": numba.get_num_threads()}
        rec.update(extra)
        self.records.append(_plain(rec))
        return rec

    def write(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "w") as f:
            for r in self.records:
                f.write(json.dumps(r) + "\n")
        return self.path


def read_records(out_dir, case):
    p = Path(out_dir) / "data" / f"{case}.jsonl"
    if not p.exists():
        return []
    return [json.loads(line) for line in p.read_text().splitlines() if line.strip()]


def _plain(v):
    """JSON-able copy (NumPy scalars and arrays to Python numbers and lists; inf to a string)."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return [_plain(x) for x in v.tolist()]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not np.isfinite(v):
        return str(v)
    return v


def loglog_slope(x, y):
    """Least-squares slope of log y against log x (the measured order)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = (x > 0) & (y > 0) & np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])
