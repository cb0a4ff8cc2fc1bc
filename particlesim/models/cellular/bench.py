"""Benchmark of cellular growth: cell-steps per second while the cells divide, and memory per cell.

``python -m particlesim.models.cellular.bench --n 100000 [--steps 50]``

A hexagonal disc of about ``n`` cells with the ``cellular_sheet`` rules, whose rim cells
divide every cool-down. (A ring of the ``cellular_line`` scene is no benchmark at large n:
its box, and the uniform grid's cell table with it, grows as n^2.) A small run first compiles the
kernels (its time is reported apart). Reported: cells at the start and the end, wall seconds,
cell-steps per second (the sum over steps of the live count, over the wall time), the seconds
per phase of a profiled rerun, and the memory per cell: NumPy allocations traced by
``tracemalloc`` over the run (state, spare arrays of the compaction, grid and sort buffers),
at the end, over the final count; on CUDA the device arrays are not traced.
"""
import argparse
import json
import math
import os
import platform
import time
import tracemalloc

import numba

from ...scene import load_scene
from ...simulation import Simulation


def bench_scene(n, precision="float32"):
    """The built-in ``cellular_sheet`` scene with a disc of about ``n`` first cells (the box
    grows with it: 1.6 disc radii in x and y, 80 d high), allowed to grow to ``2 n``."""
    radius = math.sqrt(n * math.sqrt(3) / 2 / math.pi)
    half = radius * 1.6 + 10
    ov = [f"cellular.init_radius={radius:.6f}", f"box.lo=[{-half}, {-half}, -40.0]", f"box.hi=[{half}, {half}, 40.0]",
          f"cellular.max_cells={2 * int(n)}", f"scene.precision='{precision}'", "cellular.cooldown=0.5"]
    return load_scene("cellular_sheet", ov)


def run(n=100000, steps=50, backend="cpu", precision="float32"):
    t0 = time.perf_counter()
    warm = Simulation(bench_scene(200, precision), backend=backend)
    warm.step(8)
    compile_s = time.perf_counter() - t0
    tracemalloc.start()
    sim = Simulation(bench_scene(n, precision), backend=backend)
    n0 = sim.n
    # the first cells wait out the cool-down: run it once untimed so every timed step can divide
    sim.step(int(math.ceil(sim.scene["cellular"]["cooldown"] / sim.dt)))
    sim.be.synchronize()
    n1 = sim.n
    cell_steps = 0
    t = time.perf_counter()
    for _ in range(steps):
        cell_steps += sim.n
        sim.step(1)
    sim.be.synchronize()
    wall = time.perf_counter() - t
    traced, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    prof = Simulation(bench_scene(n, precision), backend=backend, profile=True)
    prof.step(int(math.ceil(prof.scene["cellular"]["cooldown"] / prof.dt)))
    prof.timer.reset()
    prof.step(steps)
    phases = {k: v for k, v in prof.timer.seconds.items() if v > 0}
    return {"model": "cellular", "scene": "cellular_sheet", "backend": backend, "precision": precision,
            "threads": numba.get_num_threads(), "cells_start": n0, "cells_timed_start": n1, "cells_end": sim.n,
            "steps": steps, "wall_s": wall, "cell_steps_per_s": cell_steps / wall,
            "bytes_per_cell": traced / sim.n, "peak_bytes_per_cell": peak / sim.n,
            "state_bytes_per_slot": int(sim.state.nbytes_per_particle()), "capacity": sim.state.capacity,
            "compile_s": compile_s, "phases_s": phases, "cpu": platform.processor() or platform.machine(),
            "load_average": os.getloadavg()}


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m particlesim.models.cellular.bench",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=100000, help="first cells (about)")
    ap.add_argument("--steps", type=int, default=50, help="timed steps")
    ap.add_argument("--backend", choices=("cpu", "cuda"), default="cpu")
    ap.add_argument("--precision", choices=("float32", "float64"), default="float32")
    ap.add_argument("--json", action="store_true", help="print the record as JSON")
    a = ap.parse_args(argv)
    if a.n < 1 or a.steps < 1:
        ap.error("--n and --steps must be positive")
    rec = run(a.n, a.steps, a.backend, a.precision)
    if a.json:
        print(json.dumps(rec))
        return 0
    print(f"{rec['scene']} on {rec['backend']} ({rec['precision']}, {rec['threads']} threads): "
          f"{rec['cells_timed_start']} -> {rec['cells_end']} cells in {rec['steps']} steps, "
          f"{rec['wall_s']:.3f} s, {rec['cell_steps_per_s']:.4g} cell-steps/s")
    print(f"memory: {rec['bytes_per_cell']:.0f} bytes per cell traced at the end (peak "
          f"{rec['peak_bytes_per_cell']:.0f}); state {rec['state_bytes_per_slot']} bytes per slot, capacity "
          f"{rec['capacity']}")
    if rec["phases_s"]:
        print("phases (s): " + ", ".join(f"{k} {v:.3f}" for k, v in rec["phases_s"].items()))
    print(f"compile {rec['compile_s']:.1f} s; load average {rec['load_average'][0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
