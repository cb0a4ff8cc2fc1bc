"""``particlesim bench sph --n N``: fluid particle-steps per second of a 3-D dam break.

The block of water is the Martin & Moyce column a x 2a x a with ``n = 2 k^3`` fluid particles
(k across; 65,536 at k = 32) in a tank 4a x 2a x a of boundary particles; the step is the one
stable step of the scene (CFL 0.3 at c0 + v_max, c0 = 10 v_max, v_max = sqrt(2 g 2a)), fixed, so each step is one SPH
step (one density and one force pass for WCSPH, as SPlisHSPlasH's WCSPH takes). Timings leave
out compilation (a warm-up run first); the best of ``repeats`` runs of ``steps`` steps.
"""
import math
import os
import platform
import statistics
import time

import numba

from ...scene import validate


def dam_break_block(n=65536, solver="wcsph", precision="float32", kernel="cubic"):
    """The benchmark's scene: ``k = round((n/2)^(1/3))`` particles across the column."""
    from .model import expected_speed, time_step_limit
    k = max(2, int(round((n / 2) ** (1 / 3))))
    a = 0.05715
    dx = a / k
    raw = {"scene": {"model": "sph", "name": "bench_dam_break", "dt": 1e-4, "precision": precision,
                     "gravity": [0.0, -9.81, 0.0], "check_every": 100},
           "box": {"lo": [0.0, 0.0, 0.0], "hi": [4 * a, 2 * a, a], "boundary": "reflect", "wall_restitution": 0.0},
           "sph": {"solver": solver, "dims": 3, "spacing": dx, "kernel": kernel},
           "fluid": [{"lo": [0.0, 0.0, 0.0], "hi": [a, 2 * a, a]}]}
    sc = validate(raw, "<bench sph>")
    dt = time_step_limit(sc, expected_speed(sc), 9.81)   # stable for the whole run
    raw["scene"]["dt"] = float(dt)
    raw["sph"]["adaptive_dt"] = False
    return validate(raw, "<bench sph>")


def time_steps(scene, backend, precision, steps, repeats, warmup):
    """Time ``steps`` steps of ``scene`` ``repeats`` times, each on a fresh simulation after one
    untimed step (the first list build is part of the set-up), after a compiling warm-up of
    ``warmup`` steps; then a profiled run of the same steps. Returns ``(run, prof, walls,
    compile_s)``: the last timed simulation, the profiled one, the wall seconds of each repeat and
    the seconds of the warm-up. Shared by the SPH and PBF benchmarks."""
    from ...simulation import Simulation
    t0 = time.perf_counter()
    sim = Simulation(scene, backend=backend, precision=precision)
    sim.step(warmup)
    sim.be.synchronize()
    compile_s = time.perf_counter() - t0
    walls = []
    for _ in range(repeats):
        run = Simulation(scene, backend=backend, precision=precision)
        run.step(1)   # the first list build is part of the set-up
        run.be.synchronize()
        t = time.perf_counter()
        run.step(steps)
        run.be.synchronize()
        walls.append(time.perf_counter() - t)
    prof = Simulation(scene, backend=backend, precision=precision, profile=True)
    prof.step(1)
    prof.timer.reset()
    prof.step(steps)
    return run, prof, walls, compile_s


def bench_sph(n=65536, steps=20, backend="cpu", precision="float32", repeats=3, solver="wcsph", warmup=3):
    scene = dam_break_block(n, solver, precision)
    run, prof, walls, compile_s = time_steps(scene, backend, precision, steps, repeats, warmup)
    best = min(walls)
    nf = run.fluid_count()
    vl = prof.nlist.stats() if prof.nlist is not None else None
    return {"case": "sph", "solver": solver, "scene": "dam_break (3-D block a x 2a x a)", "n_fluid": nf,
            "n_boundary": run.n_boundary, "steps": steps, "dt": scene["scene"]["dt"], "backend": backend,
            "precision": precision, "wall_s_min": best, "wall_s_median": statistics.median(walls),
            "fluid_particle_steps_per_s": nf * steps / best,
            "phase_s": {k: v for k, v in prof.timer.seconds.items() if v > 0},
            "compile_and_warmup_s": compile_s, "threads": numba.get_num_threads(), "cpu_count": os.cpu_count(),
            "machine": platform.processor() or platform.machine(),
            "simulator": bool(getattr(run.be.target, "simulator", False)),
            "neighbours_support": round(4 / 3 * math.pi * (run.support / run.dx) ** 3, 1),
            "verlet_list": vl}


def format_sph(r):
    ph = ", ".join(f"{k} {v * 1e3 / r['steps']:.2f}" for k, v in r["phase_s"].items())
    vl = r["verlet_list"]
    return (f"sph ({r['solver']}) dam break n_fluid={r['n_fluid']} (+{r['n_boundary']} boundary) steps={r['steps']} "
            f"backend={r['backend']} precision={r['precision']}: {r['wall_s_min']:.3f} s, "
            f"{r['fluid_particle_steps_per_s'] / 1e6:.2f} M fluid particle-steps/s (threads {r['threads']}); "
            f"ms/step: {ph}"
            + (f"; Verlet list: {vl['builds']} builds in {vl['passes']} passes, "
               f"{vl['mean_candidates']:.1f} candidates" if vl else ""))
