"""MPI slab decomposition: ``mpirun -n P particlesim run SCENE`` gives the serial answer, faster.

The box is cut into P slabs along one axis; each rank owns the particles of its slab,
receives the particles within one interaction range of its faces as ghosts every step
(:mod:`.halo`), hands particles that left its slab to their new owner (:mod:`.migrate`),
and shifts its slab boundaries to even out the particle counts (:mod:`.decomposition`).
:class:`~particlesim.mpi.driver.MPISimulation` composes any model's Simulation with
these steps; output is gathered to rank 0 and written as the serial H5MD file.
See ``docs/mpi.md``.

``mpi4py`` is imported only by the functions here that need it (and by the modules of this
package), so serial runs never load MPI.
"""
import os
import sys
import traceback

#: environment variables MPI launchers set to the job size (OpenMPI, MPICH/Hydra, PMIx, Slurm)
_SIZE_VARS = ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE", "MPI_LOCALNRANKS")


def launched_size():
    """The MPI job size as the launcher announced it (1 when not launched by mpirun/srun).

    Read from the environment, so it costs nothing and imports nothing.
    """
    for v in _SIZE_VARS:
        s = os.environ.get(v)
        if s and s.isdigit():
            return int(s)
    return 1


def world():
    """``MPI.COMM_WORLD`` (imports mpi4py)."""
    from mpi4py import MPI
    return MPI.COMM_WORLD


def abort_on_exception(fn, *args, comm=None, **kw):
    """Run ``fn(*args, **kw)``; an exception on any rank aborts the whole job with its message.

    Like ``python -m mpi4py``: the traceback goes to stderr prefixed with the rank, then
    ``MPI_Abort`` ends every rank, so one failing rank never leaves the others waiting in a
    collective. ``SystemExit`` passes through (an exit status is not a failure).
    """
    try:
        return fn(*args, **kw)
    except SystemExit:
        raise
    except BaseException:  # noqa: BLE001 - every failure must end the job
        comm = comm or world()
        msg = traceback.format_exc()
        sys.stderr.write("".join(f"[rank {comm.rank}/{comm.size}] {line}\n" for line in msg.splitlines()))
        sys.stderr.write(f"[rank {comm.rank}/{comm.size}] aborting the MPI job (MPI_Abort)\n")
        sys.stderr.flush()
        sys.stdout.flush()
        comm.Abort(1)
