"""Hostile input to ``particlesim run``: bad input is one error line, exit 2, and nothing written;
a run that cannot write is one line, exit 1, and what was written before is kept."""
import os
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest

from particlesim.cli import main

# small and quick: 27 spheres of the cube scene
SMALL = ["--set", "particles.count=27"]


def _files(d):
    return sorted(os.path.relpath(os.path.join(r, f), d) for r, _, fs in os.walk(d) for f in fs)


def _run(capsys, *args):
    rc = main([str(a) for a in args])
    return rc, capsys.readouterr().err.strip().splitlines()


def _bad(capsys, tmp_path, args, *words):
    """Exit 2, one line naming ``words``, and no file appeared in or below ``tmp_path``."""
    before = _files(tmp_path)
    rc, err = _run(capsys, *args)
    assert rc == 2, err
    assert len(err) == 1 and err[0].startswith("particlesim: error:"), err
    for w in words:
        assert w in err[0], (w, err[0])
    assert _files(tmp_path) == before
    return err[0]


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    # a scene's [output] path (cube.h5) is relative: never write into the checkout
    monkeypatch.chdir(tmp_path)


# -- scenes --------------------------------------------------------------------------------------

def test_lattice_larger_than_the_box(tmp_path, capsys):
    err = _bad(capsys, tmp_path, ["run", "cube", "--set", "particles.count=50000", "--set",
                                  "particles.spacing=0.06", "--out", tmp_path / "x.h5"],
               "<built-in cube>", "[particles] count", "spacing 0.06", "37x37x37", "33x33x33 = 35937 sites")
    assert "do not fit" in err


@pytest.mark.parametrize("region, key", [
    (["particles.region_lo=[-2, 0, 0]"], "[particles] region_lo"),
    (["particles.region_hi=[0, 1.5, 0]"], "[particles] region_hi"),
    (["particles.region_lo=[0.5, 0, 0]", "particles.region_hi=[0.2, 1, 1]"], "[particles] region_hi"),
])
def test_start_region_outside_the_box_or_inverted(tmp_path, capsys, region, key):
    args = ["run", "cube", *SMALL]
    for r in region:
        args += ["--set", r]
    _bad(capsys, tmp_path, args + ["--out", tmp_path / "x.h5"], key)


@pytest.mark.parametrize("override, words", [
    ("box.hi=[1e300, 1, 1]", ("[box] hi", "overflows float32")),
    ("particles.mass=1e-40", ("[particles] mass", "underflows float32")),
    ("particles.radius=1e-20", ("[particles] radius", "underflows float32")),
])
def test_values_the_float_type_cannot_hold(tmp_path, capsys, override, words):
    _bad(capsys, tmp_path, ["run", "cube", *SMALL, "--set", override, "--out", tmp_path / "x.h5"], *words)


def test_precision_flag_is_checked_too(tmp_path, capsys):
    """A float64 scene that float32 cannot hold: --precision float32 is refused at load."""
    _bad(capsys, tmp_path, ["run", "cube", *SMALL, "--set", "scene.precision='float64'",
                            "--set", "particles.mass=1e-40", "--precision", "float32",
                            "--out", tmp_path / "x.h5"], "[particles] mass", "--precision float32")


def test_invalid_utf8_names_file_and_offset(tmp_path, capsys):
    scene = tmp_path / "bad.toml"
    scene.write_bytes(b'[scene]\nname = "caf\xe9"\n')
    _bad(capsys, tmp_path, ["run", scene, "--out", tmp_path / "x.h5"], "bad.toml", "UTF-8", "byte offset 19")


# -- arguments -----------------------------------------------------------------------------------

@pytest.mark.parametrize("args, words", [
    (["--every", "0"], ("--every", ">= 1")),
    (["--every", "-3"], ("--every", ">= 1")),
    (["--checkpoint-every", "0"], ("--checkpoint-every", ">= 1")),
    (["--checkpoint-every", "-2"], ("--checkpoint-every", ">= 1")),
    (["--steps", "-5"], ("--steps", ">= 0, got -5")),
    (["--every", "x"], ("--every", "'x'")),
    (["--bogus"], ("unrecognized arguments: --bogus",)),
])
def test_bad_arguments_one_line_and_a_pointer_to_help(tmp_path, capsys, args, words):
    _bad(capsys, tmp_path, ["run", "cube", *SMALL, "--steps", "4", "--out", tmp_path / "x.h5", *args],
         "--help", *words)


def test_usage_error_of_the_top_level_parser(tmp_path, capsys):
    _bad(capsys, tmp_path, ["frobnicate"], "particlesim --help")


# -- output paths, checked before the run --------------------------------------------------------

@pytest.mark.parametrize("case", ["out_missing_dir", "out_is_dir", "out_system", "out_device", "ckpt_missing_dir",
                                  "ckpt_is_dir", "render_missing_dir", "frames_missing_parent",
                                  "movie_missing_dir", "ckpt_is_trajectory"])
def test_output_paths_checked_before_running(tmp_path, capsys, case):
    out = tmp_path / "x.h5"
    args, words = ["--out", out], ()
    if case == "out_missing_dir":
        args, words = ["--out", tmp_path / "no" / "x.h5"], ("--out", "does not exist")
    elif case == "out_is_dir":
        args, words = ["--out", tmp_path], ("--out", "is a directory")
    elif case == "out_system":
        args, words = ["--out", "/proc/x.h5"], ("/proc/x.h5", "system path")
    elif case == "out_device":
        args, words = ["--out", "/dev/null", "--overwrite"], ("/dev/null", "system path")
    elif case == "ckpt_missing_dir":
        args += ["--checkpoint-every", "2", "--checkpoint", tmp_path / "no" / "c.h5"]
        words = ("--checkpoint", "does not exist")
    elif case == "ckpt_is_dir":
        (tmp_path / "d").mkdir()
        args += ["--checkpoint-every", "2", "--checkpoint", tmp_path / "d"]
        words = ("--checkpoint", "is a directory")
    elif case == "render_missing_dir":
        args += ["--render", tmp_path / "no" / "p.png"]
        words = ("p.png", "does not exist")
    elif case == "frames_missing_parent":
        args += ["--render-every", "2", "--frames", tmp_path / "no" / "frames"]
        words = ("frames", "does not exist")
    elif case == "movie_missing_dir":
        args += ["--render-every", "2", "--frames", tmp_path / "f", "--movie", tmp_path / "no" / "m.gif"]
        words = ("m.gif", "does not exist")
    elif case == "ckpt_is_trajectory":
        args += ["--checkpoint-every", "2", "--checkpoint", out]
        words = ("different files",)
    _bad(capsys, tmp_path, ["run", "cube", *SMALL, "--steps", "4", *args], *words)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_read_only_directory(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        _bad(capsys, tmp_path, ["run", "cube", *SMALL, "--steps", "4", "--out", ro / "x.h5"],
             "--out", "permission denied")
    finally:
        ro.chmod(0o700)


# -- checkpoints and --resume --------------------------------------------------------------------

@pytest.fixture(scope="module")
def run_with_checkpoint(tmp_path_factory):
    """A short run's trajectory and checkpoint (copied by each test before it spoils them)."""
    d = tmp_path_factory.mktemp("ck")
    out, ck = d / "t.h5", d / "t.ckpt.h5"
    assert main(["run", "cube", *SMALL, "--steps", "4", "--every", "2", "--out", str(out),
                 "--checkpoint-every", "2", "--checkpoint", str(ck)]) == 0
    return out, ck


def _copies(src, tmp_path):
    out, ck = tmp_path / "t.h5", tmp_path / "t.ckpt.h5"
    shutil.copy(src[0], out)
    shutil.copy(src[1], ck)
    return out, ck


def _unchanged(capsys, tmp_path, out, args, *words):
    before = out.read_bytes()
    _bad(capsys, tmp_path, args, *words)
    assert out.read_bytes() == before


def test_resume_into_a_missing_trajectory(tmp_path, capsys, run_with_checkpoint):
    _, ck = _copies(run_with_checkpoint, tmp_path)
    _bad(capsys, tmp_path, ["run", "--resume", ck, "--steps", "8", "--out", tmp_path / "new.h5"],
         "new.h5", "no such trajectory")


def _spoil(ck, how):
    with h5py.File(ck, "r+") as f:
        if how == "short_pos":
            pos = f["state/pos"][()]
            del f["state/pos"]
            f["state/pos"] = pos[:-1]
        elif how == "nan_pos":
            f["state/pos"][3, 1] = np.nan
        elif how == "bad_scene":
            text = f["scene_toml"][()].decode().replace("radius = 0.015625", "radius = -1.0")
            del f["scene_toml"]
            f["scene_toml"] = text


@pytest.mark.parametrize("how, words", [
    ("short_pos", ("state/pos", "shape")),
    ("nan_pos", ("state/pos", "NaN")),
    ("bad_scene", ("scene stored in the checkpoint", "[particles] radius")),
])
def test_resume_rejects_a_spoilt_checkpoint(tmp_path, capsys, run_with_checkpoint, how, words):
    out, ck = _copies(run_with_checkpoint, tmp_path)
    _spoil(ck, how)
    err = _bad(capsys, tmp_path, ["run", "--resume", ck, "--steps", "8", "--out", out], *words)
    assert err.startswith(f"particlesim: error: {ck}:")        # the checkpoint is to blame


def test_resume_with_fewer_steps_than_done(tmp_path, capsys, run_with_checkpoint):
    out, ck = _copies(run_with_checkpoint, tmp_path)
    _unchanged(capsys, tmp_path, out, ["run", "--resume", ck, "--steps", "2", "--out", out],
               "already at step 4")


def test_stale_checkpoint_temporaries_are_removed(tmp_path, capsys):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    alive = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        ck = tmp_path / "c.h5"
        stale, live = tmp_path / f"c.h5.tmp-{dead.pid}", tmp_path / f"c.h5.tmp-{alive.pid}"
        stale.write_bytes(b"half a checkpoint")
        live.write_bytes(b"being written")
        assert main(["run", "cube", *SMALL, "--steps", "2", "--out", str(tmp_path / "x.h5"),
                     "--checkpoint-every", "2", "--checkpoint", str(ck)]) == 0
        assert ck.exists() and not stale.exists()
        assert live.exists()          # another process may be writing it now
        from particlesim import checkpoint
        stale.write_bytes(b"again")
        assert checkpoint.clean_stale_temporaries(ck) == [str(stale)]
    finally:
        alive.kill()
        alive.wait()


# -- failures during a run, and MPI --------------------------------------------------------------

def _cli(cmd, cwd, timeout=120):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    return subprocess.run(["bash", "-c", cmd], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


def test_file_size_limit_during_the_run_is_one_line_exit_1(tmp_path):
    r = _cli(f"ulimit -f 200; exec {sys.executable} -m particlesim run cube --set particles.count=512 "
             f"--steps 400 --every 1 --out X.h5", tmp_path)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 1, r.stderr[-2000:]
    assert len(err) == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert err[0].startswith("particlesim: run failed: X.h5") and "file size limit reached" in err[0]
    from particlesim.io import Trajectory
    with Trajectory(str(tmp_path / "X.h5")) as t:      # the frames before the failure are kept
        assert t.n_frames >= 1


MPIRUN = os.path.join(os.path.dirname(sys.executable), "mpirun")


@pytest.mark.skipif(not os.path.exists(MPIRUN), reason="no mpirun in the environment")
def test_mpirun_error_is_printed_once(tmp_path):
    env = ("OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_mpi_yield_when_idle=1 "
           "NUMBA_NUM_THREADS=1")
    r = _cli(f"{env} {MPIRUN} --oversubscribe -n 2 {sys.executable} -m particlesim run cube "
             f"--set particles.cout=5 --out x.h5", tmp_path)
    lines = [x for x in (r.stderr + r.stdout).splitlines() if x.startswith("particlesim:")]
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1 and "[particles] cout" in lines[0], r.stderr
    assert not (tmp_path / "x.h5").exists()


def test_checkpoint_that_cannot_be_written_keeps_the_last_one(tmp_path):
    ck = tmp_path / "c.h5"
    assert main(["run", "cube", *SMALL, "--steps", "2", "--set", "output.path=''",
                 "--checkpoint-every", "2", "--checkpoint", str(ck)]) == 0
    before = ck.read_bytes()
    r = _cli(f"ulimit -f 60; exec {sys.executable} -m particlesim run cube --set particles.count=2048 "
             f"--set \"output.path=''\" --steps 4 --checkpoint-every 2 --checkpoint c.h5", tmp_path)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 1, r.stderr[-2000:]
    assert len(err) == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert err[0].startswith("particlesim: run failed: c.h5: cannot write: file size limit reached")
    assert ck.read_bytes() == before                       # the last complete checkpoint
    assert [p for p in os.listdir(tmp_path) if ".tmp-" in p] == []
