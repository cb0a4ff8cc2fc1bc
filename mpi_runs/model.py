#!/usr/bin/env python3
"""The scaling model of docs/mpi.md ("A scaling model"): fit it to ``mpi_runs/measure.py`` records
and project strong and weak scaling to many ranks, for slab, pencil and cube decompositions.

    python mpi_runs/model.py docs/data/mpi_measure.jsonl                  # the tables of docs/mpi.md
    python mpi_runs/model.py results.jsonl --nic-gbs 25 --ranks-per-node 64 --fs-gbs 200

Model of one step on P ranks for a decomposition D (slab, pencil, cube) of a cube of side s
particle spacings (the subdomain of a rank: sides s/P x s x s, s/sqrt(P) x s/sqrt(P) x s, or
s/P^(1/3) on every side), with halos of l particle planes (the cell layers of one cutoff; ``--dem-layers``, ``--sph-layers``):

    T_D(P) = t_own (N/P + G_D(P)) + G_D(P) b / bw + alpha m_D + alpha log2(P)

* t_own: seconds per owned particle-step, the P = 1 step time / N (measured; ``--dem-t-own-ns``
  and ``--sph-t-own-ns`` override it, e.g. with a quiet machine's figure);
* a ghost costs t_own too: the pass runs over owned + ghosts (the fit (T_2 - T_1 / 2) / G_2 of the
  P = 2 record is printed for comparison: on a loaded machine it measures the wait for a core);
* b: bytes sent per ghost per step (measured: the ghost message plus, for SPH, the density
  refresh), over bw = the node's network bandwidth shared by its ranks (an assumption);
* G_D(P) = (a_x + 2 l)(a_y + 2 l)(a_z + 2 l) - a_x a_y a_z with the cut sides only widened: an
  interior rank (the slowest: two faces per cut axis);
* m_D: messages per step (counts and data of each neighbour shift: slab 4, pencil 8, cube 12),
  alpha the latency (an assumption), plus a log2(P)-deep allreduce (the migration check).

Slabs stop at P = s / l_cells (one cell layer per slab, the decomposition's hard limit) and
scale badly well before: the model reports where the slab's strong efficiency falls under 50 %
and the first P at which a cube decomposition is faster. Output per frame: "gathered" takes
N b_f / bw (into rank 0) + N b_f / w (rank 0 writes at one rank's rate w: ``--write-mbs``, default
the P = 1 per-rank record); "per-rank" takes (N/P) b_f / bw (the id-block exchange) + (N/P) b_f / w
(each rank at the same rate), bounded below by N b_f / W_fs (the file system's aggregate
bandwidth, an assumption).
"""
import argparse
import json
import math
import sys


def ghosts(side, p, layers, kind):
    """Ghosts of an interior rank: a cube of ``side`` particle spacings cut ``kind``-wise in ``p``."""
    if kind == "slab":
        a = (side / p, side, side)
        cut = (True, False, False)
    elif kind == "pencil":
        q = math.sqrt(p)
        a = (side / q, side / q, side)
        cut = (True, True, False)
    else:
        q = p ** (1 / 3)
        a = (side / q,) * 3
        cut = (True, True, True)
    if p == 1:
        return 0.0
    vol = a[0] * a[1] * a[2]
    grown = 1.0
    for x, c in zip(a, cut):
        grown *= x + (2 * layers if c else 0)
    return grown - vol


MESSAGES = {"slab": 4, "pencil": 8, "cube": 12}


def fit(records, case, a):
    """The model's measured constants for ``case`` from the records (P = 1 and P = 2)."""
    # the strong-scaling series (mpi_runs/scaling_model.sbatch tags its records; local ones are strong)
    rs = {r["ranks"]: r for r in records if r["case"] == case and r.get("series", "strong") == "strong"}
    if 1 not in rs:
        raise SystemExit(f"no P = 1 record for {case}")
    r1 = rs[1]
    t_own = r1["ms_per_step"] * 1e-3 / r1["n"]
    override = getattr(a, f"{case}_t_own_ns")
    out = {"t_own": override * 1e-9 if override else t_own, "t_own_measured": t_own,
           "layers": getattr(a, f"{case}_layers"), "b_ghost": 64.0}
    # a ghost goes through the step's pair pass as an owned particle does (the pass runs over
    # owned + ghosts): the model charges it t_own; the P = 2 fit (T2 - T1/2)/G2 is reported only
    # (on a loaded machine it measures the wait for the other rank's core)
    out["t_ghost"] = out["t_own"]
    r2 = rs.get(2)
    if r2:
        g2 = max(r2["ghosts"]) or 1
        out["t_ghost_fit_p2"] = (r2["ms_per_step"] * 1e-3 - t_own * r2["n"] / 2) / g2
        gb, gp = r2["bytes_per_step"], r2["particles_per_step"]
        sent = gb["ghost"] + gb.get("refresh", 0)
        moved = max(gp["ghost"], gp.get("refresh", 0), 1)
        out["b_ghost"] = sent / moved            # bytes per ghost per step (ghost message or refresh)
    for lay in ("gathered", "per-rank"):
        x = r1.get(f"write_{lay}")
        if x:
            out["frame_bytes_per_particle"] = x["payload_mb"] * 1e6 / r1["n"]
            out[f"w_{lay}_measured"] = {p: r[f"write_{lay}"]["mb_per_s"] * 1e6 for p, r in sorted(rs.items())
                                        if r.get(f"write_{lay}")}
    out["w_rank"] = a.write_mbs * 1e6 if a.write_mbs else out.get("w_per-rank_measured", {1: 64e6})[1]
    return out


def step_time(c, n, p, kind, a):
    side = round(n ** (1 / 3), 6)
    g = ghosts(side, p, c["layers"], kind)
    bw = a.nic_gbs * 1e9 / min(a.ranks_per_node, p)
    lat = a.latency_us * 1e-6
    t = c["t_own"] * n / p + c["t_ghost"] * g + g * c["b_ghost"] / bw
    if p > 1:
        t += lat * (MESSAGES[kind] + math.log2(p))
    return t, g


def frame_time(c, n, p, layout, a):
    """Seconds per frame: gathered, N b_f into rank 0 and written by its one stream; per-rank,
    the rank's share exchanged and written by each rank, bounded by the file system."""
    bf = c.get("frame_bytes_per_particle", 32.0)
    w = c["w_rank"]
    if layout == "gathered":
        return n * bf / (a.nic_gbs * 1e9) + n * bf / w
    share = (n / p) * bf
    return max(share / (a.nic_gbs * 1e9 / min(a.ranks_per_node, p)) + share / w, n * bf / (a.fs_gbs * 1e9))


def table(c, a, case, n_strong, n_weak, ranks):
    side = round(n_strong ** (1 / 3), 6)
    lines = [f"### {case}: strong scaling, N = {n_strong:,} (a cube of {side:.0f} spacings; halo {c['layers']} "
             f"plane(s))", "",
             "| P | slab ms/step | slab eff. | pencil eff. | cube eff. | ghosts/owned (slab) | "
             "frame s gathered | frame s per-rank |", "|---|---|---|---|---|---|---|---|"]
    t1, _ = step_time(c, n_strong, 1, "slab", a)
    for p in ranks:
        row = []
        for kind in ("slab", "pencil", "cube"):
            t, g = step_time(c, n_strong, p, kind, a)
            row.append((t, g))
        (ts, gs), (tp, _), (tc, _) = row
        limit = side / c["layers"]
        eff = (f"{100 * t1 / (p * ts):.0f} %" if p <= limit else "n/a (P > cells)")
        lines.append(f"| {p} | {ts * 1e3:.2f} | {eff} | {100 * t1 / (p * tp):.0f} % | {100 * t1 / (p * tc):.0f} % | "
                     f"{gs / (n_strong / p):.3f} | {frame_time(c, n_strong, p, 'gathered', a):.2f} | "
                     f"{frame_time(c, n_strong, p, 'per-rank', a):.3f} |")
    lines += ["", f"### {case}: weak scaling, N = {n_weak:,} per rank", "",
              "| P | N | slab ms/step | slab eff. | cube eff. | frame s gathered | frame s per-rank |",
              "|---|---|---|---|---|---|---|"]
    w1, _ = step_time(c, n_weak, 1, "slab", a)
    for p in ranks:
        n = n_weak * p
        ts, _ = step_time(c, n, p, "slab", a)
        tc, _ = step_time(c, n, p, "cube", a)
        thick = round(n ** (1 / 3), 6) / p        # the slab's thickness in particle planes
        eff = f"{100 * w1 / ts:.0f} %" if thick >= c["layers"] else "n/a (P > cells)"
        lines.append(f"| {p} | {n:,} | {ts * 1e3:.2f} | {eff} | {100 * w1 / tc:.0f} % | "
                     f"{frame_time(c, n, p, 'gathered', a):.2f} | {frame_time(c, n, p, 'per-rank', a):.3f} |")
    # where slabs stop: efficiency under 50 %, and the first P where a cube is faster
    half = lose = None
    for p in range(2, 1 << 16):
        ts, _ = step_time(c, n_strong, p, "slab", a)
        tc, _ = step_time(c, n_strong, p, "cube", a)
        if lose is None and tc < ts:
            lose = p
        if half is None and t1 / (p * ts) < 0.5:
            half = p
        if half and lose:
            break
    lines += ["", f"Slabs (N = {n_strong:,}): a cube decomposition is faster from P = {lose}; the slab's strong "
              f"efficiency falls under 50 % at P = {half}; the hard limit is P = {int(side / c['layers'])} "
              f"(one cell layer per slab).", ""]
    weak_lose = None
    for p in range(2, 1 << 16):
        ts, _ = step_time(c, n_weak * p, p, "slab", a)
        tc, _ = step_time(c, n_weak * p, p, "cube", a)
        if tc < ts:
            weak_lose = p
            break
    weak_half = None
    for p in range(2, 1 << 16):
        ts, _ = step_time(c, n_weak * p, p, "slab", a)
        if w1 / ts < 0.5:
            weak_half = p
            break
    lines += [f"Weak ({n_weak:,} per rank): a cube decomposition is faster from P = {weak_lose}; the slab's weak "
              f"efficiency falls under 50 % at P = {weak_half}.", ""]
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(prog="mpi_runs/model.py")
    p.add_argument("records", help="JSON lines of mpi_runs/measure.py")
    p.add_argument("--nic-gbs", type=float, default=12.5, help="network bandwidth per node, GB/s (100 Gb/s)")
    p.add_argument("--latency-us", type=float, default=2.0, help="message latency, microseconds")
    p.add_argument("--ranks-per-node", type=int, default=32)
    p.add_argument("--fs-gbs", type=float, default=50.0, help="aggregate parallel file system bandwidth, GB/s")
    p.add_argument("--ranks", type=int, nargs="+", default=[1, 4, 16, 64, 128, 256, 512, 1024])
    p.add_argument("--dem-t-own-ns", type=float, default=None,
                   help="ns per DEM particle-step (default: the P = 1 record)")
    p.add_argument("--sph-t-own-ns", type=float, default=None, help="ns per SPH particle-step")
    p.add_argument("--dem-layers", type=float, default=1.0, help="halo depth in particle planes (DEM cube)")
    p.add_argument("--sph-layers", type=float, default=2.0, help="halo depth in particle planes (SPH)")
    p.add_argument("--write-mbs", type=float, default=None,
                   help="MB/s one rank writes (gzip 1; default: the P = 1 per-rank record)")
    p.add_argument("--dem-strong", type=int, default=1 << 30)
    p.add_argument("--dem-weak", type=int, default=1 << 20)
    p.add_argument("--sph-strong", type=int, default=1 << 27)
    p.add_argument("--sph-weak", type=int, default=1 << 18)
    a = p.parse_args(argv)
    with open(a.records) as f:
        records = [json.loads(x) for x in f if x.strip().startswith("{")]
    print(f"Assumptions: network {a.nic_gbs:g} GB/s per node shared by {a.ranks_per_node} ranks, latency "
          f"{a.latency_us:g} us, file system {a.fs_gbs:g} GB/s aggregate.\n")
    for case, ns, nw in (("dem", a.dem_strong, a.dem_weak), ("sph", a.sph_strong, a.sph_weak)):
        if not any(r["case"] == case for r in records):
            continue
        c = fit(records, case, a)
        fit2 = c.get("t_ghost_fit_p2")
        print(f"{case}: t_own {c['t_own'] * 1e9:.0f} ns/particle-step (P = 1 record: {c['t_own_measured'] * 1e9:.0f}), "
              f"t_ghost = t_own (P = 2 fit: {fit2 * 1e9 if fit2 is not None else float('nan'):.0f} ns), "
              f"{c['b_ghost']:.0f} bytes/ghost/step, halo {c['layers']:g} plane(s), one rank writes "
              f"{c['w_rank'] / 1e6:.0f} MB/s; measured MB/s gathered {_rates(c, 'gathered')}, "
              f"per-rank {_rates(c, 'per-rank')}\n")
        print(table(c, a, case, ns, nw, a.ranks))
    return 0


def _rates(c, lay):
    w = c.get(f"w_{lay}_measured", {})
    return ", ".join(f"P={p}: {v / 1e6:.0f}" for p, v in sorted(w.items())) or "-"


if __name__ == "__main__":
    sys.exit(main())
