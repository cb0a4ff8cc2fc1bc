"""Launch the MPI tests under mpirun from the serial suite.

``tests/mpi`` runs under ``mpirun -n P python -m pytest tests/mpi`` (the Makefile does P = 1..4).
From here: the abort-on-failure test always runs (no compilation, a few seconds); the full
MPI suite for P = 2, 3, 4 and the CLI comparison run only with ``PARTICLESIM_TEST_MPI=1``
(each rank compiles the kernels: minutes on a 2-core machine).
"""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
pytest.importorskip("mpi4py")


def _mpirun():
    here = Path(sys.executable).with_name("mpirun")
    return str(here) if here.exists() else shutil.which("mpirun")


MPIRUN = _mpirun()
needs_mpirun = pytest.mark.skipif(MPIRUN is None, reason="no mpirun (pip install particlesim[mpi])")
slow_mpi = pytest.mark.skipif(os.environ.get("PARTICLESIM_TEST_MPI") != "1",
                              reason="set PARTICLESIM_TEST_MPI=1 to launch the MPI suite under mpirun")


def _env():
    env = dict(os.environ)
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_mpi_yield_when_idle="1",
               PYTHONPATH=os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]))
    return env


def _launch(p, args, timeout):
    cmd = [MPIRUN, "--oversubscribe", "-n", str(p), sys.executable] + args
    return subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=timeout)


@needs_mpirun
def test_exception_on_one_rank_aborts_the_job():
    code = ("import time\n"
            "from particlesim.mpi import abort_on_exception, world\n"
            "def body():\n"
            "    c = world()\n"
            "    if c.rank == 1:\n"
            "        raise ValueError('rank one failed on purpose')\n"
            "    c.Barrier()  # rank 0 would wait here forever without the abort\n"
            "abort_on_exception(body)\n")
    r = _launch(2, ["-c", code], timeout=120)
    assert r.returncode != 0
    assert "rank one failed on purpose" in r.stderr
    assert "[rank 1/2]" in r.stderr


@needs_mpirun
@slow_mpi
@pytest.mark.parametrize("p", [2, 3, 4])
def test_mpi_suite(p):
    r = _launch(p, ["-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/mpi"], timeout=1500)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]


@needs_mpirun
@slow_mpi
def test_cli_writes_the_serial_file(tmp_path):
    scene = tmp_path / "s.toml"
    scene.write_text(
        '[scene]\nname = "cli-mpi"\ndt = 0.04\nsteps = 60\nprecision = "float64"\nseed = 4\n'
        '[box]\nlo = [-0.2, -0.2, -0.2]\nhi = [0.2, 0.2, 0.2]\nboundary = ["reflect", "periodic", "periodic"]\n'
        '[particles]\ncount = 300\nradius = 0.0125\nmass = 1.0\ninit = "random"\nvelocity = [0.0, 0.0, 0.02]\n'
        '[collisions]\nstiffness = 1.0\ndamping = 0.02\nshear = 0.1\n[output]\nevery = 20\n')
    a, b = tmp_path / "serial.h5", tmp_path / "mpi.h5"
    r = subprocess.run([sys.executable, "-m", "particlesim", "run", str(scene), "--out", str(a)], cwd=ROOT,
                       env=_env(), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    r = _launch(3, ["-m", "particlesim", "run", str(scene), "--out", str(b)], timeout=900)
    assert r.returncode == 0, r.stderr[-4000:]
    assert r.stdout.count("particles  300") == 1  # one summary, from rank 0
    from particlesim.io import Trajectory
    with Trajectory(a) as ta, Trajectory(b) as tb:
        assert ta.n_frames == tb.n_frames == 4
        assert np.array_equal(ta.steps, tb.steps)
        for k in range(ta.n_frames):
            fa, fb = ta.frame(k), tb.frame(k)
            for key in fa:
                if isinstance(fa[key], np.ndarray) and fa[key].dtype.kind == "f":
                    np.testing.assert_allclose(fb[key], fa[key], rtol=1e-9, atol=1e-12)
                elif isinstance(fa[key], np.ndarray):
                    assert np.array_equal(fb[key], fa[key]), key
        for name in ta.observable_names:
            np.testing.assert_allclose(tb.observable(name)[2], ta.observable(name)[2], rtol=1e-9)
