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


def dem_scene(n, grid="sort", hash_kind="linear", precision="float32", skin=0.0):
    """The cube scene with ``n`` particles; the box grows so the lattice always fits.
    ``skin``: the contact pass's Verlet list skin (0: the 27-cell loop at every pass)."""
    import math
    side = math.ceil(round(n ** (1 / 3), 9))
    r = 1.0 / 64
    half = max(1.0, 1.0 + (side * 2 * r - 2.0) / 2 + 4 * r)
    ov = [f"particles.count={n}", f"collisions.grid='{grid}'", f"collisions.hash='{hash_kind}'",
          f"scene.precision='{precision}'", f"box.lo=[{-half}, {-half}, {-half}]",
          f"box.hi=[{half}, {half}, {half}]", f"collisions.skin={float(skin or 0.0)}"]
    return load_scene("cube", ov)


def _time_fresh_runs(make, steps, repeats, warmup):
    """Time ``steps`` steps of ``repeats`` fresh simulations ``make()`` (from the same start).

    A first simulation runs ``warmup`` steps to compile the kernels (that time is returned
    apart); a last one, ``make(profile=True)``, runs the steps once more for the per-phase
    times. Returns ``(warmed simulation, compile seconds, wall seconds per repeat, profiled)``.
    """
    t0 = time.perf_counter()
    sim = make()
    sim.step(warmup)
    sim.be.synchronize()
    compile_s = time.perf_counter() - t0
    walls = []
    for _ in range(repeats):
        run = make()
        run.be.synchronize()
        t = time.perf_counter()
        run.step(steps)
        run.be.synchronize()
        walls.append(time.perf_counter() - t)
    prof = make(profile=True)
    prof.step(steps)
    return sim, compile_s, walls, prof


def bench_dem(n=65536, steps=100, grid="sort", hash_kind="linear", backend="cpu", precision="float32",
              repeats=3, warmup=5, skin=0.0):
    """Run the DEM benchmark; returns a dict record (see module docstring)."""
    scene = dem_scene(n, grid, hash_kind, precision, skin)
    sim, compile_s, walls, prof = _time_fresh_runs(
        lambda **kw: Simulation(scene, backend=backend, precision=precision, **kw), steps, repeats, warmup)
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
        "skin": float(skin or 0.0), "verlet_list": prof.nlist.stats() if prof.nlist is not None else None,
        "threading": _thread_summary(),
    }


def _thread_summary():
    from . import thread_summary
    return thread_summary()


def format_record(r):
    ph = ", ".join(f"{k} {v * 1e3 / r['steps']:.3f}" for k, v in r["phase_s"].items())
    return (f"dem n={r['n']} steps={r['steps']} backend={r['backend']} grid={r['grid']} "
            f"hash={r['hash']} precision={r['precision']}: {r['wall_s_min']:.3f} s, "
            f"{r['particle_steps_per_s'] / 1e6:.2f} M particle-steps/s "
            f"({r.get('threading') or 'threads %d' % r['threads']}); ms/step: {ph}"
            + (f"; Verlet list skin {r['skin']:g}{' (half)' if r['verlet_list'].get('half') else ''}: "
               f"{r['verlet_list']['builds']} builds in "
               f"{r['verlet_list']['passes']} passes, {r['verlet_list']['mean_candidates']:.1f} candidates"
               if r.get("verlet_list") else ""))


def dumps(r):
    return json.dumps(r, indent=2)


# -- Reeves fountain (issue 3) ---------------------------------------------------------------

def fountain_scene(n=1_000_000, precision="float32", lifetime=0.5):
    """The ``fountain`` scene with an emission rate that keeps about ``n`` particles alive:
    births per step = n dt / lifetime (lifetime mean ``lifetime``, spread 20 %)."""
    import tomllib
    from importlib import resources
    from .scene import validate
    text = (resources.files("particlesim") / "scenes" / "fountain.toml").read_text()
    raw = tomllib.loads(text)
    dt = raw["scene"]["dt"]
    rate = n * dt / lifetime
    em = raw["emitters"][0]
    em.update(rate_mean=rate, rate_variance=0.1 * rate, lifetime_mean=lifetime, lifetime_spread=0.2 * lifetime)
    raw["scene"]["precision"] = precision
    raw["attributes"]["capacity"] = int(1.3 * n) + 1024
    return validate(raw, "<bench fountain>", text)


def bench_fountain(n=1_000_000, steps=50, backend="cpu", precision="float32", repeats=3, lifetime=0.5):
    """Reeves fountain at ~``n`` live particles: emission, dynamics, death and compaction per step.

    Fills the fountain to its steady state first (one lifetime and a bit), then times
    ``repeats`` runs of ``steps`` steps on the same simulation; particle-steps are the live
    counts summed over the timed steps. One more run is profiled per phase.
    """
    import numpy as np
    from .models.reeves import ReevesSimulation
    scene = fountain_scene(n, precision, lifetime)
    t0 = time.perf_counter()
    sim = ReevesSimulation(scene, backend=backend, precision=precision)
    sim.step(3)
    sim.be.synchronize()
    compile_s = time.perf_counter() - t0
    fill = int(1.45 * lifetime / sim.dt) + 5
    sim.step(fill)
    sim.be.synchronize()
    walls, rates, lives = [], [], []
    for _ in range(repeats):
        work = 0
        t = time.perf_counter()
        for _ in range(steps):
            sim.step(1)
            work += sim.n
        sim.be.synchronize()
        w = time.perf_counter() - t
        walls.append(w)
        rates.append(work / w)
        lives.append(work / steps)
    sim.timer.enabled = True
    sim.timer.reset()
    sim.step(steps)
    sim.timer.enabled = False
    best = int(np.argmin(walls))
    return {
        "case": "fountain", "scene": "fountain", "n_target": n, "n_live_mean": lives[best], "steps": steps,
        "backend": backend, "precision": precision, "lifetime": lifetime,
        "births_per_step": sim.last["births"], "deaths_per_step": sim.last["deaths"],
        "wall_s_min": walls[best], "wall_s_median": statistics.median(walls),
        "particle_steps_per_s": rates[best],
        "phase_s": {k: v for k, v in sim.timer.seconds.items() if v > 0},
        "compile_and_warmup_s": compile_s,
        "threads": numba.get_num_threads(), "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "simulator": bool(getattr(sim.be.target, "simulator", False)),
        "bytes_per_particle": int(sim.state.nbytes_per_particle()),
    }


def format_fountain(r):
    ph = ", ".join(f"{k} {v * 1e3 / r['steps']:.2f}" for k, v in r["phase_s"].items())
    return (f"fountain n_live={r['n_live_mean']:.0f} steps={r['steps']} backend={r['backend']} "
            f"precision={r['precision']}: {r['wall_s_min']:.3f} s, "
            f"{r['particle_steps_per_s'] / 1e6:.2f} M particle-steps/s (threads {r['threads']}, "
            f"{r['births_per_step']} births/step); ms/step: {ph}")


# -- boids (issue 4) -----------------------------------------------------------------------

def boids_scene(n=65536, precision="float32", grid="sort", hash_kind="linear", rules="reynolds", skin=None):
    """The ``flock`` scene (or ``vicsek``) with ``n`` boids at the scene's own density: the box
    grows with n (x, y, and for flock z), the obstacles stay where they are. ``skin``: the
    Verlet list's (None: the scene's default; 0: the 27-cell loop at every step)."""
    name = "flock" if rules == "reynolds" else "vicsek"
    base = load_scene(name)
    lo, hi = base["box"]["lo"], base["box"]["hi"]
    n0 = base["particles"]["count"]
    if rules == "reynolds":
        f = (n / n0) ** (1 / 3)
        lo, hi = lo * f, hi * f
    else:
        f = (n / n0) ** 0.5
        lo, hi = lo * [f, f, 1], hi * [f, f, 1]
    ov = [f"particles.count={n}", f"scene.precision='{precision}'", f"boids.grid='{grid}'",
          f"boids.hash='{hash_kind}'", f"box.lo={list(map(float, lo))}", f"box.hi={list(map(float, hi))}"]
    if skin is not None:
        ov.append(f"boids.skin={float(skin)}")
    return load_scene(name, ov)


def bench_boids(n=65536, steps=100, grid="sort", hash_kind="linear", backend="cpu", precision="float32",
                repeats=3, warmup=5, rules="reynolds", skin=None):
    """Boid-steps per second of the ``flock`` scene (random start) at ``n`` boids."""
    from .models.boids import BoidsSimulation
    scene = boids_scene(n, precision, grid, hash_kind, rules, skin)
    sim, compile_s, walls, prof = _time_fresh_runs(
        lambda **kw: BoidsSimulation(scene, backend=backend, precision=precision, **kw), steps, repeats, warmup)
    vl = prof.nlist.stats() if prof.nlist is not None else None  # before the observables' pass
    obs = prof.observables()
    best = min(walls)
    return {
        "case": "boids", "scene": scene.name, "rules": rules, "n": n, "steps": steps, "backend": backend,
        "grid": grid, "hash": hash_kind, "precision": precision, "cutoff": sim.cutoff,
        "box": [list(map(float, scene["box"]["lo"])), list(map(float, scene["box"]["hi"]))],
        "wall_s_min": best, "wall_s_median": statistics.median(walls),
        "particle_steps_per_s": n * steps / best,
        "phase_s": {k: v for k, v in prof.timer.seconds.items() if v > 0},
        "compile_and_warmup_s": compile_s,
        "threads": numba.get_num_threads(), "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "simulator": bool(getattr(sim.be.target, "simulator", False)),
        "polarisation_after": obs["polarisation"], "nn_mean_after": obs["nn_mean"],
        "skin": prof.skin, "x_split": prof.grid.x_split,
        # the profiled run's list: builds over its steps, candidates at its last build
        "verlet_list": vl,
    }


def format_boids(r):
    ph = ", ".join(f"{k} {v * 1e3 / r['steps']:.3f}" for k, v in r["phase_s"].items())
    return (f"boids ({r['rules']}) n={r['n']} steps={r['steps']} backend={r['backend']} grid={r['grid']} "
            f"hash={r['hash']} precision={r['precision']}: {r['wall_s_min']:.3f} s, "
            f"{r['particle_steps_per_s'] / 1e6:.2f} M boid-steps/s (threads {r['threads']}); ms/step: {ph}"
            + (f"; Verlet list skin {r['skin']:g}: {r['verlet_list']['builds']} builds in "
               f"{r['verlet_list']['passes']} passes, {r['verlet_list']['mean_candidates']:.1f} candidates/boid"
               if r["verlet_list"] else "; no Verlet list (skin 0)"))
