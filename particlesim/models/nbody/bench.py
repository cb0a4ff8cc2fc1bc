"""Benchmark of the all-pairs force pass: ``python -m particlesim.models.nbody.bench --n 65536``.

Times one field pass (acceleration and potential of every body from every other) of a
Plummer sphere, best of ``--repeat``, after a warm-up pass that compiles the kernels, and
reports interactions per second (n^2 per pass, the self pair included, as the CUDA sample
counts them) and GFLOP/s by the convention of 20 flops per interaction (GPU Gems 3 ch. 31;
30 for float64 is also printed). Threads: ``NUMBA_NUM_THREADS`` (or ``--threads``).
"""
import argparse
import json
import time

import numba

from ...scene import validate


def make_model(n, precision="float32", backend="cpu", accumulate="native", softening=0.01):
    """A Plummer-sphere n-body model of n bodies, ready for :func:`time_pass`."""
    from ...simulation import make_simulation
    sc = validate({"scene": {"model": "nbody", "name": "nbody-bench", "dt": 0.001, "precision": precision,
                             "seed": 1},
                   "box": {"lo": [-4.0] * 3, "hi": [4.0] * 3, "boundary": "open"},
                   "nbody": {"init": "plummer", "count": n, "softening": softening, "accumulate": accumulate}},
                  "<nbody bench>")
    return make_simulation(sc, backend=backend)


def time_pass(sim, repeat=3):
    """Seconds of the fastest of ``repeat`` field passes (the first, compiling, pass not counted)."""
    sim.field("bench")
    sim.be.synchronize()
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        sim.field("bench")
        sim.be.synchronize()
        best = min(best, time.perf_counter() - t)
    return best


def run(n, precision="float32", backend="cpu", accumulate="native", repeat=3):
    """dict of the measurement (n, seconds per pass, G interactions/s, GFLOP/s, threads)."""
    sim = make_model(n, precision, backend, accumulate)
    s = time_pass(sim, repeat)
    inter = float(n) * n / s
    flops = 20 if precision == "float32" else 30
    return {"n": n, "precision": precision, "accumulate": accumulate, "backend": backend,
            "threads": numba.get_num_threads(), "seconds_per_pass": s,
            "g_interactions_per_s": inter / 1e9, "gflops": inter * flops / 1e9, "flops_per_interaction": flops}


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m particlesim.models.nbody.bench", description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=65536)
    ap.add_argument("--precision", choices=("float32", "float64"), default="float32")
    ap.add_argument("--accumulate", choices=("native", "float64"), default="native")
    ap.add_argument("--backend", choices=("cpu", "cuda"), default="cpu")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    a = ap.parse_args(argv)
    if a.threads:
        numba.set_num_threads(a.threads)
    r = run(a.n, a.precision, a.backend, a.accumulate, a.repeat)
    if a.json:
        print(json.dumps(r))
    else:
        print(f"nbody {r['backend']} {r['precision']} (accumulate {r['accumulate']}) N = {r['n']}, "
              f"{r['threads']} threads: {r['seconds_per_pass'] * 1e3:.2f} ms per pass (best of {a.repeat}), "
              f"{r['g_interactions_per_s']:.3f} G interactions/s, {r['gflops']:.1f} GFLOP/s "
              f"({r['flops_per_interaction']} flops per interaction)")


if __name__ == "__main__":
    main()
