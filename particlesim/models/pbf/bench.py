"""``particlesim bench pbf --n N``: fluid particle-steps per second of a 3-D PBF dam break, and the
work-precision study of the constraint iterations (docs/accuracy.md, docs/performance.md).

The benchmark's block of water is the SPH benchmark's (:func:`particlesim.models.sph.bench.dam_break_block`):
the Martin & Moyce column a x 2a x a with ``n = 2 k^3`` fluid particles (k across; 65,536 at
k = 32) in a tank 4a x 2a x a of boundary particles. The step is the ``pbf_dam_break`` scene's
(1 ms at 16 across) scaled with the spacing (0.5 ms at 32 across: the fastest particle, about
sqrt(2 g 2a), moves about a third of the kernel support a step), fixed. Each step is a
prediction, ``iterations`` x (lambda pass + position pass), the velocity pass (and no
vorticity pass: ``[pbf] vorticity = 0``, as in SPlisHSPlasH's stock PBF). Timings leave out
compilation (a warm-up run first); the best of ``repeats`` runs of ``steps`` steps.
"""
import math
import os
import platform
import statistics
import time

import numba
import numpy as np

from ...scene import load_scene, validate

A = 0.05715   # the column's width a (2.25 in), as in the SPH scenes
SCENE_DT = 1e-3   # pbf_dam_break.toml's step at a / 16


def dam_break_block(n=65536, iterations=4, precision="float32"):
    """The benchmark's scene: ``k = round((n/2)^(1/3))`` particles across the column."""
    k = max(2, int(round((n / 2) ** (1 / 3))))
    dx = A / k
    raw = {"scene": {"model": "pbf", "name": "bench_pbf_dam_break", "dt": SCENE_DT * 16 / k, "precision": precision,
                     "gravity": [0.0, -9.81, 0.0], "check_every": 100},
           "box": {"lo": [0.0, 0.0, 0.0], "hi": [4 * A, 2 * A, A], "boundary": "reflect", "wall_restitution": 0.0},
           "pbf": {"dims": 3, "spacing": dx, "iterations": int(iterations)},
           "fluid": [{"lo": [0.0, 0.0, 0.0], "hi": [A, 2 * A, A]}]}
    return validate(raw, "<bench pbf>")


def _machine():
    return {"threads": numba.get_num_threads(), "cpu_count": os.cpu_count(),
            "machine": platform.processor() or platform.machine(), "load_average": os.getloadavg()}


def bench_pbf(n=65536, steps=20, backend="cpu", precision="float32", repeats=3, iterations=4, warmup=2):
    from ..sph.bench import time_steps
    scene = dam_break_block(n, iterations, precision)
    run, prof, walls, compile_s = time_steps(scene, backend, precision, steps, repeats, warmup)
    best = min(walls)
    nf = run.fluid_count()
    obs = run.observables()
    vl = prof.nlist.stats() if prof.nlist is not None else None
    return {"case": "pbf", "scene": "dam_break (3-D block a x 2a x a)", "iterations": int(iterations), "n_fluid": nf,
            "n_boundary": run.n_boundary, "steps": steps, "dt": scene["scene"]["dt"], "backend": backend,
            "precision": precision, "wall_s_min": best, "wall_s_median": statistics.median(walls),
            "ms_per_step": best / steps * 1e3, "fluid_particle_steps_per_s": nf * steps / best,
            "simulated_s_per_wall_s": steps * scene["scene"]["dt"] / best,
            "density_error_mean": obs["density_error_mean"], "density_error_max": obs["density_error_max"],
            "phase_s": {k: v for k, v in prof.timer.seconds.items() if v > 0},
            "compile_and_warmup_s": compile_s,
            "simulator": bool(getattr(run.be.target, "simulator", False)),
            "neighbours_support": round(4 / 3 * math.pi * (run.support / run.dx) ** 3, 1),
            "verlet_list": vl, **_machine()}


def format_pbf(r):
    ph = ", ".join(f"{k} {v * 1e3 / r['steps']:.2f}" for k, v in r["phase_s"].items())
    vl = r["verlet_list"]
    return (f"pbf dam break n_fluid={r['n_fluid']} (+{r['n_boundary']} boundary) iterations={r['iterations']} "
            f"steps={r['steps']} dt={r['dt']:.3g} backend={r['backend']} precision={r['precision']}: "
            f"{r['wall_s_min']:.3f} s, {r['ms_per_step']:.1f} ms/step, "
            f"{r['fluid_particle_steps_per_s'] / 1e6:.3f} M fluid particle-steps/s (threads {r['threads']}, "
            f"load {r['load_average'][0]:.1f}); density error mean {r['density_error_mean'] * 100:.3f} %, "
            f"max {r['density_error_max'] * 100:.2f} %; ms/step: {ph}"
            + (f"; Verlet list: {vl['builds']} builds in {vl['passes']} passes, "
               f"{vl['mean_candidates']:.1f} candidates" if vl else ""))


def work_precision(iterations=(1, 2, 4, 8), steps=100, every=10, precision="float32", backend="cpu"):
    """The ``pbf_dam_break`` scene at each iteration count: the mean and max density error
    (``max(rho/rho0 - 1, 0)`` over the fluid, sampled every ``every`` steps: the mean of the
    samples' means and the largest max) against the wall time per step (the run's own, after
    a one-step warm-up that compiles)."""
    from ...simulation import Simulation
    rows = []
    for it in iterations:
        sc = load_scene("pbf_dam_break", [f"pbf.iterations={int(it)}", f"scene.precision='{precision}'"])
        sim = Simulation(sc, backend=backend)
        sim.step(1)
        sim.be.synchronize()
        means, maxes, wall = [], [], 0.0
        for _ in range(steps // every):
            t = time.perf_counter()
            sim.step(every)
            sim.be.synchronize()
            wall += time.perf_counter() - t
            o = sim.observables()
            means.append(o["density_error_mean"])
            maxes.append(o["density_error_max"])
        rows.append({"iterations": int(it), "steps": steps, "n_fluid": sim.fluid_count(), "dt": sc["scene"]["dt"],
                     "ms_per_step": wall / (steps // every * every) * 1e3,
                     "density_error_mean": float(np.mean(means)), "density_error_max": float(np.max(maxes)),
                     "front_x_over_a": sim.observables()["front_x"] / A, "leaks": sim.leaks(), **_machine()})
    return rows


def plot_work_precision(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5.5, 4))
    t = [r["ms_per_step"] for r in rows]
    ax.loglog(t, [100 * r["density_error_mean"] for r in rows], "o-", label="mean density error")
    ax.loglog(t, [100 * r["density_error_max"] for r in rows], "s--", label="max density error")
    for r in rows:
        ax.annotate(f"{r['iterations']} it", (r["ms_per_step"], 100 * r["density_error_mean"]),
                    textcoords="offset points", xytext=(4, -12), fontsize=8)
    ax.set_xlabel("wall time per step (ms, CPU)")
    ax.set_ylabel("density error (%)")
    ax.set_title(f"PBF dam break, {rows[0]['n_fluid']} fluid particles, {rows[0]['steps']} steps")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    import argparse
    import json
    p = argparse.ArgumentParser(prog="python -m particlesim.models.pbf.bench")
    p.add_argument("--work-precision", action="store_true", help="the iterations study of pbf_dam_break")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--plot", default=None, help="PNG of the work-precision curve")
    p.add_argument("--json", default=None, help="write the rows here")
    p.add_argument("--out", default=None,
                   help="also write DIR/data/pbf_work_precision.jsonl, the records docs/accuracy.md's PBF "
                        "section is generated from (docs to update the docs)")
    a = p.parse_args(argv)
    if a.work_precision:
        rows = work_precision(steps=a.steps)
        for r in rows:
            print(f"{r['iterations']} iterations: {r['ms_per_step']:.1f} ms/step, density error mean "
                  f"{100 * r['density_error_mean']:.3f} %, max {100 * r['density_error_max']:.2f} % "
                  f"(front {r['front_x_over_a']:.2f} a, leaks {r['leaks']}, load {r['load_average'][0]:.1f})",
                  flush=True)
        if a.json:
            with open(a.json, "w") as f:
                json.dump(rows, f, indent=1)
        if a.out:
            import os
            os.makedirs(os.path.join(a.out, "data"), exist_ok=True)
            with open(os.path.join(a.out, "data", "pbf_work_precision.jsonl"), "w") as f:
                for r in rows:
                    f.write(json.dumps(r) + "\n")
        if a.plot:
            plot_work_precision(rows, a.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
