"""The benchmark cases: each runs, records (docs/data/<case>.jsonl) and returns its Recorder.

Cases (``CASES``, in the order ``python -m particlesim.benchmarks`` runs them):

``harmonic``     integrator order on the harmonic three-sphere chain, and energy drift
``restitution``  two-sphere head-on restitution error against dt / t_c
``precision``    float32 against float64 on the shaken cube scene, against a float64 reference
``grid``         grid (sort and atomic builds) against an O(N^2) brute-force pair force: time,
                 agreement and memory against N
``composition``  a scene without [collisions] pays nothing for collisions; memory per particle
                 of every built-in scene
``vicsek``       the Vicsek order parameter at eta = 2 pi against sqrt(pi) / (2 sqrt(N))
"""
import math
import time
import traceback

import numpy as np

from . import cases as C
from .common import Recorder, threads, timed

#: numba threads for the cases with many particles (set by ``run(threads=...)``). Default 1: on
#: two cores shared with other jobs every parallel launch's barrier waits for whichever job
#: holds the other core, which makes multi-threaded timings meaningless there.
THREADS = {"n": 1}


def _with_threads(case):
    def run(out, quick=False):
        with threads(THREADS["n"]):
            return case(out, quick)
    run.__name__, run.__doc__ = case.__name__, case.__doc__
    return run


# -- integrator order --------------------------------------------------------------------------

def case_harmonic(out, quick=False):
    rec = Recorder("harmonic", out)
    spps = (16, 32, 64, 128) if quick else (16, 32, 64, 128, 256, 512)
    w = C.harmonic_omega()
    period = 2 * math.pi / w
    with threads(1):   # 3 particles: one thread (waking threads costs more than the work)
        for integ in C.INTEGRATORS:
            for spp in spps:
                dt = period / spp
                steps = int(round(2.125 * spp))
                wmin, wmed, sim = timed(lambda s: (s.step(steps), s)[1], repeats=3,
                                        setup=lambda: C.harmonic_chain(integ, dt, steps))
                err, de = C.harmonic_errors(sim, steps * dt)
                rec.add(integ, {"steps_per_period": spp, "dt": dt, "omega_dt": w * dt, "periods": 2.125},
                        err, "phase-space error |(x, v/w) - exact| / x0 at t = 2.125 periods",
                        wmin, wmed, 3, steps, 1, energy_rel_change=de)
            # energy against time over many periods (fine enough that Euler's growing amplitude
            # stays below 2 r - a, where a contact would open and the problem stop being harmonic)
            spp, periods, every = 256, 10, 8
            sim = C.harmonic_chain(integ, period / spp, spp * periods)
            ts, des = [], []
            for k in range(spp * periods // every):
                sim.step(every)
                x, v = C.harmonic_state(sim)
                ts.append(sim.step_count * sim.dt / period)
                des.append(C.harmonic_energy(x, v) / C.harmonic_energy(C.HARMONIC["x0"], 0.0) - 1.0)
            rec.add(integ, {"series": "energy", "steps_per_period": spp}, float(des[-1]),
                    f"relative energy change after {periods} periods", None, None, 0, spp * periods, 1,
                    t_periods=ts, energy_rel_change=des)
    return rec


# -- two-sphere restitution ----------------------------------------------------------------------

def case_restitution(out, quick=False):
    rec = Recorder("restitution", out)
    fracs = (1 / 5, 1 / 20, 1 / 80) if quick else (1 / 5, 1 / 10, 1 / 20, 1 / 40, 1 / 80, 1 / 160, 1 / 320)
    with threads(1):
        for e in (0.5, 0.9):
            for integ in C.INTEGRATORS:
                for f in fracs:
                    scene, steps, tc = C.two_spheres(e, f, integ)
                    from ..simulation import Simulation
                    wmin, wmed, sim = timed(lambda s: (s.step(steps), s)[1], repeats=3,
                                            setup=lambda: Simulation(scene))
                    e_meas = C.measured_restitution(sim)
                    rec.add(integ, {"e": e, "dt_over_tc": f, "t_c": tc}, abs(e_meas - e) / e,
                            "relative restitution error |e_measured - e| / e", wmin, wmed, 3, steps, 2,
                            e_measured=e_meas, dt_over_tc_reported=sim.dt_over_tc())
    return rec


# -- float32 against float64 ----------------------------------------------------------------------

PRECISION_SETUP = {"n": 2048, "t_end": 4.0, "speed": 0.02, "dt_ref": 0.0025,
                   "dts": (0.16, 0.08, 0.04, 0.02, 0.01)}


def case_precision(out, quick=False):
    """Both precisions against the float64 reference, plus float32 against float64 at the same dt
    (the rounding error alone)."""
    rec = Recorder("precision", out)
    p = dict(PRECISION_SETUP)
    if quick:
        p.update(n=512, dts=(0.16, 0.04, 0.01))
    n, t_end, r = p["n"], p["t_end"], 1.0 / 64
    with threads(THREADS["n"]):
        ref_sim = C.cube_shaken(n, "float64", p["dt_ref"], p["speed"])
        ref_steps = int(round(t_end / p["dt_ref"]))
        t = time.perf_counter()
        ref_sim.step(ref_steps)
        ref_wall = time.perf_counter() - t
        ref = ref_sim.host_state()["pos"]
        tc = ref_sim.contact_time
        rec.add("float64 reference", {"dt": p["dt_ref"], "dt_over_tc": p["dt_ref"] / tc, "t_end": t_end}, 0.0,
                "reference", ref_wall, ref_wall, 1, ref_steps, n, precision="float64")
        final = {}
        for prec in ("float64", "float32"):
            for dt in p["dts"]:
                steps = int(round(t_end / dt))
                wmin, wmed, sim = timed(lambda s: (s.step(steps), s)[1], repeats=2,
                                        setup=lambda: C.cube_shaken(n, prec, dt, p["speed"]))
                final[prec, dt] = sim.host_state()["pos"]
                err = C.rms_position_error(final[prec, dt], ref, r)
                rec.add(f"velocity-verlet {prec}", {"dt": dt, "dt_over_tc": dt / tc, "t_end": t_end,
                                                    "speed": p["speed"]},
                        err, f"RMS position error against float64 at dt = {p['dt_ref']}, in radii",
                        wmin, wmed, 2, steps, n, precision=prec)
        for dt in p["dts"]:
            rec.add("float32 rounding", {"dt": dt, "dt_over_tc": dt / tc, "t_end": t_end},
                    C.rms_position_error(final["float32", dt], final["float64", dt], r),
                    "RMS position difference float32 - float64 at the same dt, in radii",
                    None, None, 0, int(round(t_end / dt)), n, precision="float32")
    return rec


# -- grid against brute force; sort against atomic -------------------------------------------------

def grid_nbytes(grid):
    """Bytes of every array the grid holds: cell table, keys and values, the sort's scratch
    buffers and the sorted copies of the particle data."""
    seen, total = set(), 0

    def add(a):
        nonlocal total
        if a is not None and hasattr(a, "nbytes") and hasattr(a, "shape") and id(a) not in seen:
            seen.add(id(a))
            total += int(a.nbytes)

    for v in vars(grid).values():
        add(v)
    for v in getattr(grid, "_sorted", {}).values():
        add(v)
    sorter = getattr(grid, "sorter", None)
    if sorter is not None:
        for v in vars(sorter).values():
            add(v)
    return total


@_with_threads
def case_grid(out, quick=False):
    rec = Recorder("grid", out)
    ns = (1024, 4096, 16384) if quick else (1024, 4096, 16384, 65536, 131072)
    brute_max = 4096 if quick else 16384
    for n in ns:
        forces = {}
        for build in ("sort", "atomic"):
            sim = C.cube_shaken(n, "float64", 0.04, 0.02, overrides=(f"collisions.grid='{build}'",))
            wmin, wmed, _ = timed(lambda s: sim.compute_forces(), repeats=7)
            forces[build] = sim.be.to_host(sim.state["force"])[:, :n].copy()
            if n <= brute_max:
                ref = C.brute_force_pair_forces(sim)
                scale = float(np.abs(ref).max()) or 1.0
                err = float(np.abs(forces[build] - ref).max()) / scale
            else:
                err = None
            rec.add(f"grid {build}", {"build": build, "cells": int(np.prod(sim.grid.dims))}, err,
                    "max |F_grid - F_brute| / max |F_brute|", wmin, wmed, 7, 1, n,
                    grid_bytes=grid_nbytes(sim.grid), state_bytes_per_particle=int(sim.state.nbytes_per_particle()))
        if n <= brute_max:
            wmin, wmed, _ = timed(lambda s: C.brute_force_pair_forces(sim), repeats=3 if n <= 4096 else 1)
            rec.add("brute force O(N^2)", {}, 0.0, "reference", wmin, wmed, 3 if n <= 4096 else 1, 1, n,
                    grid_bytes=0)
        rec.add("sort vs atomic", {}, float(np.abs(forces["sort"] - forces["atomic"]).max()),
                "max |F_sort - F_atomic| (identical neighbour order: expect 0)", None, None, 0, 1, n)
    return rec


# -- composition: a scene pays only for what it uses --------------------------------------------------

def _launchers(sim):
    names = set(sim.ks._launchers)
    if getattr(sim, "grid", None) is not None:
        names |= set(sim.grid.ks._launchers)
    return sorted(names)


@_with_threads
def case_composition(out, quick=False):
    from ..scene import builtin_scenes, load_scene
    from ..simulation import make_simulation
    rec = Recorder("composition", out)
    n = 4096 if quick else 16384
    steps = 20 if quick else 50
    ov = (f"particles.count={n}", "scene.check_every=1000000")
    variants = {"cube with [collisions]": load_scene("cube", ov),
                "cube without [collisions]": C.scene_without_collisions("cube", ov)}
    for label, scene in variants.items():
        wmin, wmed, sim = timed(lambda s: (s.step(steps), s)[1], repeats=3,
                                setup=lambda: make_simulation(scene))
        prof = make_simulation(scene, profile=True)
        prof.step(steps)
        rec.add(label, {"scene": "cube", "collisions": scene.has_collisions}, None, "none",
                wmin, wmed, 3, steps, n, precision=sim.precision,
                ms_per_step=1e3 * wmin / steps, grid_allocated=sim.grid is not None,
                grid_bytes=grid_nbytes(sim.grid) if sim.grid is not None else 0,
                launchers=_launchers(sim), bindings=dict(sim.ks.bindings),
                state_bytes_per_particle=int(sim.state.nbytes_per_particle()),
                phase_ms_per_step={k: 1e3 * v / steps for k, v in prof.timer.seconds.items()})
    # memory per particle of each built-in scene, as shipped
    for name in builtin_scenes():
        try:
            scene = load_scene(name)
            t = time.perf_counter()
            sim = make_simulation(scene)
            build_s = time.perf_counter() - t
            grid = getattr(sim, "grid", None)
            gb = grid_nbytes(grid) if grid is not None else 0
            cap = max(sim.state.capacity, 1)
            rec.add(f"scene {name}", {"scene": name, "model": scene["scene"]["model"]}, None, "none",
                    None, None, 0, 0, sim.n, precision=sim.precision, capacity=cap,
                    state_bytes_per_particle=int(sim.state.nbytes_per_particle()),
                    attributes=list(sim.state.names), grid_allocated=grid is not None, grid_bytes=gb,
                    grid_bytes_per_particle=gb / cap, launchers=_launchers(sim),
                    build_and_compile_s=build_s)
        except Exception as e:   # reported in the table, never dropped silently
            rec.add(f"scene {name}", {"scene": name}, None, "failed", None, None, 0, 0, 0,
                    failed=f"{type(e).__name__}: {e}", traceback=traceback.format_exc(limit=3))
    return rec


# -- Vicsek order parameter -----------------------------------------------------------------------------

@_with_threads
def case_vicsek(out, quick=False):
    rec = Recorder("vicsek", out)
    try:
        from ..models import boids  # noqa: F401
        from ..scene import load_scene
        from ..simulation import MODELS, make_simulation
        if "boids" not in MODELS:
            raise ImportError("model 'boids' is not registered")
    except Exception as e:
        rec.add("skipped", {}, None, "skipped", None, None, 0, 0, 0, skipped=f"{type(e).__name__}: {e}")
        return rec
    ns = (100, 400, 1600) if quick else (100, 400, 1600, 6400)
    samples = 60 if quick else 200
    for n in ns:
        side = math.sqrt(n / 4.0)   # Vicsek's density 4
        scene = load_scene("vicsek", [f"particles.count={n}", f"box.hi=[{side}, {side}, 1.0]",
                                      f"boids.eta={2 * math.pi}"])
        sim = make_simulation(scene)
        sim.step(1)                 # warm-up (compiles); headings are uncorrelated from step 1 on
        vals = []
        t = time.perf_counter()
        walls = []
        for _ in range(samples):
            t0 = time.perf_counter()
            sim.step(1)
            walls.append(time.perf_counter() - t0)
            vals.append(sim.observables()["order_parameter"])
        vals = np.asarray(vals)
        exact = math.sqrt(math.pi) / (2 * math.sqrt(n))
        mean, sem = float(vals.mean()), float(vals.std(ddof=1) / math.sqrt(len(vals)))
        rec.add("vicsek eta=2pi", {"eta": 2 * math.pi, "density": 4.0, "samples": samples}, abs(mean - exact) / exact,
                "relative error of <v_a> against sqrt(pi)/(2 sqrt(N))", float(np.min(walls)),
                float(np.median(walls)), samples, 1, n, precision=sim.precision, mean=mean, sem=sem, exact=exact,
                sample_wall_s=time.perf_counter() - t)
    return rec


CASES = {"harmonic": case_harmonic, "restitution": case_restitution, "precision": case_precision,
         "grid": case_grid, "composition": case_composition, "vicsek": case_vicsek}
