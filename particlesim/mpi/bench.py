"""MPI benchmark of the cube scene: ``mpirun -n P python -m particlesim.mpi.bench --n N --steps S``.

Times ``S`` steps after a warm-up (compilation excluded) and reports, on rank 0, one JSON
record: wall seconds (the slowest rank), particle-steps per second, the time spent in the
MPI exchange (migration, halo, balance), the bytes each rank sent per step, the per-rank
particle and ghost counts, and numba threads per rank. With one process and no mpirun it
runs the plain serial Simulation (``--serial``) for the baseline.
"""
import argparse
import json
import os
import platform
import sys
import time

import numba


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m particlesim.mpi.bench")
    p.add_argument("--n", type=int, default=1 << 20)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--repeats", type=int, default=3, help="timed chunks of --steps; the fastest counts")
    p.add_argument("--precision", default="float32")
    p.add_argument("--threads", type=int, default=0, help="numba threads per rank (0: cores / ranks)")
    p.add_argument("--serial", action="store_true", help="plain Simulation, no MPI")
    a = p.parse_args(argv)
    from ..bench import dem_scene
    scene = dem_scene(a.n, precision=a.precision)
    rec = {"case": "dem-cube", "n": a.n, "steps": a.steps, "precision": a.precision,
           "machine": platform.processor() or platform.machine(), "cpu_count": os.cpu_count()}
    if a.serial:
        from ..simulation import Simulation
        if a.threads:
            numba.set_num_threads(a.threads)
        sim = Simulation(scene, precision=a.precision)
        sim.step(a.warmup)
        walls = []
        for _ in range(a.repeats):
            t = time.perf_counter()
            sim.step(a.steps)
            walls.append(time.perf_counter() - t)
        wall = min(walls)
        rec.update(repeats=a.repeats, ranks=1, mode="serial", threads=numba.get_num_threads(), wall_s=wall,
                   particle_steps_per_s=a.n * a.steps / wall, bytes_per_step=0)
        print(json.dumps(rec))
        return 0
    from mpi4py import MPI
    from .driver import MPISimulation
    comm = MPI.COMM_WORLD
    if a.threads:
        scene["mpi"]["threads"] = a.threads
    sim = MPISimulation(scene, precision=a.precision)
    sim.step(a.warmup)
    walls = []
    for _ in range(a.repeats):
        sim.traffic.reset()
        sim.exchange_s = 0.0
        comm.Barrier()
        t = time.perf_counter()
        sim.step(a.steps)
        walls.append(comm.allreduce(time.perf_counter() - t, op=MPI.MAX))
    wall = min(walls)
    sent = sum(sim.traffic.bytes.values()) / a.steps
    info = comm.gather({"rank": comm.rank, "owned": sim.sim.state.n, "ghosts": sim.n_ghost,
                        "bytes_per_step": sent, "exchange_s_per_step": sim.exchange_s / a.steps,
                        "migrated_per_step": sim.traffic.particles["migrate"] / a.steps,
                        "threads": sim.threads}, root=0)
    if comm.rank == 0:
        rec.update(ranks=comm.size, mode="mpi", repeats=a.repeats, walls_s=walls, threads=sim.threads, wall_s=wall,
                   particle_steps_per_s=a.n * a.steps / wall,
                   bytes_per_step=sum(r["bytes_per_step"] for r in info),
                   bounds=sim.dec.bounds.tolist(), axis="xyz"[sim.dec.axis], per_rank=info)
        print(json.dumps(rec))
    return 0


if __name__ == "__main__":
    sys.exit(main())
