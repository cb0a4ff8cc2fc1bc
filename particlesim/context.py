"""The step context: what a model's step asks of the run it is part of.

A model's step is written once against this interface; the serial run
(:class:`SerialContext`) and the MPI slab run (:class:`particlesim.mpi.driver.MPISimulation`)
implement it, so a model runs under ``mpirun`` with no special case:

``pair_pass(reads, reuse)``
    a ``with`` block around the passes of one step that read neighbours. Serially nothing
    happens. Under MPI the particles that left the slab migrate to their owners and the
    ghosts arrive first (or, while every rank keeps its Verlet list, the ghosts' ``reads``
    are re-sent); inside the block ``state.n`` counts owned particles plus ghosts, the
    owned ones first (``n_owned``). The block yields the ``reuse`` the model gives its
    Verlet list (see :meth:`particlesim.neighbour_list.VerletList.update`).
``refresh(names)``
    between two passes of the block: the ghosts' copies of ``names`` take their owners'
    new values (a density computed in the first pass, read by the second).
``migrate()``
    for a step with no neighbour pass: the particles that left the slab move to their owners.
``allreduce(value, op)``
    a number (or a NumPy array, summed) combined over the ranks: 'sum', 'max' or 'min'.
``share(m)``
    ``(k0, k1)``: the part ``k0 .. k1-1`` of ``m`` new particles this rank creates (the same
    ``m`` on every rank: ids, random numbers and attributes follow from ``k``, never from
    the rank, so the union over the ranks is the serial set).
"""
from contextlib import contextmanager

import numpy as np


class SerialContext:
    """The context of a run on one process: every call is the identity."""

    size = 1
    rank = 0
    parallel = False

    def __init__(self, sim=None):
        self.sim = sim

    @property
    def n_owned(self):
        return self.sim.state.n

    @contextmanager
    def pair_pass(self, reads=(), reuse=None):
        yield reuse

    def refresh(self, names):
        pass

    def migrate(self):
        pass

    def allreduce(self, value, op="sum"):
        return value

    def share(self, m):
        return 0, m


def combine(comm, value, op="sum"):
    """``value`` combined over ``comm`` (NumPy arrays are summed element by element)."""
    from mpi4py import MPI
    if isinstance(value, np.ndarray):
        if op != "sum":
            raise ValueError(f"arrays are summed over the ranks, not {op!r}")
        return np.sum(comm.allgather(value), axis=0)
    return comm.allreduce(value, op={"sum": MPI.SUM, "max": MPI.MAX, "min": MPI.MIN}[op])
