"""Strong scaling of the n-body ring: ``mpirun -n P python mpi_runs/nbody_ring.py --n 65536``.

Times the collective all-pairs field pass (``NBodyModel.field``, the ring algorithm of
``particlesim/models/nbody/model.py``: each rank's packed block travels round the ring with
non-blocking sends overlapped by the tile pass) of one Plummer sphere, best of ``--repeat``
after a compiling warm-up pass, and prints one JSON line from rank 0: ranks, threads per
rank, seconds per pass, G interactions/s over all ranks (N^2 per pass) and the bodies per
rank. Run it at P = 1 and P = 2 with the same ``--threads`` to get the parallel efficiency
``t(1) / (P t(P))``.
"""
import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=65536)
    ap.add_argument("--precision", choices=("float32", "float64"), default="float32")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1, help="numba threads per rank")
    a = ap.parse_args(argv)

    import numba
    from mpi4py import MPI

    from particlesim.mpi.driver import MPISimulation
    from particlesim.scene import validate

    numba.set_num_threads(min(a.threads, numba.config.NUMBA_NUM_THREADS))
    comm = MPI.COMM_WORLD
    sc = validate({"scene": {"model": "nbody", "name": "nbody-ring", "dt": 0.001, "precision": a.precision,
                             "seed": 1},
                   "box": {"lo": [-4.0] * 3, "hi": [4.0] * 3, "boundary": "open"},
                   "nbody": {"init": "plummer", "count": a.n, "softening": 0.01}}, "<nbody ring bench>")
    par = MPISimulation(sc)
    model = par.sim
    model.field("bench")           # compiles the kernels on every rank
    best = float("inf")
    for _ in range(a.repeat):
        comm.Barrier()
        t = time.perf_counter()
        model.field("bench")
        comm.Barrier()
        best = min(best, time.perf_counter() - t)
    counts = comm.gather(int(model.ctx.n_owned), root=0)
    if comm.rank == 0:
        print(json.dumps({"ranks": comm.size, "threads_per_rank": numba.get_num_threads(), "n": a.n,
                          "precision": a.precision, "seconds_per_pass": best,
                          "g_interactions_per_s": a.n * a.n / best / 1e9, "bodies_per_rank": counts}))


if __name__ == "__main__":
    main()
