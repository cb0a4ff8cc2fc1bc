"""The dam-break study of docs/accuracy.md: the surge front against Martin & Moyce (1952) at
several resolutions in 2-D and 3-D, with the wall time of each run (a work-precision curve).

``python -m particlesim.models.sph.study [--quick]`` writes ``docs/data/sph_dam_break.jsonl``,
the plot ``docs/img/sph_dam_break.png``, and regenerates ``docs/accuracy.md`` (its section is
:func:`particlesim.benchmarks.report.section_sph_dam_break`).
"""
import argparse
import json
from pathlib import Path

import numba
import numpy as np

from ...scene import validate
from ...simulation import Simulation
from . import validation

A = 0.05715  # 2.25 in


def dam_break_scene(dims, res, precision="float64", solver="wcsph"):
    dx = A / res
    raw = {"scene": {"model": "sph", "name": f"dam_break_{dims}d", "dt": 0.002, "precision": precision,
                     "gravity": [0.0, -9.81, 0.0], "check_every": 10},
           "box": {"lo": [0.0, 0.0, 0.0 if dims == 3 else -0.01], "hi": [5 * A, 2.5 * A, A if dims == 3 else 0.01],
                   "boundary": "reflect", "wall_restitution": 0.0},
           "sph": {"dims": dims, "spacing": dx, "solver": solver},
           "fluid": [{"lo": [0.0, 0.0, 0.0], "hi": [A, 2 * A, A]}]}
    return validate(raw, f"<dam break {dims}-D, {res} across>")


def run(cases, out=Path("docs")):
    recs = []
    for dims, res, solver in cases:
        warm = Simulation(dam_break_scene(dims, res, solver=solver))
        warm.step(1)   # compile first: the wall time is the run's
        r = validation.dam_break_front(Simulation(dam_break_scene(dims, res, solver=solver)), t_end=3.05)
        keep = np.linspace(0, len(r["T"]) - 1, min(len(r["T"]), 60)).astype(int)
        rec = {"case": "sph_dam_break", "dims": dims, "particles_across": res, "solver": solver,
               "n_fluid": r["fluid"], "max_error": r["max_error"], "max_error_shifted": r["max_error_shifted"],
               "error": r["error"], "error_shifted": r["error_shifted"], "T_exp": r["T_exp"], "Z_exp": r["Z_exp"],
               "wall_s": r["wall_s"], "threads": numba.get_num_threads(), "precision": "float64",
               "T": [r["T"][k] for k in keep], "Z": [r["Z"][k] for k in keep]}
        print(f"{dims}-D {solver} {res} across ({r['fluid']} fluid): max error {100 * r['max_error']:.1f} % "
              f"(shifted {100 * r['max_error_shifted']:.1f} %), {r['wall_s']:.1f} s", flush=True)
        recs.append(rec)
    data = out / "data" / "sph_dam_break.jsonl"
    data.parent.mkdir(parents=True, exist_ok=True)
    data.write_text("".join(json.dumps(r) + "\n" for r in recs))
    from ...benchmarks.report import write_report
    write_report(out)
    return recs


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--quick", action="store_true", help="2-D only, two resolutions")
    p.add_argument("--out", default="docs")
    a = p.parse_args(argv)
    if a.quick:
        cases = [(2, 12, "wcsph"), (2, 25, "wcsph")]
    else:
        cases = [(2, r, "wcsph") for r in (8, 12, 16, 25, 32, 40)] + [(2, 25, "mueller")] + \
                [(3, r, "wcsph") for r in (8, 12, 16)]
    run(cases, Path(a.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
