"""The benchmark suite behind ``make bench``: speed against error, cases with known answers.

``python -m particlesim.benchmarks`` runs every case in :data:`suite.CASES`, writes one JSON
line per run to ``docs/data/<case>.jsonl`` and regenerates ``docs/accuracy.md`` with its
plots (``docs/img/*.png``). Options::

    --only harmonic,restitution   run some cases (the report still shows every case on disk)
    --quick                       fewer points (a smoke run, about a third of the time)
    --out DIR                     write DIR/accuracy.md, DIR/data, DIR/img (default: docs)
    --report-only                 redraw the report from the records on disk
    --threads K                   numba threads for the many-particle cases (default 1)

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


def default_out():
    """docs/ of the source tree when run from a checkout, else ./docs."""
    here = Path(__file__).resolve().parents[2]
    return here / "docs" if (here / "setup.cfg").exists() else Path("docs")


def run(cases=None, quick=False, out=None, log=print, threads=1):
    """Run ``cases`` (default all), write the records and regenerate the report; returns the
    run's metadata. ``threads``: numba threads for the many-particle cases (default 1)."""
    from . import suite
    from .report import write_report
    from .suite import CASES
    suite.THREADS["n"] = int(threads)
    out = Path(out or default_out())
    names = list(CASES) if not cases else list(cases)
    unknown = [c for c in names if c not in CASES]
    if unknown:
        raise ValueError(f"unknown benchmark case(s) {unknown}; available: {', '.join(CASES)}")
    meta = {"machine": machine(), "loadavg_before": _load(), "quick": quick, "cases": names, "failures": {},
            "case_s": {}, "threads": int(threads)}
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
    meta["total_s"] = time.perf_counter() - t0
    meta["loadavg_after"] = _load()
    # other jobs on the cores: the one-minute load exceeds what this suite uses
    meta["shared"] = max(meta["loadavg_before"][0], meta["loadavg_after"][0]) > 1.5 * 1.0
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
    p.add_argument("--out")
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--threads", type=int, default=1,
                   help="numba threads for the many-particle cases (default 1: reproducible on shared cores)")
    a = p.parse_args(argv)
    if a.report_only:
        from .report import write_report
        print(write_report(a.out or default_out()))
        return 0
    meta = run(a.only.split(",") if a.only else None, a.quick, a.out, threads=a.threads)
    return 1 if meta["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
