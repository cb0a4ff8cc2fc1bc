"""The benchmark suite behind ``make bench``: speed against error, cases with known answers.

``python -m particlesim.benchmarks`` runs every case in :data:`suite.CASES`, writes one JSON
line per run to ``OUT/data/<case>.jsonl`` and the report ``OUT/accuracy.md`` with its plots
(``OUT/img/*.png``). ``OUT`` is ``out/bench`` of the checkout (``./out/bench`` outside one):
a benchmark run never touches a tracked file unless asked to. Options::

    --only harmonic,restitution   run some cases (the report still shows every case on disk)
    --quick                       fewer points (a smoke run, about a third of the time)
    --out DIR                     write DIR/accuracy.md, DIR/data, DIR/img
    --update-docs                 write docs/accuracy.md, docs/data, docs/img of the checkout
                                  (the published report); --out docs is refused without it
    --report-only                 redraw the report from the records on disk
    --threads K                   numba threads for the many-particle cases (default 1)

The report states the machine's load as measured: the one-minute load average before the
run, after each case and after the run, against the cores available to the process.

Benchmarks are measured and reported, never asserted; tests/test_accuracy.py asserts the
known answers (orders, restitution, float32 bounds) on small versions of the same cases.
"""
import argparse
import json
import os
import sys
import time
import traceback
import warnings
from pathlib import Path

from .common import machine


def _checkout():
    """The source tree this package runs from, or None (an installed package)."""
    here = Path(__file__).resolve().parents[2]
    return here if (here / "setup.cfg").exists() else None


def docs_dir():
    """docs/ of the checkout (the published report), or None outside a checkout."""
    root = _checkout()
    return root / "docs" if root is not None else None


def default_out():
    """Where a benchmark run writes unless told otherwise: out/bench of the checkout (ignored by
    git), else ./out/bench."""
    root = _checkout()
    return (root if root is not None else Path.cwd()) / "out" / "bench"


def output_dir(out=None, update_docs=False):
    """The directory a run writes its records, report and plots to.

    ``update_docs``: the checkout's docs/ (tracked files: the published report); refused with
    ``out`` or outside a checkout. ``out``: that directory, unless it is the checkout's docs/
    (which only ``update_docs`` may write). Neither: :func:`default_out`.
    Raises ValueError with the problem in one line.
    """
    docs = docs_dir()
    if update_docs:
        if out is not None:
            raise ValueError("give --out DIR or --update-docs, not both")
        if docs is None:
            raise ValueError("--update-docs writes the docs/ of a source checkout; this package is "
                             "installed (use --out DIR)")
        return docs
    if out is None:
        return default_out()
    out = Path(out)
    if docs is not None and out.resolve() == docs.resolve():
        raise ValueError(f"{out} is the checkout's docs/ (tracked files): pass --update-docs to "
                         "rewrite the published report")
    return out


def cores_available():
    """CPU cores this process may run on (its affinity mask; os.cpu_count() where there is none)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def run(cases=None, quick=False, out=None, log=print, threads=1, update_docs=False):
    """Run ``cases`` (default all), write the records and regenerate the report in
    :func:`output_dir` ``(out, update_docs)``; returns the run's metadata. ``threads``: numba
    threads for the many-particle cases (default 1)."""
    from . import suite
    from .report import write_report
    from .suite import CASES
    suite.THREADS["n"] = int(threads)
    out = output_dir(out, update_docs)
    names = list(CASES) if not cases else list(cases)
    unknown = [c for c in names if c not in CASES]
    if unknown:
        raise ValueError(f"unknown benchmark case(s) {unknown}; available: {', '.join(CASES)}")
    meta = {"machine": machine(), "loadavg_before": _load(), "quick": quick, "cases": names, "failures": {},
            "case_s": {}, "case_load": {}, "threads": int(threads), "cores_available": cores_available()}
    t0 = time.perf_counter()
    for name in names:
        t = time.perf_counter()
        log(f"[bench] {name} ...")
        try:
            with warnings.catch_warnings():
                # the cases sweep dt far past the recommended limit on purpose
                warnings.simplefilter("ignore")
                rec = CASES[name](out, quick)
            path = rec.write()
            log(f"[bench] {name}: {len(rec.records)} records -> {path} ({time.perf_counter() - t:.1f} s)")
        except Exception as e:
            meta["failures"][name] = f"{type(e).__name__}: {e}"
            log(f"[bench] {name} FAILED:\n{traceback.format_exc()}")
        meta["case_s"][name] = time.perf_counter() - t
        meta["case_load"][name] = _load()[0]   # the one-minute load average as the case ends
    meta["total_s"] = time.perf_counter() - t0
    meta["loadavg_after"] = _load()
    mp = out / "data" / "meta.json"
    mp.parent.mkdir(parents=True, exist_ok=True)
    mp.write_text(json.dumps(meta, indent=2))
    path = write_report(out, meta)
    log(f"[bench] report -> {path} ({meta['total_s']:.0f} s)")
    return meta


def _load():
    return [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else [0.0, 0.0, 0.0]


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m particlesim.benchmarks", description=__doc__.split("\n")[0])
    p.add_argument("--only", help="comma-separated cases")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", help="directory of the records, report and plots (default: out/bench)")
    p.add_argument("--update-docs", action="store_true",
                   help="write the published report: docs/accuracy.md, docs/data, docs/img")
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--threads", type=int, default=1,
                   help="numba threads for the many-particle cases (default 1: reproducible on shared cores)")
    a = p.parse_args(argv)
    try:
        out = output_dir(a.out, a.update_docs)
    except ValueError as e:
        p.error(str(e))
    if a.report_only:
        from .report import write_report
        print(write_report(out))
        return 0
    meta = run(a.only.split(",") if a.only else None, a.quick, a.out, threads=a.threads,
               update_docs=a.update_docs)
    return 1 if meta["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
