"""LAMMPS beside particlesim on the DEM cube: the same start, the same contact law, the same cores.

Usage (LAMMPS lives outside the project: ``python3 -m venv /work/peers/lammps &&
/work/peers/lammps/bin/pip install lammps mpich``)::

    .venv/bin/python mpi_runs/lammps_side_by_side.py --lammps-venv /work/peers/lammps
    LAMMPS_VENV=/work/peers/lammps .venv/bin/python mpi_runs/lammps_side_by_side.py --n 65536 --rounds 3

What it does:

1. Builds particlesim's ``cube`` benchmark scene (:func:`particlesim.bench.dem_scene`: the
   jittered lattice of the CUDA particles sample, ``n`` spheres of radius 1/64 and mass 1) and
   writes its start as a LAMMPS ``atom_style sphere`` data file, with an input script whose
   contact law is particlesim's (the mapping is in :func:`lammps_coefficients`).
2. Physics check: 100 steps (``--check-steps``) from that start in particlesim (float64 and
   float32) and in LAMMPS (double), with ``fix nve/sphere`` (rotation integrated, as LAMMPS
   users run it) and with ``fix nve`` (translation only: the angular velocities stay 0, which
   is particlesim's model). Prints the kinetic energies and their relative differences, and
   fails (exit 1) when LAMMPS ``fix nve`` and particlesim float64 differ by more than
   ``--tolerance`` (the walls and the dashpot's velocity differ by design, see
   :func:`write_input`), or, on the exact variant of :func:`cube_scene` (no gravity, dashpot or
   shear, elastic walls clear of the start), by more than ``--exact-tolerance`` (round-off).
3. Throughput, interleaved, best of ``--rounds``: LAMMPS at 1 and 2 MPI ranks (one OpenMP
   thread each) with its usual skin 0.004 and rebuilding its list every step; particlesim's
   ``bench_dem`` (one fresh process per case, the kernels from the on-disk cache) at 1 and 2
   threads with its default settings and with ``skin=0.004``. One table of M particle-steps/s
   with ratios, the load average before and after each case, and which skin particlesim used.

LAMMPS's figure is its ``Loop time`` (the run's steps, after its setup and first neighbour
build); particlesim's is ``bench_dem``'s best wall time of the steps (after warm-up). Both
exclude start-up and count ``n x steps`` particle-steps.

The LAMMPS venv must hold the PyPI ``lammps`` wheel (its ``lmp``, with the GRANULAR package)
and the ``mpich`` wheel (the MPI library that ``lmp`` is linked against, and ``mpiexec``).
"""
import argparse
import glob
import json
import math
import os
import re
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

#: the LAMMPS neighbour skin that the issue measured with (length units; 1/8 of a diameter)
LAMMPS_SKIN = 0.004
#: particlesim's opt-in Verlet list skin of the same length
PS_SKIN = 0.004


class Missing(SystemExit):
    """LAMMPS (or its MPI) is not where the options say: exit with the reason."""

    def __init__(self, msg):
        super().__init__(f"lammps_side_by_side: {msg}")


# -- finding LAMMPS ----------------------------------------------------------------------------

def find_lammps(venv):
    """``(lmp, mpiexec, lib_dir)`` of a venv holding the PyPI ``lammps`` and ``mpich`` wheels.

    ``lmp`` is the compiled executable inside the wheel (``bin/lmp`` is a Python wrapper of
    it); ``lib_dir`` is where mpich's ``libmpi.so.12`` lies, which ``lmp`` needs on
    ``LD_LIBRARY_PATH``."""
    if not venv:
        raise Missing("no LAMMPS given: pass --lammps-venv DIR or set LAMMPS_VENV (a venv with "
                      "`pip install lammps mpich`)")
    if not os.path.isdir(venv):
        raise Missing(f"--lammps-venv {venv}: no such directory")
    lmps = sorted(glob.glob(os.path.join(venv, "lib", "python*", "site-packages", "lammps", "lmp")))
    if not lmps:
        raise Missing(f"--lammps-venv {venv}: no lib/python*/site-packages/lammps/lmp "
                      "(install the PyPI `lammps` wheel there)")
    mpiexec = os.path.join(venv, "bin", "mpiexec")
    libmpi = glob.glob(os.path.join(venv, "lib", "libmpi.so*"))
    if not os.path.exists(mpiexec) or not libmpi:
        raise Missing(f"--lammps-venv {venv}: no bin/mpiexec or lib/libmpi.so* (install the PyPI "
                      "`mpich` wheel there: the LAMMPS wheel's MPI build links against it)")
    return lmps[0], mpiexec, os.path.dirname(libmpi[0])


def lammps_env(lib_dir):
    env = dict(os.environ)
    env["LD_LIBRARY_PATH"] = lib_dir + (":" + env["LD_LIBRARY_PATH"] if env.get("LD_LIBRARY_PATH") else "")
    # one OpenMP thread per rank: the wheel's OPENMP package is not used (no -sf omp), and
    # MPI ranks are the parallelism measured here
    env["OMP_NUM_THREADS"] = "1"
    for k in ("NUMBA_ENABLE_CUDASIM", "NUMBA_NUM_THREADS"):
        env.pop(k, None)
    return env


# -- the scene, the data file and the input script ---------------------------------------------

#: how far the walls of the exact check's box stand clear of the start region (length units;
#: more than the lattice's jitter, so no sphere starts beyond a wall plane)
CLEARANCE = 0.001


def cube_scene(n, precision="float64", exact=False):
    """particlesim's cube benchmark scene with ``n`` spheres (:func:`particlesim.bench.dem_scene`).

    ``exact``: the same lattice with the parts where the two codes differ by design taken out:
    no gravity, no dashpot or shear, elastic walls moved ``CLEARANCE`` out, clear of the start
    (particlesim clamps a centre onto a wall, LAMMPS's ``wall/reflect`` mirrors it). What is left
    (the springs, velocity Verlet, the contact search) must agree to round-off."""
    from particlesim.bench import dem_scene
    from particlesim.scene import load_scene
    base = dem_scene(n, precision=precision)
    if not exact:
        return base
    lo, hi, r = base["box"]["lo"], base["box"]["hi"], float(base["particles"]["radius"])
    vec = lambda v: "[" + ", ".join(f"{float(x):.17g}" for x in v) + "]"  # noqa: E731
    return load_scene("cube", [
        f"particles.count={n}", f"scene.precision='{precision}'",
        f"box.lo={vec(lo - CLEARANCE)}", f"box.hi={vec(hi + CLEARANCE)}",
        f"particles.region_lo={vec(lo + r)}", f"particles.region_hi={vec(hi - r)}",
        "scene.gravity=[0.0, 0.0, 0.0]", "collisions.damping=0.0", "collisions.shear=0.0",
        "box.wall_restitution=1.0"])


def cube_start(scene):
    """The start of ``scene`` (float64 host arrays, in id order):
    ``(pos (n, 3), vel (n, 3), radius, mass)``."""
    from particlesim.models.particles import initial_particles
    pos, vel, radius, mass, ids = initial_particles(scene, spheres=True)
    r, m = np.unique(radius), np.unique(mass)
    if len(r) != 1 or len(m) != 1:
        raise SystemExit("lammps_side_by_side: the cube scene is expected to hold equal spheres")
    order = np.argsort(ids)
    return np.asarray(pos, float)[order], np.asarray(vel, float)[order], float(r[0]), float(m[0])


def lammps_coefficients(scene, mass):
    """``pair_style gran/hooke`` arguments for particlesim's contact law.

    particlesim (models/dem/kernels.py): ``F = -k_n (D - d) n + eta v_rel + k_t v_t`` with
    ``eta`` on the whole relative velocity and ``k_t`` on its tangential part. LAMMPS
    gran/hooke: ``F_n = k_n delta n - m_eff gamma_n v_n``, ``F_t = -m_eff gamma_t v_t`` (no
    tangential spring for ``Kt = 0``, capped at ``xmu |F_n|``). So ``Kn = k_n``,
    ``gamma_n = eta / m_eff`` and ``gamma_t = (eta + k_t) / m_eff``; ``xmu`` = 1000 keeps the
    Coulomb cap out of the way (particlesim has none).
    """
    c = scene["collisions"]
    if c["restitution"] is not None or c["attraction"]:
        raise SystemExit("lammps_side_by_side: the mapping covers damping and shear only "
                         "(no restitution, no attraction)")
    m_eff = mass * mass / (mass + mass)
    eta = float(c["damping"] or 0.0)
    return {"Kn": float(c["stiffness"]), "Kt": 0.0, "gamma_n": eta / m_eff,
            "gamma_t": (eta + float(c["shear"])) / m_eff, "xmu": 1000.0, "dampflag": 1}


def write_data(path, scene, pos, vel, radius, mass):
    """A LAMMPS data file (``atom_style sphere``: id type diameter density x y z)."""
    lo, hi = scene["box"]["lo"], scene["box"]["hi"]
    density = mass / (4.0 / 3.0 * math.pi * radius ** 3)
    n = len(pos)
    with open(path, "w") as f:
        f.write(f"particlesim cube scene, {n} spheres (lammps_side_by_side.py)\n\n{n} atoms\n1 atom types\n\n")
        for a, name in enumerate("xyz"):
            f.write(f"{lo[a]:.17g} {hi[a]:.17g} {name}lo {name}hi\n")
        f.write("\nAtoms # sphere\n\n")
        f.writelines(f"{i + 1} 1 {2 * radius:.17g} {density:.17g} {p[0]:.17g} {p[1]:.17g} {p[2]:.17g}\n"
                     for i, p in enumerate(pos))
        f.write("\nVelocities\n\n")
        f.writelines(f"{i + 1} {v[0]:.17g} {v[1]:.17g} {v[2]:.17g} 0 0 0\n" for i, v in enumerate(vel))


def write_input(path, data, scene, radius, coeffs, steps, skin, every_step, rotation, contacts=True):
    """The LAMMPS input: the cube's box, walls, gravity, step and contact law.

    Differences by design: ``fix wall/reflect`` at ``lo + r`` and ``hi - r`` mirrors a centre
    that crossed the plane and reverses its velocity elastically, where particlesim clamps the
    centre onto the plane and reverses with the scene's ``wall_restitution`` (0.5 in the cube);
    LAMMPS's dashpot sees the half-step velocity, particlesim's the predicted full-step one
    (``k_verlet_drift_predict``).

    ``skin``: the neighbour skin; ``every_step``: rebuild the list at every step (no check);
    ``rotation``: ``fix nve/sphere`` (else ``fix nve``: the spheres never turn); ``contacts``:
    also count the contact pairs at the first and last step (a pair pass each: left out of the
    timed runs)."""
    s, box = scene["scene"], scene["box"]
    if any(b != "reflect" for b in box["boundary"]):
        raise SystemExit("lammps_side_by_side: the cube scene is expected to have reflecting walls")
    g = np.asarray(s["gravity"], float)
    gmag = float(np.linalg.norm(g))
    lo, hi = box["lo"], box["hi"]
    # particlesim's walls hold the centres in [lo + r, hi - r]
    walls = " ".join(f"{a}lo {lo[i] + radius:.17g} {a}hi {hi[i] - radius:.17g}" for i, a in enumerate("xyz"))
    c = coeffs
    neigh = (f"neigh_modify delay 0 every 1 check {'no' if every_step else 'yes'}")
    lines = [
        "units lj", "atom_style sphere", "boundary f f f", "comm_modify vel yes",
        f"read_data {data}",
        "pair_style gran/hooke " + " ".join(f"{c[k]:.17g}" for k in ("Kn", "Kt", "gamma_n", "gamma_t", "xmu"))
        + f" {c['dampflag']}",
        "pair_coeff * *",
        f"neighbor {skin:.17g} bin", neigh,
        f"timestep {float(s['dt']):.17g}",
        f"fix integrate all {'nve/sphere' if rotation else 'nve'}",
    ] + ([f"fix fall all gravity {gmag:.17g} vector " + " ".join(f"{x / gmag:.17g}" for x in g)]
         if gmag > 0 else []) + [
        f"fix walls all wall/reflect {walls}",
        "compute ke all ke", "compute rot all erotate/sphere",
    ] + (["compute nc all contact/atom", "compute ncsum all reduce sum c_nc"] if contacts else []) + [
        "thermo_style custom step c_ke c_rot" + (" c_ncsum" if contacts else ""),
        "thermo_modify norm no format float %.12g",
        f"thermo {steps}",
        f"run {steps}",
    ]
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


# -- running LAMMPS ----------------------------------------------------------------------------

LOOP = re.compile(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms")


def run_lammps(lmp, mpiexec, lib_dir, ranks, inp, log):
    """Run ``inp`` on ``ranks`` MPI ranks; returns ``{loop_s, steps, atoms, ke, erot, contacts,
    neighbours, builds}`` from its log."""
    cmd = [mpiexec, "-n", str(ranks), lmp, "-in", inp, "-log", log, "-screen", "none", "-nocite"]
    p = subprocess.run(cmd, env=lammps_env(lib_dir), capture_output=True, text=True, cwd=os.path.dirname(inp))
    text = open(log).read() if os.path.exists(log) else ""
    m = LOOP.search(text)
    if p.returncode != 0 or m is None:
        tail = "\n".join((text + p.stdout + p.stderr).strip().splitlines()[-15:])
        raise SystemExit(f"lammps_side_by_side: LAMMPS failed ({' '.join(cmd)}), exit {p.returncode}:\n{tail}")
    out = {"loop_s": float(m.group(1)), "steps": int(m.group(3)), "atoms": int(m.group(4))}
    # "N% CPU use with R MPI tasks": each rank's CPU time over the loop's wall time, averaged
    cpu = re.search(r"([0-9.]+)% CPU use with (\d+) MPI tasks x (\d+) OpenMP", text)
    out["cpu_s"] = (float(cpu.group(1)) / 100 * out["loop_s"] * int(cpu.group(2)) * int(cpu.group(3))
                    if cpu else None)
    # the thermo line of the last step: step ke erot [contacts]
    rows = re.findall(r"^\s*(\d+)((?:\s+[-+0-9.eE]+){2,3})\s*$", text[:m.start()], re.M)
    cols = [float(x) for x in rows[-1][1].split()]
    out.update(ke=cols[0], erot=cols[1],
               contacts=cols[2] / 2 if len(cols) > 2 else None)  # contact/atom counts each pair twice
    nb = re.search(r"Ave neighs/atom = ([0-9.eE+-]+)", text)
    nd = re.search(r"Neighbor list builds = (\d+)", text)
    out.update(neighbours_per_atom=float(nb.group(1)) if nb else None, builds=int(nd.group(1)) if nd else None)
    return out


# -- running particlesim -----------------------------------------------------------------------

# bench_dem reports wall time only; on a loaded machine the process CPU time of the timed
# steps says more, so the child records (steps, wall, CPU) of every Engine.step call and keeps
# the timed one (the call of ``steps`` steps whose wall time is the record's best).
_PS_BENCH = """
import json, sys, time
from particlesim import engine
from particlesim.bench import bench_dem
calls, step = [], engine.Engine.step
def timed_step(self, nsteps=1):
    w, c = time.perf_counter(), time.process_time()
    out = step(self, nsteps)
    calls.append((nsteps, time.perf_counter() - w, time.process_time() - c))
    return out
engine.Engine.step = timed_step
kw = json.loads(sys.argv[1])
r = bench_dem(**kw)
timed = [c for c in calls if c[0] == r["steps"]]
r["cpu_s"] = min(timed, key=lambda c: abs(c[1] - r["wall_s_min"]))[2] if timed else None
print("RECORD " + json.dumps(r))
"""


def ps_env(threads):
    env = dict(os.environ)
    env["NUMBA_NUM_THREADS"] = str(threads)
    env.pop("NUMBA_ENABLE_CUDASIM", None)  # the real CPU backend
    env.setdefault("PARTICLESIM_CACHE_DIR", os.path.join(ROOT, ".cache", "particlesim"))
    return env


def run_particlesim(python, threads, kw):
    """``bench_dem(**kw)`` in a fresh process on ``threads`` threads; its record."""
    p = subprocess.run([python, "-c", _PS_BENCH, json.dumps(kw)], env=ps_env(threads), capture_output=True,
                       text=True, cwd=ROOT)
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("RECORD ")]
    if p.returncode != 0 or not line:
        raise SystemExit(f"lammps_side_by_side: particlesim bench_dem({kw}) failed, exit {p.returncode}:\n"
                         + "\n".join((p.stdout + p.stderr).strip().splitlines()[-15:]))
    return json.loads(line[-1][len("RECORD "):])


def ps_kinetic_energy(scene, steps, precision):
    """Kinetic energy (and contact pairs) after ``steps`` steps of ``scene`` with particlesim's
    default settings, in this process (1 thread is enough for the check)."""
    from scipy.spatial import cKDTree
    from particlesim.simulation import Simulation
    sim = Simulation(scene, backend="cpu", precision=precision)
    sim.step(steps)
    h = sim.host_state(("pos", "vel"))
    m, r = float(scene["particles"]["mass"]), float(scene["particles"]["radius"])
    v = np.asarray(h["vel"], float)
    pairs = cKDTree(np.asarray(h["pos"], float)).query_pairs(2 * r, output_type="ndarray")
    return {"ke": 0.5 * m * float((v * v).sum()), "contacts": len(pairs)}


def load():
    with open("/proc/loadavg") as f:
        return f.read().split()[0]


# -- the whole comparison ----------------------------------------------------------------------

def physics_check(args, paths, lammps):
    """Kinetic energy after ``--check-steps`` steps, particlesim against LAMMPS, on the cube's
    start (to ``--tolerance``) and on the exact variant of :func:`cube_scene` (to
    ``--exact-tolerance``). Returns the results, ``ok`` when both hold."""
    lmp, mpiexec, lib_dir = lammps
    out = {}
    for rot in (True, False):
        name = "nve_sphere" if rot else "nve"
        inp = os.path.join(args.out, f"check_{name}.in")
        write_input(inp, paths["data"], paths["scene"], paths["radius"], paths["coeffs"], args.check_steps,
                    LAMMPS_SKIN, False, rot)
        out["lammps_" + name] = run_lammps(lmp, mpiexec, lib_dir, 1, inp, inp[:-3] + ".log")
    for prec in ("float64", "float32"):
        out["particlesim_" + prec] = ps_kinetic_energy(cube_scene(args.n, prec), args.check_steps, prec)
    # the exact variant
    ex = cube_scene(args.n, "float64", exact=True)
    pos, vel, radius, mass = cube_start(ex)
    data, inp = os.path.join(args.out, "exact.data"), os.path.join(args.out, "check_exact_nve.in")
    write_data(data, ex, pos, vel, radius, mass)
    write_input(inp, data, ex, radius, lammps_coefficients(ex, mass), args.check_steps, LAMMPS_SKIN, False, False)
    out["lammps_exact_nve"] = run_lammps(lmp, mpiexec, lib_dir, 1, inp, inp[:-3] + ".log")
    out["particlesim_exact_float64"] = ps_kinetic_energy(ex, args.check_steps, "float64")

    ref = out["particlesim_float64"]["ke"]
    print(f"\nKinetic energy after {args.check_steps} steps from the same start (n = {args.n}):")
    rows = [("particlesim float64 (no rotation)", out["particlesim_float64"], ref),
            ("particlesim float32 (no rotation)", out["particlesim_float32"], ref),
            ("LAMMPS double, fix nve (no rotation)", out["lammps_nve"], ref),
            ("LAMMPS double, fix nve/sphere (rotation)", out["lammps_nve_sphere"], ref),
            ("exact variant: particlesim float64", out["particlesim_exact_float64"], None),
            ("exact variant: LAMMPS fix nve", out["lammps_exact_nve"], out["particlesim_exact_float64"]["ke"])]
    print(f"{'run':44s} {'kinetic energy':>18s} {'vs float64':>11s} {'contact pairs':>14s}")
    for label, r, base in rows:
        extra = f"   (+ rotational {r['erot']:.6g})" if r.get("erot") else ""
        rel = f"{(r['ke'] - base) / base:+11.2e}" if base else f"{'':11s}"
        print(f"{label:44s} {r['ke']:18.12g} {rel} {r['contacts']:14.0f}{extra}")
    diff = abs(out["lammps_nve"]["ke"] - ref) / ref
    ex_ref = out["particlesim_exact_float64"]["ke"]
    ex_diff = abs(out["lammps_exact_nve"]["ke"] - ex_ref) / ex_ref
    out["ok"] = diff <= args.tolerance and ex_diff <= args.exact_tolerance
    print(f"LAMMPS fix nve vs particlesim float64: {diff:.2e} relative "
          f"({'within' if diff <= args.tolerance else 'OUTSIDE'} the tolerance {args.tolerance:g}); "
          f"exact variant {ex_diff:.2e} ({'within' if ex_diff <= args.exact_tolerance else 'OUTSIDE'} "
          f"{args.exact_tolerance:g})")
    return out


def throughput(args, paths, lammps):
    lmp, mpiexec, lib_dir = lammps
    cases = []
    for ranks in (1, 2):
        for every in (False, True):
            label = f"LAMMPS {ranks} rank{'s' if ranks > 1 else ''}, " + (
                f"skin {LAMMPS_SKIN:g} rebuilt every step" if every else f"skin {LAMMPS_SKIN:g} (rebuilt when needed)")
            inp = os.path.join(args.out, f"bench_r{ranks}_{'every' if every else 'check'}.in")
            write_input(inp, paths["data"], paths["scene"], paths["radius"], paths["coeffs"], args.steps,
                        LAMMPS_SKIN, every, True, contacts=False)
            cases.append(("lammps", ranks, label, inp))
    for threads in (1, 2):
        for skin in (None, PS_SKIN):
            kw = {"n": args.n, "steps": args.steps, "repeats": 1}
            if skin is not None:
                kw["skin"] = skin
            label = f"particlesim {threads} thread{'s' if threads > 1 else ''}, " + (
                "default settings" if skin is None else f"skin={skin:g}")
            cases.append(("particlesim", threads, label, kw))
    best = {c[2]: None for c in cases}
    for rnd in range(args.rounds):
        for kind, cores, label, what in cases:
            before = load()
            t0 = time.perf_counter()
            if kind == "lammps":
                r = run_lammps(lmp, mpiexec, lib_dir, cores, what, what[:-3] + f".r{rnd}.log")
                rate = r["atoms"] * r["steps"] / r["loop_s"]
                cpu_rate = r["atoms"] * r["steps"] / r["cpu_s"] if r["cpu_s"] else None
                info = f"{r['builds']} list rebuilds after setup's, {r['neighbours_per_atom']:.2f} neighbours/atom"
            else:
                r = run_particlesim(args.python, cores, what)
                rate = r["particle_steps_per_s"]
                cpu_rate = r["n"] * r["steps"] / r["cpu_s"] if r.get("cpu_s") else None
                vl = r.get("verlet_list")
                info = (f"skin {r['skin']:g}" + (f" ({r['skin_choice']})" if r.get("skin_choice") else "") + ": "
                        + (f"{vl['builds']} builds in {vl['passes']} passes" + (" (half list)" if vl.get("half") else "")
                           if vl else "no list, grid every step")
                        + f"; {r.get('threading')}")
            after = load()
            cpu_txt = f"{cpu_rate / 1e6:.2f}" if cpu_rate else "-"
            print(f"  round {rnd + 1} {label:52s} {rate / 1e6:7.2f} M (per CPU-second {cpu_txt} M)  "
                  f"load {before} -> {after}  ({time.perf_counter() - t0:.1f} s; {info})", flush=True)
            b = best[label]
            if b is None or rate > b["rate"]:
                best[label] = {"rate": rate, "cpu_rate": cpu_rate, "load": f"{before} -> {after}", "info": info,
                               "cores": cores, "kind": kind}
    return best


def print_table(best, n, steps, rounds):
    ref = {c: best[f"LAMMPS {c} rank{'s' if c > 1 else ''}, skin {LAMMPS_SKIN:g} (rebuilt when needed)"]["rate"]
           for c in (1, 2)}
    print(f"\nDEM cube, {n} spheres, {steps} steps, best of {rounds} interleaved rounds "
          f"(M particle-steps/s; ratio: to LAMMPS with its skin on the same cores)")
    print("| run | cores | M particle-steps/s | ratio | M per CPU-second | load (1-min avg) before -> after | notes |")
    print("|---|---|---|---|---|---|---|")
    for label, b in best.items():
        cpu = f"{b['cpu_rate'] / 1e6:.2f}" if b.get("cpu_rate") else "-"
        print(f"| {label} | {b['cores']} | {b['rate'] / 1e6:.2f} | {b['rate'] / ref[b['cores']]:.2f} | {cpu} | "
              f"{b['load']} | {b['info']} |")
    print("(M per CPU-second: particle-steps over the CPU time of the timed steps, all threads or ranks; the load "
          "inflates it less than the wall figure. MPICH ranks poll while they wait, which counts as CPU time.)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lammps-venv", default=os.environ.get("LAMMPS_VENV"),
                    help="venv with `pip install lammps mpich` (default: $LAMMPS_VENV)")
    ap.add_argument("--n", type=int, default=65536, help="spheres (default 65536)")
    ap.add_argument("--steps", type=int, default=100, help="steps per timed run (default 100)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds; the best of each case is kept")
    ap.add_argument("--check-steps", type=int, default=100, help="steps of the kinetic-energy check")
    ap.add_argument("--tolerance", type=float, default=3e-3,
                    help="largest relative kinetic-energy difference, LAMMPS fix nve vs particlesim float64 "
                         "(default 3e-3: the walls differ, and the dashpot sees the half-step velocity in "
                         "LAMMPS, the predicted full-step one in particlesim; 1.6e-3 at n = 4096)")
    ap.add_argument("--exact-tolerance", type=float, default=1e-9,
                    help="the same for the exact variant (no gravity, damping or shear, walls clear of the "
                         "start): only round-off is left")
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "lammps_side_by_side"),
                    help="folder for the data file, input scripts and logs")
    ap.add_argument("--python", default=sys.executable, help="the Python that runs particlesim's bench_dem")
    ap.add_argument("--skip-bench", action="store_true", help="only the physics check")
    ap.add_argument("--json", help="also write every result to this file")
    args = ap.parse_args(argv)
    lammps = find_lammps(args.lammps_venv)
    os.makedirs(args.out, exist_ok=True)
    args.out = os.path.abspath(args.out)

    scene = cube_scene(args.n)
    pos, vel, radius, mass = cube_start(scene)
    coeffs = lammps_coefficients(scene, mass)
    data = os.path.join(args.out, "cube.data")
    write_data(data, scene, pos, vel, radius, mass)
    paths = {"data": data, "scene": scene, "radius": radius, "coeffs": coeffs}
    print(f"start: particlesim's cube benchmark scene, {args.n} spheres, radius {radius:g}, mass {mass:g}, "
          f"dt {scene['scene']['dt']:g} -> {data}")
    print("contact law: pair_style gran/hooke {Kn:g} {Kt:g} {gamma_n:g} {gamma_t:g} {xmu:g} {dampflag}".format(**coeffs)
          + f" (particlesim stiffness {scene['collisions']['stiffness']:g}, damping {scene['collisions']['damping']:g}, "
          f"shear {scene['collisions']['shear']:g}, m_eff {mass / 2:g})")

    result = {"n": args.n, "coefficients": coeffs, "check": physics_check(args, paths, lammps)}
    if not args.skip_bench:
        print(f"\nthroughput ({args.rounds} interleaved rounds, {args.steps} steps each):")
        best = throughput(args, paths, lammps)
        print_table(best, args.n, args.steps, args.rounds)
        result["throughput"] = best
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2, default=str)
    return 0 if result["check"]["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
