"""Errors under mpirun: every rank gives up cleanly (exit 2, no rank left waiting in a collective),
and the one error line comes from rank 0 only (P copies of it would bury it)."""
import os
import shutil
import tempfile

import h5py
import numpy as np
import pytest

from particlesim.cli import main
from scenes import collective_assert

SMALL = ["--set", "particles.count=64"]


@pytest.fixture(scope="module")
def shared(comm):
    """A directory every rank sees (rank 0's temporary directory)."""
    d = comm.bcast(tempfile.mkdtemp(prefix="ps-mpi-err-") if comm.rank == 0 else None, root=0)
    yield d
    comm.Barrier()
    if comm.rank == 0:
        shutil.rmtree(d, ignore_errors=True)


def _check_once(comm, capsys, rc, *words):
    err = capsys.readouterr().err.strip().splitlines()
    ok = rc == 2 and (err == [] if comm.rank != 0 else
                      len(err) == 1 and err[0].startswith("particlesim: error:") and all(w in err[0] for w in words))
    oks = comm.gather((ok, comm.rank, rc, err), root=0)
    bad = [o for o in oks if not o[0]] if comm.rank == 0 else []
    collective_assert(comm, not bad, f"ranks' (ok, rank, rc, stderr): {bad}")


def test_bad_scene_key_reported_once(comm, shared, capsys):
    out = os.path.join(shared, "x.h5")
    rc = main(["run", "cube", "--set", "particles.cout=5", "--out", out])
    _check_once(comm, capsys, rc, "[particles] cout")
    collective_assert(comm, not os.path.exists(out), "a trajectory was written")


def test_usage_error_reported_once(comm, capsys):
    _check_once(comm, capsys, main(["run", "cube", "--every", "0"]), "--every", "--help")


def test_missing_output_directory_reported_once(comm, shared, capsys):
    rc = main(["run", "cube", *SMALL, "--steps", "2", "--out", os.path.join(shared, "no", "x.h5")])
    _check_once(comm, capsys, rc, "does not exist")


def test_nan_checkpoint_rejected_once(comm, shared, capsys):
    out, ck = os.path.join(shared, "t.h5"), os.path.join(shared, "t.ckpt.h5")
    assert main(["run", "cube", *SMALL, "--steps", "2", "--every", "2", "--out", out,
                 "--checkpoint-every", "2", "--checkpoint", ck]) == 0
    capsys.readouterr()
    if comm.rank == 0:
        with h5py.File(ck, "r+") as f:
            f["state/pos"][5, 0] = np.nan
    comm.Barrier()
    rc = main(["run", "--resume", ck, "--steps", "4", "--out", out])
    _check_once(comm, capsys, rc, ck, "NaN")
