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


def dem_scene(n, grid="sort", hash_kind="linear", precision="float32", skin=None):
    """The cube scene with ``n`` particles; the box grows so the lattice always fits.
    ``skin``: the contact pass's Verlet list skin (None: the model's default, ``"auto"``;
    0: the 27-cell loop at every pass)."""
    import math
    side = math.ceil(round(n ** (1 / 3), 9))
    r = 1.0 / 64
    half = max(1.0, 1.0 + (side * 2 * r - 2.0) / 2 + 4 * r)
    ov = [f"particles.count={n}", f"collisions.grid='{grid}'", f"collisions.hash='{hash_kind}'",
          f"scene.precision='{precision}'", f"box.lo=[{-half}, {-half}, {-half}]",
          f"box.hi=[{half}, {half}, {half}]"] + ([] if skin is None else [f"collisions.skin={float(skin)}"])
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
              repeats=3, warmup=5, skin=None):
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
        "skin": prof.nlist.skin if prof.nlist is not None else 0.0, "skin_choice": getattr(prof, "skin_choice", None),
        "verlet_list": prof.nlist.stats() if prof.nlist is not None else None,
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


# -- position-based dynamics: cloth and rope (issue 16) ------------------------------------------

def pbd_scene(n=65536, body="cloth", precision="float32", iterations=10, self_collision=True):
    """The ``cloth`` (or ``rope``) scene grown to about ``n`` particles at the scene's own link
    length, so each particle sees the dynamics of the shipped scene.

    Cloth: a ``k x k`` sheet, ``k = round(sqrt(n))`` (256 x 256 at n = 65536); the sheet, the
    sphere under it and the box are the scene's scaled by ``(k - 1) / 31`` (the scene's sheet
    is 32 x 32 over 1 m). Rope: ``n`` particles with the scene's 5 cm links, the pins 0.8 of the
    rope's length apart; the box grows along x only (the rope comes to lie on the floor of the
    scene's 1.5 m-high box: the grid's cell table grows with the box volume, and a box that
    held the whole catenary of a long rope would need some 10^7-10^8 cells).
    """
    if body not in ("cloth", "rope"):
        raise ValueError(f"bench pbd: body must be 'cloth' or 'rope', got {body!r}")
    base = load_scene(body)
    ov = [f"scene.precision='{precision}'", f"pbd.iterations={int(iterations)}",
          f"pbd.self_collision={'true' if self_collision else 'false'}"]
    if body == "cloth":
        k = max(2, int(round(n ** 0.5)))
        f = (k - 1) / (base["pbd"]["nu"] - 1)
        scaled = lambda a: [float(v) * f for v in a]  # noqa: E731
        ov += [f"pbd.nu={k}", f"pbd.nv={k}", f"pbd.pins=[0, {k - 1}]",
               f"pbd.spheres=[{scaled(base['pbd']['spheres'][0])}]", f"pbd.origin={scaled(base['pbd']['origin'])}",
               f"pbd.u={scaled(base['pbd']['u'])}", f"pbd.v={scaled(base['pbd']['v'])}",
               f"box.lo={scaled(base['box']['lo'])}", f"box.hi={scaled(base['box']['hi'])}"]
    else:
        n = max(3, int(n))
        link = float(base["pbd"]["length"]) / (base["pbd"]["count"] - 1)
        length = link * (n - 1)
        half = 0.4 * length
        lo, hi = [float(v) for v in base["box"]["lo"]], [float(v) for v in base["box"]["hi"]]
        ov += [f"pbd.count={n}", f"pbd.length={length}", f"pbd.start=[{-half}, 0.0, 0.0]",
               f"pbd.end=[{half}, 0.0, 0.0]", f"box.lo=[{-half - 0.2}, {lo[1]}, {lo[2]}]",
               f"box.hi=[{half + 0.2}, {hi[1]}, {hi[2]}]"]
    return load_scene(body, ov)


def bench_pbd(n=65536, steps=20, body="cloth", backend="cpu", precision="float32", repeats=3, iterations=10,
              self_collision=True, warmup=2):
    """Particle-steps and bond projections per second of :func:`pbd_scene` (best of ``repeats``
    runs of ``steps`` steps from the start, after one untimed step and a compiling warm-up).

    A bond projection is one distance constraint (structural, shear or bending) projected once in
    one Jacobi iteration, counted once per bond (both ends compute it, each applying its half);
    contacts (particle-particle, sphere, walls) are extra work not in that count.
    """
    import numpy as np
    from .models.sph.bench import time_steps
    scene = pbd_scene(n, body, precision, iterations, self_collision)
    run, prof, walls, compile_s = time_steps(scene, backend, precision, steps, repeats, warmup)
    best = min(walls)
    bonds = int(np.count_nonzero(run.state.to_host(("pbd_bond",))["pbd_bond"] >= 0)) // 2
    count = int(run.state.n)
    obs = run.observables()
    return {
        "case": "pbd", "body": body, "n": count, "bonds": bonds, "iterations": int(iterations),
        "self_collision": bool(self_collision), "steps": steps, "dt": float(scene["scene"]["dt"]),
        "backend": backend, "precision": precision,
        "shape": ([int(scene["pbd"]["nu"]), int(scene["pbd"]["nv"])] if body == "cloth" else [count]),
        "wall_s_min": best, "wall_s_median": statistics.median(walls), "ms_per_step": best / steps * 1e3,
        "particle_steps_per_s": count * steps / best,
        "bond_projections_per_s": bonds * iterations * steps / best,
        "strain_max_after": obs.get("strain_max"),
        "phase_s": {k: v for k, v in prof.timer.seconds.items() if v > 0},
        "compile_and_warmup_s": compile_s,
        "threads": numba.get_num_threads(), "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(), "load_average": os.getloadavg(),
        "simulator": bool(getattr(run.be.target, "simulator", False)),
    }


def format_pbd(r):
    ph = ", ".join(f"{k} {v * 1e3 / r['steps']:.2f}" for k, v in r["phase_s"].items())
    shape = " x ".join(map(str, r["shape"]))
    return (f"pbd {r['body']} {shape} ({r['n']} particles, {r['bonds']} bonds) iterations={r['iterations']} "
            f"contacts={'on' if r['self_collision'] else 'off'} steps={r['steps']} backend={r['backend']} "
            f"precision={r['precision']}: {r['wall_s_min']:.3f} s, {r['ms_per_step']:.1f} ms/step, "
            f"{r['particle_steps_per_s'] / 1e6:.3f} M particle-steps/s, "
            f"{r['bond_projections_per_s'] / 1e6:.2f} M bond projections/s (threads {r['threads']}, "
            f"load {r['load_average'][0]:.1f}); ms/step: {ph}")
