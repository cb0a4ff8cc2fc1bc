"""The n-body work-precision study of docs/nbody.md: energy error against work for the two
integrators and the two precisions.

``python -m particlesim.models.nbody.study [--out DIR]`` runs

* the Kepler orbit (e = 0.6, Newton's point masses, float64) for ``KEPLER_ORBITS`` periods at
  several steps per period, and records the largest |E - E_0| / |E_0| seen at every step;
* a Plummer sphere (``PLUMMER_N`` bodies, softening ``PLUMMER_EPS``) for one crossing time
  (2 sqrt(2) N-body units) at several dt, in float64, in float32 and in float32 with float64
  accumulation, sampling the energy ``PLUMMER_SAMPLES`` times;

and writes ``DIR/data/nbody_work_precision.jsonl`` and the plot
``DIR/img/nbody_work_precision.png``. The work of a run is counted in force passes (one per
leapfrog step, three per Yoshida step; a pass is N^2 pair terms), which does not depend on the
machine's load; the wall time of every run is recorded beside it (seconds, this process, after a
compiling warm-up), with the load average, so the passes convert to seconds on this machine.
"""
import argparse
import json
import math
import os
import time
from pathlib import Path

import numba

from ...scene import validate
from ...simulation import make_simulation

KEPLER_ORBITS = 10
KEPLER_STEPS = {"leapfrog": (50, 100, 200, 400, 800, 1600), "yoshida4": (25, 50, 100, 200, 400)}
PLUMMER_N = 1024
PLUMMER_EPS = 0.02
PLUMMER_T = 2.0 * math.sqrt(2.0)
PLUMMER_DT = (0.04, 0.02, 0.01, 0.005, 0.0025, 0.00125)
PLUMMER_SAMPLES = 20
#: (precision, accumulate) of the Plummer runs
PLUMMER_PRECISIONS = (("float64", "native"), ("float32", "float64"), ("float32", "native"))


def _scene(nbody, precision, dt):
    return validate({"scene": {"model": "nbody", "name": "nbody-study", "dt": dt, "precision": precision,
                               "seed": 7, "check_every": 10 ** 9, "energy_check": "off"},
                     "box": {"lo": [-4.0] * 3, "hi": [4.0] * 3, "boundary": "open"}, "nbody": nbody},
                    "<nbody study>")


def _passes_per_step(integrator):
    return 1 if integrator == "leapfrog" else 3


def kepler_run(integrator, steps_per_orbit, orbits=KEPLER_ORBITS):
    """dict: the largest relative energy error over ``orbits`` periods of the e = 0.6 orbit."""
    sim = make_simulation(_scene({"init": "kepler", "softening": 0.0, "integrator": integrator}, "float64",
                                 2.0 * math.pi / steps_per_orbit))
    e0 = sim.total_energy()
    worst = 0.0
    t = time.perf_counter()
    for _ in range(steps_per_orbit * orbits):
        sim.step(1)
        worst = max(worst, abs(sim.total_energy() - e0))
    wall = time.perf_counter() - t
    return {"case": "kepler", "integrator": integrator, "precision": "float64", "accumulate": "native",
            "steps_per_unit": steps_per_orbit, "unit": "orbit",
            "passes_per_unit": steps_per_orbit * _passes_per_step(integrator),
            "max_rel_energy_error": worst / abs(e0), "wall_s": wall}


def plummer_run(integrator, dt, precision="float64", accumulate="native", n=PLUMMER_N, eps=PLUMMER_EPS):
    """dict: the largest relative energy error over one crossing time of a Plummer sphere."""
    sim = make_simulation(_scene({"init": "plummer", "count": n, "softening": eps, "integrator": integrator,
                                  "accumulate": accumulate}, precision, dt))
    steps = int(round(PLUMMER_T / dt))
    e0 = sim.total_energy()
    worst = 0.0
    every = max(1, steps // PLUMMER_SAMPLES)
    wall = 0.0
    done = 0
    while done < steps:
        k = min(every, steps - done)
        t = time.perf_counter()
        sim.step(k)
        wall += time.perf_counter() - t
        done += k
        worst = max(worst, abs(sim.total_energy() - e0))
    per = steps / PLUMMER_T
    return {"case": "plummer", "n": n, "softening": eps, "integrator": integrator, "precision": precision,
            "accumulate": accumulate, "dt": dt, "steps_per_unit": per, "unit": "crossing time",
            "passes_per_unit": per * _passes_per_step(integrator),
            "max_rel_energy_error": worst / abs(e0), "wall_s": wall, "wall_s_per_pass":
            wall / (steps * _passes_per_step(integrator))}


def run(quick=False):
    """All the study's records (a list of dicts); ``quick``: the two coarsest settings only."""
    recs = []
    # compile (or load) every kernel set first, so the wall times are the runs'
    for prec, acc in PLUMMER_PRECISIONS:
        plummer_run("yoshida4", 0.5, prec, acc, n=64)
    kepler_run("yoshida4", 10, 1)
    for integ, steps in KEPLER_STEPS.items():
        for s in steps[:2] if quick else steps:
            recs.append(kepler_run(integ, s))
    for prec, acc in PLUMMER_PRECISIONS:
        for integ in ("leapfrog", "yoshida4"):
            for dt in PLUMMER_DT[:2] if quick else PLUMMER_DT:
                recs.append(plummer_run(integ, dt, prec, acc))
    load = os.getloadavg()[0]
    for r in recs:
        r["threads"] = numba.get_num_threads()
        r["load_average_1min"] = load
    return recs


def plot(recs, path):
    """Energy error against force passes per unit time: one panel per case."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    styles = {"leapfrog": "o", "yoshida4": "s"}
    for ax, case, title in ((axes[0], "kepler", f"Kepler e = 0.6, float64, {KEPLER_ORBITS} orbits"),
                            (axes[1], "plummer", f"Plummer N = {PLUMMER_N}, eps = {PLUMMER_EPS}, "
                                                 "one crossing time")):
        groups = {}
        for r in recs:
            if r["case"] == case:
                groups.setdefault((r["integrator"], r["precision"], r["accumulate"]), []).append(r)
        for (integ, prec, acc), rs in sorted(groups.items()):
            rs = sorted(rs, key=lambda r: r["passes_per_unit"])
            label = integ if case == "kepler" else f"{integ} {prec}" + (" (f64 sums)" if acc == "float64" and
                                                                           prec == "float32" else "")
            ax.loglog([r["passes_per_unit"] for r in rs], [r["max_rel_energy_error"] for r in rs],
                      marker=styles[integ], label=label, alpha=0.8 if prec == "float64" else 0.6,
                      linestyle="-" if prec == "float64" else ("--" if acc == "float64" else ":"))
        ax.set_xlabel(f"force passes per {'orbit' if case == 'kepler' else 'crossing time'}")
        ax.set_ylabel("max |E - E0| / |E0|")
        ax.set_title(title, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m particlesim.models.nbody.study", description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="out", help="directory for data/ and img/ (docs to update the docs)")
    ap.add_argument("--quick", action="store_true", help="the two coarsest settings of each series only")
    a = ap.parse_args(argv)
    out = Path(a.out)
    recs = run(a.quick)
    (out / "data").mkdir(parents=True, exist_ok=True)
    with open(out / "data" / "nbody_work_precision.jsonl", "w") as f:
        for r in recs:
            f.write(json.dumps(r) + "\n")
    plot(recs, out / "img" / "nbody_work_precision.png")
    for r in recs:
        print(f"{r['case']:8s} {r['integrator']:9s} {r['precision']} {r['accumulate']:7s} "
              f"{r['passes_per_unit']:8.1f} passes/{r['unit']}: max dE/E {r['max_rel_energy_error']:.3g}, "
              f"{r['wall_s']:.2f} s")


if __name__ == "__main__":
    main()
