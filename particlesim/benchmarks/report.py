"""The work-precision report ``OUT/accuracy.md`` and its plots (``OUT/img/*.png``), regenerated
from the records in ``OUT/data/`` (OUT: ``out/bench`` by default, ``docs`` with ``--update-docs``;
see :mod:`particlesim.benchmarks`)."""
import json
import math
from pathlib import Path

import numpy as np

from .common import loglog_slope, read_records

MARKERS = {"euler": "o", "symplectic-euler": "s", "velocity-verlet": "^"}
COLORS = {"euler": "C0", "symplectic-euler": "C1", "velocity-verlet": "C2"}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plt.rcParams.update({"figure.dpi": 110, "font.size": 9, "axes.grid": True, "grid.alpha": 0.3,
                         "lines.markersize": 5})
    return plt


def _fmt(x, digits=3):
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    if x == 0:
        return "0"
    if not math.isfinite(x):
        return str(x)
    a = abs(x)
    if a >= 1e4 or a < 1e-3:
        return f"{x:.{digits - 1}e}"
    return f"{x:.{digits}g}"


def _ms(x):
    return "-" if x is None else f"{1e3 * x:.3g}"


def _minor_labels(axis, lim):
    """Log axes: label the decades; on axes spanning under two decades also 2x and 5x (short
    labels that do not overlap), else nothing between decades."""
    from matplotlib.ticker import FuncFormatter, NullFormatter
    lo, hi = sorted(lim)
    if lo <= 0 or math.log10(hi / lo) >= 2:
        axis.set_minor_formatter(NullFormatter())
        return

    def fmt(v, _):
        e = math.floor(math.log10(v) + 1e-9)
        m = round(v / 10 ** e)
        if m not in (2, 5):
            return ""
        return f"{v:g}" if -2 <= e <= 3 else f"{m}e{e}"
    axis.set_minor_formatter(FuncFormatter(fmt))


def _save(fig, out, name):
    for a in fig.axes:
        if a.get_xscale() == "log":
            _minor_labels(a.xaxis, a.get_xlim())
        if a.get_yscale() == "log":
            _minor_labels(a.yaxis, a.get_ylim())
    p = Path(out) / "img" / name
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, bbox_inches="tight")
    return f"img/{name}"


# -- sections ---------------------------------------------------------------------------------

def section_harmonic(out):
    recs = read_records(out, "harmonic")
    if not recs:
        return ""
    plt = _plt()
    pts = [r for r in recs if "series" not in r["params"]]
    ser = [r for r in recs if r["params"].get("series") == "energy"]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    rows = []
    for m in MARKERS:
        rs = sorted([r for r in pts if r["method"] == m], key=lambda r: -r["params"]["dt"])
        if not rs:
            continue
        dt = np.array([r["params"]["omega_dt"] for r in rs])
        err = np.array([r["error"] for r in rs])
        wall = np.array([r["wall_s_min"] for r in rs])
        slope = loglog_slope(dt[-3:], err[-3:])
        ratios = err[:-1] / err[1:]
        ax[0].loglog(dt, err, marker=MARKERS[m], color=COLORS[m], label=f"{m} (slope {slope:.2f})")
        ax[1].loglog(wall, err, marker=MARKERS[m], color=COLORS[m], label=m)
        rows.append((m, slope, ratios, rs))
    spp_e = "?"
    for r in ser:
        m = r["method"]
        ax[2].semilogy(r["t_periods"], np.abs(r["energy_rel_change"]), marker=MARKERS.get(m, "."), color=COLORS.get(m),
                       markevery=24, lw=0.8, label=m)
        spp_e, per_e = r["params"]["steps_per_period"], r["t_periods"][-1]
    ax[0].set(xlabel="omega dt", ylabel="phase-space error / x0", title="order: error against dt")
    ax[1].set(xlabel="wall seconds (min of 3, after JIT warm-up)", ylabel="phase-space error / x0",
              title="work-precision")
    ax[2].set(xlabel=f"time (periods), {spp_e} steps per period", ylabel="|E(t)/E0 - 1|", title="energy drift")
    for a in ax:
        a.legend(fontsize=8)
    img = _save(fig, out, "harmonic_order.png")
    plt.close(fig)
    spps = [r["params"]["steps_per_period"] for r in rows[0][3]] if rows else []
    md = ["## Integrator order: harmonic three-sphere chain", "",
          "Three spheres on a line; the outer two are fixed (`inv_mass = 0`) and the middle one starts "
          f"displaced by x0 = {0.02} while overlapping both (radius 0.1, neighbours at +-0.15, k = 1e4, m = 1, "
          "no damping). Both contacts stay closed, so the net force is exactly -2 k x: a harmonic oscillator "
          "with omega^2 = 2k/m run through the real grid, DEM pair force and integrator kernels "
          "(`particlesim.benchmarks.cases.harmonic_chain`). Error: |(x, v/omega) - exact| / x0 at "
          "t = 2.125 periods (not a whole number of periods: there symplectic Euler's first-order error "
          "cancels and it would look second order).", "",
          f"![integrator order]({img})", "",
          "| integrator | fitted slope (3 smallest dt) | error ratio when dt halves (" +
          ", ".join(f"{a}->{b}" for a, b in zip(spps[:-1], spps[1:])) + " steps/period) | smallest error |",
          "|---|---|---|---|"]
    for m, slope, ratios, rs in rows:
        md.append(f"| {m} | {slope:.3f} | {', '.join(f'{x:.3f}' for x in ratios)} | {_fmt(rs[-1]['error'])} |")
    md.append("")
    for r in ser:
        e = np.asarray(r["energy_rel_change"])
        md.append(f"- energy after {r['t_periods'][-1]:.0f} periods at {r['params']['steps_per_period']} "
                  f"steps/period, **{r['method']}**: E/E0 - 1 = "
                  f"{_fmt(float(e[-1]))} (max |E/E0 - 1| = {_fmt(float(np.abs(e).max()))})")
    md += ["", "Explicit Euler's energy grows by a factor (1 + (omega dt)^2) per step, exponentially in "
           "time; symplectic Euler's and velocity Verlet's energy errors stay bounded (first and second "
           "order in dt).", ""]
    return "\n".join(md)


def section_restitution(out):
    recs = read_records(out, "restitution")
    if not recs:
        return ""
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    es = sorted({r["params"]["e"] for r in recs})
    styles = ["-", "--", ":"]
    table = []
    for ei, e in enumerate(es):
        for m in MARKERS:
            rs = sorted([r for r in recs if r["method"] == m and r["params"]["e"] == e],
                        key=lambda r: -r["params"]["dt_over_tc"])
            if not rs:
                continue
            f = np.array([r["params"]["dt_over_tc"] for r in rs])
            err = np.array([r["error"] for r in rs])
            wall = np.array([r["wall_s_min"] for r in rs])
            slope = loglog_slope(f[-4:], err[-4:])
            ax[0].loglog(f, err, marker=MARKERS[m], ls=styles[ei % 3], color=COLORS[m],
                         label=f"{m}, e={e} (slope {slope:.2f})")
            ax[1].loglog(wall, err, marker=MARKERS[m], ls=styles[ei % 3], color=COLORS[m], label=f"{m}, e={e}")
            table.append((e, m, slope, rs))
    ax[0].set(xlabel="dt / t_c", ylabel="|e_measured - e| / e", title="restitution error against dt / t_c")
    ax[1].set(xlabel="wall seconds for the collision (min of 3)", ylabel="|e_measured - e| / e",
              title="work-precision")
    for a in ax:
        a.legend(fontsize=7)
    img = _save(fig, out, "restitution.png")
    plt.close(fig)
    fr = [r["params"]["dt_over_tc"] for r in table[0][3]] if table else []
    md = ["## Two-sphere head-on contact: restitution against dt / t_c", "",
          "Two equal spheres (r = 0.1, m = 1, k = 1e4) approach at 2 x 0.5 with requested restitution e "
          "(linear spring-dashpot, damping from e); measured e = (v_1 - v_0)/(2 v) after they separate. "
          "The contact opens and closes between steps, which costs explicit schemes a first-order error; "
          "velocity Verlet with the predicted full-step velocity in the dashpot stays second order.", "",
          f"![restitution]({img})", "",
          "| e | integrator | slope (4 smallest dt) | " + " | ".join(f"dt/t_c = 1/{round(1 / x)}" for x in fr) + " |",
          "|---|---|---|" + "---|" * len(fr)]
    for e, m, slope, rs in table:
        md.append(f"| {e} | {m} | {slope:.2f} | " + " | ".join(_fmt(r["error"]) for r in rs) + " |")
    md += ["", restitution_advice(recs), ""]
    return "\n".join(md)


def _precision_speed(md_rows):
    """float32 against float64 throughput at the same dt in this run, as measured (no claim
    beyond the table's N, threads and load)."""
    walls = {prec: {r["params"]["dt"]: r["wall_s_min"] for r in rs} for prec, rs, _ in md_rows}
    common = sorted(set(walls.get("float32", {})) & set(walls.get("float64", {})))
    if not common:
        return ""
    ratios = [walls["float64"][dt] / walls["float32"][dt] for dt in common]
    n, th = md_rows[0][1][0]["n"], md_rows[0][1][0]["threads"]
    return (f"Speed in this run (N = {n}, {th} thread(s), under the load stated above): float32's "
            f"throughput was {min(ratios):.2g} to {max(ratios):.2g} times float64's at the same dt (median "
            f"{float(np.median(ratios)):.2g}; above 1 means float32 was faster). This suite measures "
            "accuracy; `docs/performance.md` has the throughput benchmarks of both precisions.")


def restitution_advice(recs, method="velocity-verlet"):
    """The dt/t_c advice, from the measured restitution errors: the largest ratio that met 1 %
    (and 0.1 %) for every e tried, with ``method``."""
    es = sorted({r["params"]["e"] for r in recs if r["method"] == method})
    parts = []
    for tol in (0.01, 0.001):
        ds = [_largest_dt_for(recs, e, tol)[method] for e in es]
        if es and all(ds):
            parts.append(f"{100 * tol:g} % at dt/t_c <= 1/{round(1 / min(ds))}")
    if not parts:
        return f"No dt/t_c tried met 1 % restitution accuracy for every e with {method}."
    return (f"Measured: {method} (the default) gives the restitution to {' and to '.join(parts)} for every e "
            f"tried ({', '.join(map(str, es))}); `[scene] target_dt_over_tc` sets dt from this ratio, and "
            "`[scene] max_dt_fraction` (default 0.05 = 1/20) warns when a step exceeds it.")


def section_precision(out):
    recs = read_records(out, "precision")
    if not recs:
        return ""
    plt = _plt()
    ref = [r for r in recs if r["method"] == "float64 reference"][0]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    md_rows = []
    for prec, mk in (("float64", "o"), ("float32", "s")):
        rs = sorted([r for r in recs if r["method"] == f"velocity-verlet {prec}"], key=lambda r: -r["params"]["dt"])
        if not rs:
            continue
        dt = np.array([r["params"]["dt_over_tc"] for r in rs])
        err = np.array([r["error"] for r in rs])
        wall = np.array([r["wall_s_min"] for r in rs])
        ax[0].loglog(wall, err, marker=mk, label=prec)
        for r, w, e in zip(rs, wall, err):
            ax[0].annotate(f"1/{round(1 / r['params']['dt_over_tc'])}", (w, e), fontsize=7,
                           textcoords="offset points", xytext=(3, 3))
        slope = loglog_slope(dt, err)
        ax[1].loglog(dt, err, marker=mk, label=f"{prec} (slope {slope:.2f})")
        md_rows.append((prec, rs, slope))
    rnd = sorted([r for r in recs if r["method"] == "float32 rounding"], key=lambda r: -r["params"]["dt"])
    if rnd:
        ax[1].loglog([r["params"]["dt_over_tc"] for r in rnd], [max(r["error"], 1e-30) for r in rnd], marker="x",
                     ls=":", label="float32 - float64 at the same dt (rounding alone)")
    ax[0].set(xlabel="wall seconds (min of 2, after JIT warm-up)", ylabel="RMS position error / radius",
              title="work-precision, labels: dt / t_c")
    ax[1].set(xlabel="dt / t_c", ylabel="RMS position error / radius", title="error against dt")
    for a in ax:
        a.legend(fontsize=8)
    img = _save(fig, out, "precision.png")
    plt.close(fig)
    p = md_rows[0][1][0]["params"] if md_rows else {}
    n = md_rows[0][1][0]["n"] if md_rows else 0
    md = ["## float32 against float64: the shaken cube", "",
          f"The built-in `cube` scene with N = {n} spheres started with a random velocity field (rms "
          f"{p.get('speed')} per axis, about a radius per t_c), run to t = {p.get('t_end')} "
          f"({p.get('t_end', 0) / (ref['params']['dt'] / ref['params']['dt_over_tc']):.2f} t_c) with velocity "
          f"Verlet. Reference: float64 at dt = {ref['params']['dt']} (dt/t_c = 1/{round(1 / ref['params']['dt_over_tc'])}). "
          "The time is short on purpose: a granular gas is chaotic and any difference grows exponentially, "
          "so over long runs every pair of trajectories diverges to O(1).", "",
          f"![float32 vs float64]({img})", "",
          "| precision | dt/t_c | steps | RMS error / radius | float32 - float64, same dt | wall s (min) | wall s (median) | M particle-steps/s | threads |",
          "|---|---|---|---|---|---|---|---|---|"]
    rmap = {r["params"]["dt"]: r["error"] for r in rnd}
    for prec, rs, _ in md_rows:
        for r in rs:
            md.append(f"| {prec} | 1/{round(1 / r['params']['dt_over_tc'])} | {r['steps']} | {_fmt(r['error'])} | "
                      f"{_fmt(rmap.get(r['params']['dt'])) if prec == 'float32' else '-'} | "
                      f"{r['wall_s_min']:.3f} | {r['wall_s_median']:.3f} | "
                      f"{r['n'] * r['steps'] / r['wall_s_min'] / 1e6:.2f} | {r['threads']} |")
    if rnd:
        worst = max(r["error"] for r in rnd)
        md += ["", "Measured order of the time-step error in this many-body run: " +
               ", ".join(f"{prec} slope {sl:.2f}" for prec, _, sl in md_rows) +
               " (fit over all dt). Lower than velocity Verlet's 2 on the isolated collision: thousands of "
               "contacts open and close between steps and against the clamping walls, each a first-order event."]
        md += ["", _precision_speed(md_rows)]
        md += ["", f"float32 rounding moves the particles by at most {_fmt(worst)} radii RMS over this run, "
               "far below the time-step error at every dt tried: at these step sizes float32 gives the "
               "float64 answer, at the speed shown. The rounding error grows as collisions amplify it "
               "(chaos), so it is the quantity to watch in long runs; the time-step error is the one to "
               "control with dt / t_c.", ""]
    else:
        md.append("")
    return "\n".join(md)


def section_grid(out):
    recs = read_records(out, "grid")
    if not recs:
        return ""
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    methods = ["grid sort", "grid atomic", "brute force O(N^2)"]
    mk = {"grid sort": "o", "grid atomic": "s", "brute force O(N^2)": "x"}
    slopes = {}
    for m in methods:
        rs = sorted([r for r in recs if r["method"] == m], key=lambda r: r["n"])
        if not rs:
            continue
        n = np.array([r["n"] for r in rs])
        w = np.array([r["wall_s_min"] for r in rs])
        slopes[m] = loglog_slope(n[-3:], w[-3:])
        ax[0].loglog(n, w * 1e3, marker=mk[m], label=f"{m} (slope {slopes[m]:.2f})")
        if m != "brute force O(N^2)":
            ax[1].loglog(n, [r["grid_bytes"] / 2 ** 20 for r in rs], marker=mk[m], label=m)
    ax[0].set(xlabel="N", ylabel="ms per force evaluation (min of 7)", title="pair forces: time against N")
    ax[1].set(xlabel="N", ylabel="grid MiB (cell table, keys, sort buffers, sorted copies)",
              title="grid memory against N")
    for a in ax:
        a.legend(fontsize=8)
    img = _save(fig, out, "grid_scaling.png")
    plt.close(fig)
    ns = sorted({r["n"] for r in recs})
    md = ["## Grid against brute force; sort against atomic builds", "",
          "The shaken cube (float64, velocities so that the dashpot and shear terms act) at growing N in the "
          "same 2 x 2 x 2 box; one force evaluation = grid build + 27-cell pair loop. The brute-force "
          "reference visits every pair (`cases.brute_force_pair_forces`, numba njit + prange).", "",
          f"![grid scaling]({img})", "",
          "| N | sort ms | atomic ms | brute ms | sort: max rel. diff to brute | atomic: max rel. diff | "
          "sort vs atomic max diff | sort grid MiB | atomic grid MiB | state B/particle |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for n in ns:
        g = {r["method"]: r for r in recs if r["n"] == n}
        s, a, b, sa = g.get("grid sort"), g.get("grid atomic"), g.get("brute force O(N^2)"), g.get("sort vs atomic")
        md.append(f"| {n} | {_ms(s and s['wall_s_min'])} | {_ms(a and a['wall_s_min'])} | "
                  f"{_ms(b['wall_s_min']) if b else '-'} | {_fmt(s and s['error'])} | {_fmt(a and a['error'])} | "
                  f"{_fmt(sa and sa['error'])} | {s['grid_bytes'] / 2 ** 20:.2f} | {a['grid_bytes'] / 2 ** 20:.2f} | "
                  f"{s['state_bytes_per_particle']} |")
    md += ["", "Measured slopes of time against N (3 largest N): " +
           ", ".join(f"{m} {v:.2f}" for m, v in slopes.items()) +
           " (1 is linear, 2 quadratic). The grid's fixed cost is its cell table (64^3 cells for this box), "
           "so its memory is flat at small N.", ""]
    return "\n".join(md)


def section_composition(out):
    recs = read_records(out, "composition")
    if not recs:
        return ""
    md = ["## Model only what a scene needs", "",
          "A scene lists the models it uses and the step is composed from those alone: without a "
          "`[collisions]` section there is no grid (no arrays allocated), no pair-force binding and no "
          "collision kernel compiled or launched. Same cube scene, same N, with and without `[collisions]`:", "",
          "| scene | grid allocated | grid bytes | state bytes/particle | compiled kernel launchers | ms/step (min of 3) | profiled ms/step by phase |",
          "|---|---|---|---|---|---|---|"]
    var = [r for r in recs if r["method"].startswith("cube ")]
    for r in var:
        ph = ", ".join(f"{k} {v:.3g}" for k, v in r["phase_ms_per_step"].items() if v > 0)
        md.append(f"| {r['method']} (N = {r['n']}, {r['precision']}) | {r['grid_allocated']} | {r['grid_bytes']} | "
                  f"{r['state_bytes_per_particle']} | {len(r['launchers'])}: {', '.join(r['launchers'])} | "
                  f"{r['ms_per_step']:.3g} | {ph} |")
    with_c = [r for r in var if r["params"]["collisions"]]
    without = [r for r in var if not r["params"]["collisions"]]
    if with_c and without:
        integ = with_c[0]["phase_ms_per_step"].get("integrate", float("nan"))
        integ0 = without[0]["phase_ms_per_step"].get("integrate", float("nan"))
        md += ["", f"Without collisions a step costs {without[0]['ms_per_step']:.3g} ms (profiled: "
               f"{integ0:.3g} ms of it in the integrate phase, the only phase it has), against "
               f"{with_c[0]['ms_per_step']:.3g} ms with them (integrate phase {integ:.3g} ms: Verlet there also "
               "predicts the velocity for the dashpot). The collision-free step is the integrator and nothing "
               "else: no grid, no sort, no pair loop, no per-step branch on a collisions flag."]
    md += ["", "Memory per particle of each built-in scene as shipped (state arrays: "
           "`ParticleState.nbytes_per_particle()`; grid: every array the grid holds, divided by the "
           "particle capacity):", "",
           "| scene | model | N | precision | attributes | state B/particle | grid | grid B/particle | total B/particle | compiled launchers |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for r in recs:
        if not r["method"].startswith("scene "):
            continue
        if r.get("failed"):
            md.append(f"| {r['params']['scene']} | - | - | - | could not be built: {r['failed'][:120]} | | | | | |")
            continue
        gbp = r["grid_bytes_per_particle"]
        md.append(f"| {r['params']['scene']} | {r['params']['model']} | {r['n']} | {r['precision']} | "
                  f"{', '.join(r['attributes'])} | {r['state_bytes_per_particle']} | "
                  f"{'yes' if r['grid_allocated'] else 'none'} | {gbp:.1f} | {r['state_bytes_per_particle'] + gbp:.1f} | "
                  f"{len(r['launchers'])} |")
    nogrid = [r["params"]["scene"] for r in recs if r["method"].startswith("scene ") and not r.get("failed")
              and not r["grid_allocated"]]
    if nogrid:
        note = " (the Reeves fountain, gravity and drag without [collisions], pays nothing for collisions)" if "fountain" in nogrid else ""
        md += ["", "Scenes with no neighbour interaction allocate no grid at all: " + ", ".join(nogrid) + note + "."]
    md.append("")
    return "\n".join(md)


def section_vicsek(out):
    recs = read_records(out, "vicsek")
    if not recs:
        return ""
    if recs[0]["method"] == "skipped":
        return ("## Boids: Vicsek order parameter at eta = 2 pi\n\nSkipped: " + recs[0]["skipped"] + "\n")
    plt = _plt()
    rs = sorted(recs, key=lambda r: r["n"])
    n = np.array([r["n"] for r in rs])
    mean = np.array([r["mean"] for r in rs])
    sem = np.array([r["sem"] for r in rs])
    fig, ax = plt.subplots(figsize=(5.5, 4))
    nn = np.geomspace(n.min() * 0.8, n.max() * 1.25, 50)
    ax.loglog(nn, np.sqrt(np.pi) / (2 * np.sqrt(nn)), "k-", lw=1, label="exact sqrt(pi)/(2 sqrt(N))")
    ax.errorbar(n, mean, yerr=2 * sem, marker="o", ls="none", capsize=3,
                label=f"measured <v_a> +- 2 s.e. (slope {loglog_slope(n, mean):.3f})")
    ax.set(xlabel="N", ylabel="<v_a>", title="Vicsek model, eta = 2 pi (no alignment survives)")
    ax.legend(fontsize=8)
    img = _save(fig, out, "vicsek.png")
    plt.close(fig)
    md = ["## Boids: Vicsek order parameter at eta = 2 pi", "",
          "At eta = 2 pi the new headings are uniform whatever the neighbours do, so the headings are "
          "independent and |sum v_i| / (N v0) follows the Rayleigh distribution with mean "
          "sqrt(pi) / (2 sqrt(N)) (for large N). Density 4, radius 1, v0 = 0.03, averaged over "
          f"{rs[0]['params']['samples']} steps.", "",
          f"![vicsek]({img})", "",
          "| N | <v_a> | standard error | exact | (mean - exact) / s.e. | ms/step (median) |",
          "|---|---|---|---|---|---|"]
    for r in rs:
        md.append(f"| {r['n']} | {r['mean']:.5f} | {r['sem']:.5f} | {r['exact']:.5f} | "
                  f"{(r['mean'] - r['exact']) / r['sem']:+.2f} | {_ms(r['wall_s_median'])} |")
    md.append("")
    return "\n".join(md)


def _largest_dt_for(recs, e, tol):
    """Per integrator: the largest dt/t_c whose restitution error (and every finer one's) is below tol."""
    out = {}
    for m in MARKERS:
        rs = sorted([r for r in recs if r["method"] == m and r["params"]["e"] == e],
                    key=lambda r: r["params"]["dt_over_tc"])
        best = None
        for r in rs:
            if r["error"] < tol:
                best = r["params"]["dt_over_tc"]
            else:
                break
        out[m] = best
    return out


def section_error_control(out):
    recs = read_records(out, "restitution")
    lines = []
    for e in sorted({r["params"]["e"] for r in recs}):
        for tol in (0.01, 0.001):
            d = _largest_dt_for(recs, e, tol)
            lines.append(f"| {e} | {100 * tol:g} % | " + " | ".join(
                f"1/{round(1 / d)}" if d else "not reached" for d in d.values()) + " |")
    table = (["Largest dt/t_c measured to meet a restitution tolerance (from the table above):", "",
              "| e | tolerance | " + " | ".join(MARKERS) + " |", "|---|---|" + "---|" * len(MARKERS)] + lines + [""]
             if lines else [])
    return "\n".join(["## Error control in scenes", ""] + table + [
        "The known error estimates of a run are reported (`particlesim.accuracy.error_estimates(sim)`, "
        "`Simulation.dt_over_tc()`, and `particlesim run` prints dt/t_c):", "",
        "- `dt_over_tc`: the integration (sub)step over the contact time t_c = pi / sqrt(k/m_eff - "
        "(eta/2m_eff)^2); the restitution error above is a function of it alone;",
        "- `max_step_over_radius`: the largest displacement per step, |v| dt / r (above about 0.1 a "
        "contact is entered deep in one step).", "",
        "A scene can ask for an accuracy instead of a step: `[scene] target_dt_over_tc = 0.025` sets "
        "dt = 0.025 t_c (it overrides `[scene] dt`; a scene without `[collisions]` or with an over-damped "
        "contact is rejected with a SceneError naming the key); pick the target from the table above. "
        "`[scene] substeps = \"auto\"` instead keeps dt and takes "
        "enough substeps that each is below `max_dt_fraction` t_c.", ""])


def section_sph_dam_break(out):
    """SPH dam break (docs/data/sph_dam_break.jsonl, written by ``python -m
    particlesim.models.sph.study``): the front against Martin & Moyce, error against particle
    count and against wall time."""
    recs = read_records(out, "sph_dam_break")
    if not recs:
        return ""
    plt = _plt()
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    ref = recs[0]
    from ..models.sph.validation import GATE_SHIFT, MARTIN_MOYCE_T, MARTIN_MOYCE_Z
    ax[0].plot(MARTIN_MOYCE_T, MARTIN_MOYCE_Z, "ko", label="Martin & Moyce 1952")
    for r in recs:
        if r["solver"] == "wcsph" and r["particles_across"] in (12, 25, 40) or r["dims"] == 3 and \
                r["particles_across"] == max(x["particles_across"] for x in recs if x["dims"] == 3):
            ax[0].plot(r["T"], r["Z"], label=f"{r['dims']}-D {r['solver']}, {r['particles_across']:g} across")
    ax[0].set(xlim=(0, 3.2), ylim=(1, 4.5), xlabel="T = t sqrt(2g/a)", ylabel="Z = x/a", title="surge front")
    ax[0].legend(fontsize=7)
    for dims, mk in ((2, "o"), (3, "s")):
        rs = sorted((r for r in recs if r["dims"] == dims and r["solver"] == "wcsph"), key=lambda r: r["n_fluid"])
        if not rs:
            continue
        n = [r["n_fluid"] for r in rs]
        w = [r["wall_s"] for r in rs]
        e0 = [100 * r["max_error"] for r in rs]
        e1 = [100 * r["max_error_shifted"] for r in rs]
        ax[1].loglog(n, e0, mk + "-", label=f"{dims}-D, no shift")
        ax[1].loglog(n, e1, mk + "--", label=f"{dims}-D, T + {GATE_SHIFT}")
        ax[2].loglog(w, e0, mk + "-", label=f"{dims}-D, no shift")
        ax[2].loglog(w, e1, mk + "--", label=f"{dims}-D, T + {GATE_SHIFT}")
    for a in ax[1:]:
        a.axhline(10, color="k", lw=0.8, ls=":")
        a.legend(fontsize=7)
    ax[1].set(xlabel="fluid particles", ylabel="max |Z - Z_exp| / Z_exp, T in [0.8, 3] (%)",
              title="error against particle count")
    ax[2].set(xlabel="wall time (s)", ylabel="max error (%)", title="work-precision")
    img = _save(fig, out, "sph_dam_break.png")
    plt.close(fig)
    rows = [f"| {r['dims']}-D | {r['solver']} | {r['particles_across']:g} | {r['n_fluid']} | "
            f"{', '.join(f'{100 * e:+.1f}' for e in r['error'])} | {100 * r['max_error']:.1f} | "
            f"{', '.join(f'{100 * e:+.1f}' for e in r['error_shifted'])} | {100 * r['max_error_shifted']:.1f} | "
            f"{r['wall_s']:.1f} |" for r in sorted(recs, key=lambda r: (r["dims"], r["solver"], r["n_fluid"]))]
    return "\n".join([
        "## SPH dam break: the surge front against Martin & Moyce (1952)", "",
        "A water column a wide and 2a high (a x 2a x a in 3-D) collapses along the floor of a tank 5a x 2.5a "
        "(x a), a = 2.25 in, walls of boundary particles, free slip, weakly compressible SPH (cubic spline, "
        "h = spacing, Tait with c0 = 10 sqrt(2 g 2a), artificial viscosity 0.1, adaptive symplectic steps), "
        "float64 (`python -m particlesim.models.sph.study`, cases of `particlesim.models.sph.validation`). "
        "Error: the relative difference of the front Z = x/a from the experiment's at its T = t sqrt(2g/a) "
        f"in [0.8, 3] ({', '.join(f'{t:g}' for t in ref['T_exp'])}), without and with the gate-opening "
        f"shift (T + {GATE_SHIFT} for the simulation; the experiment's gate took time to open). Digitisations "
        "of the experiment differ by about +-3 %. Wall time: the run to T = 3.05 after compilation, "
        f"{ref['threads']} numba thread(s), on the shared machine.", "",
        f"![SPH dam break]({img})", "",
        "| dims | solver | across | fluid | error (%) at each T | max | error (%) with the shift | max | wall (s) |",
        "|---|---|---|---|---|---|---|---|---|"] + rows + [""])


def section_pbf_work_precision(out):
    """PBF dam break (data/pbf_work_precision.jsonl, written by ``python -m
    particlesim.models.pbf.bench --work-precision --out DIR``): density error against the
    constraint iterations and the wall time per step."""
    recs = sorted(read_records(out, "pbf_work_precision"), key=lambda r: r["iterations"])
    if not recs:
        return ""
    from ..models.pbf.bench import plot_work_precision
    img = Path(out) / "img" / "pbf_work_precision.png"
    img.parent.mkdir(parents=True, exist_ok=True)
    plot_work_precision(recs, img)
    loads = [r["load_average"][0] for r in recs]
    r0 = recs[0]
    md = ["## PBF dam break: density error against the constraint iterations", "",
          f"Position-based fluids (`[scene] model = \"pbf\"`, docs/pbf.md) on `pbf_dam_break` (the block of water "
          f"of the SPH scene `dam_break`), {r0['n_fluid']:,} fluid particles, {1e3 * r0['dt']:g} ms steps, "
          f"{r0['steps']} steps, at {', '.join(str(r['iterations']) for r in recs)} iterations a step. Error: the "
          "compression `max(rho/rho0 - 1, 0)` of the fluid particles, sampled every 10 steps: the mean of the "
          "samples' means, and the largest value seen. Wall time per step after compilation, "
          f"{r0['threads']} numba thread(s), CPU; one-minute load average {min(loads):.1f}-{max(loads):.1f} on "
          f"{r0['cpu_count']} cores during the run (the errors are deterministic; the times follow the load).", "",
          "![PBF work-precision](img/pbf_work_precision.png)", "",
          "| iterations | ms / step | mean density error (%) | max density error (%) | front x/a | leaks |",
          "|---|---|---|---|---|---|"]
    for r in recs:
        md.append(f"| {r['iterations']} | {r['ms_per_step']:.0f} | {100 * r['density_error_mean']:.3f} | "
                  f"{100 * r['density_error_max']:.3g} | {r['front_x_over_a']:.2f} | {r['leaks']} |")
    ratios = [b["density_error_mean"] / a["density_error_mean"] for a, b in zip(recs, recs[1:])]
    md += ["", "Each step to the next iteration count multiplies the mean error by "
           + ", ".join(f"{x:.2f}" for x in ratios) + ". The comparison with this package's WCSPH at equal "
           "density error and with SPlisHSPlasH's PBF is in docs/pbf.md and docs/performance.md.", ""]
    return "\n".join(md)


def section_nbody_work_precision(out):
    """n-body (data/nbody_work_precision.jsonl, written by ``python -m
    particlesim.models.nbody.study --out DIR``): energy error against force passes for leapfrog and
    Yoshida, float32 and float64."""
    recs = read_records(out, "nbody_work_precision")
    if not recs:
        return ""
    from ..models.nbody import study
    study.plot(recs, Path(out) / "img" / "nbody_work_precision.png")
    md = ["## n-body: energy error against force passes", "",
          f"The Kepler orbit (e = 0.6, float64, {study.KEPLER_ORBITS} orbits) and a Plummer sphere (N = "
          f"{study.PLUMMER_N}, eps = {study.PLUMMER_EPS}, one crossing time) under leapfrog (one force pass a "
          "step) and Yoshida's fourth-order composition (three), at several step sizes: the largest relative "
          "energy error seen. Work is counted in force passes per unit time (N^2 pair terms each), which does "
          "not depend on the machine's load; each record also holds its wall time. Discussion in docs/nbody.md.",
          "", "![n-body work-precision](img/nbody_work_precision.png)", "",
          "| case | integrator | precision | passes per unit | max \\|dE/E\\| | wall s |", "|---|---|---|---|---|---|"]
    for r in sorted(recs, key=lambda r: (r["case"], r["integrator"], r["precision"], r["accumulate"],
                                         r["passes_per_unit"])):
        prec = r["precision"] + (" (f64 sums)" if r["accumulate"] == "float64" and r["precision"] == "float32" else "")
        md.append(f"| {r['case']} | {r['integrator']} | {prec} | {r['passes_per_unit']:.0f} / {r['unit']} | "
                  f"{r['max_rel_energy_error']:.3g} | {r['wall_s']:.2f} |")
    md.append("")
    return "\n".join(md)


SECTIONS = (section_harmonic, section_restitution, section_precision, section_grid, section_composition,
            section_vicsek, section_error_control, section_sph_dam_break, section_pbf_work_precision,
            section_nbody_work_precision)


def load_sentence(meta):
    """The machine's load during the run, as measured (``os.getloadavg`` before the run, after
    each case and after the run) against the cores available to the suite, in one sentence."""
    before, after = meta.get("loadavg_before"), meta.get("loadavg_after")
    cores = meta.get("cores_available") or meta.get("machine", {}).get("cpu_count")
    if not before or not after or not cores:
        return "load: not recorded"
    per_case = list(meta.get("case_load", {}).values())
    peak = max([before[0], after[0], *per_case])
    threads = int(meta.get("threads", 1))
    text = (f"load: one-minute load average {before[0]:.2f} before the run, {after[0]:.2f} after it"
            + (f" (highest {peak:.2f}, sampled after each case)" if per_case else "")
            + f" on {cores} core(s) available; the suite itself keeps up to {threads} thread(s) busy")
    if peak > cores:
        return (text + f". The load exceeded the cores by up to {peak - cores:.1f}: other processes "
                "competed for them, so the absolute times are pessimistic and noisy (compare methods "
                "within a plot, not across runs); the errors are unaffected.")
    if peak > threads + 0.5:
        return (text + f". Other processes added up to {peak - threads:.1f} of load, within the cores "
                "available: timings may be somewhat noisy.")
    return text + ". Nothing else of note ran: the timings are of an otherwise idle machine."


def write_report(out, meta=None):
    """Regenerate ``<out>/accuracy.md`` (and its plots) from ``<out>/data/*.jsonl``."""
    out = Path(out)
    meta_path = out / "data" / "meta.json"
    if meta is None and meta_path.exists():
        meta = json.loads(meta_path.read_text())
    meta = meta or {}
    m = meta.get("machine", {})
    head = ["# Accuracy and speed: work-precision report", "",
            "Generated by `python -m particlesim.benchmarks` (`make bench` writes it to `out/bench/`; "
            "`--update-docs` to `docs/`); do not edit by hand. Every "
            "number below comes from the records in `data/*.jsonl` beside this file (one JSON object per run: method, "
            "parameters, error, wall time min and median after JIT warm-up, steps, N, backend, precision, "
            "threads).", "",
            f"- machine: {m.get('cpu', '?')}, {m.get('cpu_count', '?')} cores, CPU backend "
            f"(numba {m.get('numba', '?')}; timings with {meta.get('threads', 1)} numba thread(s) for the "
            "many-particle cases, 1 for the cases with a handful of particles; `--threads K` changes it)",
            f"- {load_sentence(meta)}",
            f"- suite wall time: {meta.get('total_s', 0):.0f} s (including JIT compilation), "
            f"{'quick mode' if meta.get('quick') else 'full mode'}; cases: {', '.join(meta.get('cases', []))}",
            ""]
    if meta.get("failures"):
        head += ["Cases that failed in this run:", ""] + [f"- {k}: {v}" for k, v in meta["failures"].items()] + [""]
    body = [s(out) for s in SECTIONS]
    text = "\n".join(head + [b for b in body if b])
    (out / "accuracy.md").write_text(text)
    return out / "accuracy.md"
