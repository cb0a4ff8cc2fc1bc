"""Benchmarks: throughput of the step, with the time spent in each phase.

``particlesim bench dem --n 65536 --steps 100`` runs the ``cube`` scene (the CUDA particles
sample's lattice) with ``n`` particles. Timings exclude JIT compilation: a warm-up run
compiles everything first. Reported: wall seconds for ``steps`` steps (best of
``repeats``), particle-steps per second, and the per-phase seconds of one profiled run
(the device is synchronised around each phase in that run only).
"""
import json
import os
import platform
import statistics
import time

import numba

from .scene import load_scene
from .simulation import Simulation


def dem_scene(n, grid="sort", hash_kind="linear", precision="float32"):
    """The cube scene with ``n`` particles; the box grows so the lattice always fits."""
    import math
    side = math.ceil(round(n ** (1 / 3), 9))
    r = 1.0 / 64
    half = max(1.0, 1.0 + (side * 2 * r - 2.0) / 2 + 4 * r)
    ov = [f"particles.count={n}", f"collisions.grid='{grid}'", f"collisions.hash='{hash_kind}'",
          f"scene.precision='{precision}'", f"box.lo=[{-half}, {-half}, {-half}]",
          f"box.hi=[{half}, {half}, {half}]"]
    return load_scene("cube", ov)


def bench_dem(n=65536, steps=100, grid="sort", hash_kind="linear", backend="cpu", precision="float32",
              repeats=3, warmup=5):
    """Run the DEM benchmark; returns a dict record (see module docstring)."""
    scene = dem_scene(n, grid, hash_kind, precision)
    t0 = time.perf_counter()
    sim = Simulation(scene, backend=backend, precision=precision)
    sim.step(warmup)
    sim.be.synchronize()
    compile_s = time.perf_counter() - t0
    walls = []
    for _ in range(repeats):
        sim2 = Simulation(scene, backend=backend, precision=precision)
        sim2.be.synchronize()
        t = time.perf_counter()
        sim2.step(steps)
        sim2.be.synchronize()
        walls.append(time.perf_counter() - t)
    prof = Simulation(scene, backend=backend, precision=precision, profile=True)
    prof.step(steps)
    best = min(walls)
    return {
        "case": "dem", "scene": "cube", "n": n, "steps": steps, "backend": backend, "grid": grid,
        "hash": hash_kind, "precision": precision, "integrator": sim.integrator,
        "wall_s_min": best, "wall_s_median": statistics.median(walls),
        "particle_steps_per_s": n * steps / best,
        "phase_s": {k: v for k, v in prof.timer.seconds.items()},
        "compile_and_warmup_s": compile_s,
        "threads": numba.get_num_threads(), "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "simulator": bool(getattr(sim.be.target, "simulator", False)),
        "dt_over_tc": sim.dt_over_tc(),
    }


def format_record(r):
    ph = ", ".join(f"{k} {v * 1e3 / r['steps']:.3f}" for k, v in r["phase_s"].items())
    return (f"dem n={r['n']} steps={r['steps']} backend={r['backend']} grid={r['grid']} "
            f"hash={r['hash']} precision={r['precision']}: {r['wall_s_min']:.3f} s, "
            f"{r['particle_steps_per_s'] / 1e6:.2f} M particle-steps/s "
            f"(threads {r['threads']}); ms/step: {ph}")


def dumps(r):
    return json.dumps(r, indent=2)
