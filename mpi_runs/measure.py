#!/usr/bin/env python3
"""One point of the scaling model's measurements (docs/mpi.md, "A scaling model"), under mpirun:

    mpirun -n P python mpi_runs/measure.py --case dem --n 262144 --steps 10 --frames 3 --dir /scratch/me
    mpirun -n P python mpi_runs/measure.py --case sph --n 65536 ...

Prints one JSON record on rank 0 (append them to a file; ``mpi_runs/model.py`` fits and projects
them). It measures, after a warm-up (compilation excluded):

* the step: ms per step of the slowest rank (best of ``--repeats`` chunks of ``--steps``), the
  time in the exchange (migration, halo, refresh, balance; the slowest rank), and the halo and
  migration traffic (bytes and particles sent per step, all ranks, by kind; ghosts per rank);
* the output: seconds per frame written by each ``[output] layout`` ("gathered": Gatherv to rank 0,
  one H5MD file; "per-rank": every rank its file plus the master), the payload (MB per frame of
  the fields written), the MB/s that gives, and the largest frame buffer a rank holds (rows).

Cases: ``dem`` is the cube scene (particlesim.bench.dem_scene: a lattice in a reflecting box,
contact cutoff = one lattice spacing); ``sph`` a uniform block of WCSPH water (cubic spline,
support 2 dx) filling the lower half of the benchmark's dam-break tank (4a x 2a x a), so that the
slabs (along x, the longest axis) hold equal shares.
"""
import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))


def sph_block(n, precision):
    """A block of water 4a x a x a (k = (n/4)^(1/3) particles across a) in the 4a x 2a x a tank."""
    from particlesim.models.sph.model import expected_speed, time_step_limit
    from particlesim.scene import validate
    k = max(2, int(round((n / 4) ** (1 / 3))))
    a = 0.05715
    raw = {"scene": {"model": "sph", "name": "sph_block", "dt": 1e-4, "precision": precision,
                     "gravity": [0.0, -9.81, 0.0], "check_every": 100},
           "box": {"lo": [0.0, 0.0, 0.0], "hi": [4 * a, 2 * a, a], "boundary": "reflect", "wall_restitution": 0.0},
           "sph": {"solver": "wcsph", "dims": 3, "spacing": a / k, "kernel": "cubic"},
           "fluid": [{"lo": [0.0, 0.0, 0.0], "hi": [4 * a, a, a]}]}
    sc = validate(raw, "<sph block>")
    raw["scene"]["dt"] = float(time_step_limit(sc, expected_speed(sc), 9.81))
    raw["sph"]["adaptive_dt"] = False
    return validate(raw, "<sph block>")


def main(argv=None):
    p = argparse.ArgumentParser(prog="mpi_runs/measure.py")
    p.add_argument("--case", choices=("dem", "sph"), default="dem")
    p.add_argument("--n", type=int, default=1 << 18)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--frames", type=int, default=3, help="frames written per layout (0: no I/O)")
    p.add_argument("--precision", default="float32")
    p.add_argument("--dir", default=None, help="where the frames go (default: a temporary directory)")
    a = p.parse_args(argv)
    from mpi4py import MPI

    from particlesim.mpi.driver import MPISimulation
    comm = MPI.COMM_WORLD
    if a.case == "dem":
        from particlesim.bench import dem_scene
        scene = dem_scene(a.n, precision=a.precision)
    else:
        scene = sph_block(a.n, a.precision)
    par = MPISimulation(scene, precision=a.precision)
    par.step(a.warmup)
    walls, exch = [], []
    for _ in range(a.repeats):
        par.traffic.reset()
        par.exchange_s = 0.0
        comm.Barrier()
        t = time.perf_counter()
        par.step(a.steps)
        walls.append(comm.allreduce(time.perf_counter() - t, op=MPI.MAX))
        exch.append(comm.allreduce(par.exchange_s, op=MPI.MAX))
    best = min(range(a.repeats), key=lambda i: walls[i])
    tr = par.traffic   # of the last chunk
    kinds = {k: comm.allreduce(v, op=MPI.SUM) / a.steps for k, v in tr.bytes.items()}
    parts = {k: comm.allreduce(v, op=MPI.SUM) / a.steps for k, v in tr.particles.items()}
    ghosts = comm.gather(int(par.n_ghost), root=0)
    owned = comm.gather(int(par.sim.state.n), root=0)
    n = par.n
    rec = {"case": a.case, "ranks": comm.size, "n": n, "steps": a.steps, "precision": a.precision,
           "machine": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
           "threads": par.threads, "ms_per_step": walls[best] / a.steps * 1e3,
           "exchange_ms_per_step": exch[best] / a.steps * 1e3, "walls_s": walls,
           "bytes_per_step": kinds, "particles_per_step": parts, "ghosts": ghosts, "owned": owned,
           "axis": "xyz"[par.dec.axis], "slab_cells": int(par.dec.g), "layers": int(par.dec.layers),
           "load_before": os.getloadavg()[0]}
    if a.frames:
        d = comm.bcast((a.dir and os.path.abspath(a.dir)) or tempfile.mkdtemp(prefix="ps-measure-")
                       if comm.rank == 0 else None, root=0)
        if comm.rank == 0:
            os.makedirs(d, exist_ok=True)
        comm.Barrier()
        for layout in ("gathered", "per-rank"):
            par.scene["output"]["layout"] = layout
            path = os.path.join(d, f"{a.case}-P{comm.size}-{layout}.h5")
            w = par.open_writer(path, overwrite=True)
            per = []
            for _ in range(a.frames):
                par.step(1)
                comm.Barrier()
                t = time.perf_counter()
                par.write_frame(w)
                per.append(comm.allreduce(time.perf_counter() - t, op=MPI.MAX))
            w.close()
            comm.Barrier()
            size = 0
            if comm.rank == 0:
                size = os.path.getsize(path)
                rd = path + ".ranks"
                if os.path.isdir(rd):
                    size += sum(os.path.getsize(os.path.join(rd, f)) for f in os.listdir(rd))
            peak = getattr(w, "peak_buffer_rows", None)
            rows = comm.allreduce(max(peak.values()) if peak else (n if comm.rank == 0 else 0), op=MPI.MAX)
            payload = n * (3 + 3) * (4 if a.precision == "float32" else 8) + n * 8   # position, velocity, id
            rec[f"write_{layout}"] = {"s_per_frame": min(per), "frames_s": per, "payload_mb": payload / 1e6,
                                      "mb_per_s": payload / 1e6 / min(per), "file_mb": size / 1e6,
                                      "largest_rank_buffer_rows": rows}
        if comm.rank == 0 and not a.dir:
            shutil.rmtree(d, ignore_errors=True)
    rec["load_after"] = os.getloadavg()[0]
    if comm.rank == 0:
        print(json.dumps(rec), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
