"""MPI tests: run as ``mpirun -n P python -m pytest tests/mpi`` (P = 1, 2, 3, 4), or plainly (P = 1).

Every test is collective: all ranks run the same tests in the same order. A failure on one
rank would leave the others waiting in the next collective, so under P > 1 a failing test
aborts the whole job (MPI_Abort) after printing its report: a failure, never a hang.
"""
import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))

try:
    from mpi4py import MPI
except ImportError:  # pragma: no cover - the [mpi] extra is not installed
    MPI = None


def pytest_collection_modifyitems(config, items):
    if MPI is None:
        skip = pytest.mark.skip(reason="mpi4py is not installed (pip install particlesim[mpi])")
        for it in items:
            it.add_marker(skip)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    if MPI is not None and MPI.COMM_WORLD.size > 1 and rep.failed:
        c = MPI.COMM_WORLD
        sys.stderr.write(f"\n[rank {c.rank}/{c.size}] {item.nodeid} FAILED ({rep.when}):\n{rep.longreprtext}\n")
        sys.stderr.write(f"[rank {c.rank}/{c.size}] aborting the MPI job\n")
        sys.stderr.flush()
        c.Abort(1)


@pytest.fixture(scope="session")
def comm():
    return MPI.COMM_WORLD
