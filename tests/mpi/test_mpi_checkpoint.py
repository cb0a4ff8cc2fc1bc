"""Checkpoints under MPI (run under mpirun -n 1, 2, 3): bitwise resume with the same P, serial <-> MPI
and P -> P' resumes to round-off, clear errors for bad files on every rank, the CLI under mpirun."""
import os
import shutil
import tempfile

import h5py
import numpy as np
import pytest

from particlesim.checkpoint import CheckpointError
from particlesim.mpi.driver import MPISimulation
from particlesim.scene import scene_from_text
from particlesim.simulation import Simulation
from scenes import _velocities, collective_assert

RTOL = 1e-9
K = 20  # steps before and after the checkpoint


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _toml(raw):
    return "".join(f"[{sec}]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in keys.items())
                   for sec, keys in raw.items())


def mixing_raw(n=500, seed=5, speed=0.0015):
    """tests/mpi/scenes.py's mixing scene (same kernel bindings, so compiled code is shared), as a
    dict that is written out as TOML text: a checkpoint stores the scene text."""
    return {
        "scene": {"name": "mpi-ckpt", "dt": 0.04, "steps": 200, "precision": "float64",
                  "integrator": "velocity-verlet", "seed": seed, "check_every": 10},
        "box": {"lo": [-0.2, -0.2, -0.2], "hi": [0.2, 0.2, 0.2], "boundary": ["reflect", "periodic", "periodic"],
                "wall_restitution": 0.8},
        "particles": {"count": n, "radius": 0.0125, "mass": 1.0, "init": "random",
                      "velocities": _velocities(n, seed, speed / 0.04)},
        "collisions": {"stiffness": 1.0, "damping": 0.02, "shear": 0.1, "attraction": 0.0},
        "output": {"every": 5},
        # rebalance often: the slab bounds are state the checkpoint must restore
        "mpi": {"balance_every": 5, "balance_threshold": 1.01},
    }


def dem_scene():
    return scene_from_text(_toml(mixing_raw()), "<mpi checkpoint scene>")


@pytest.fixture(scope="module")
def shared(comm):
    """A directory every rank sees (rank 0's temporary directory)."""
    d = comm.bcast(tempfile.mkdtemp(prefix="ps-mpi-ckpt-") if comm.rank == 0 else None, root=0)
    yield d
    comm.Barrier()
    if comm.rank == 0:
        shutil.rmtree(d, ignore_errors=True)


def _shift_bounds(par):
    """Move the first inner slab boundary by one cell (and migrate), as a rebalance does: the bounds
    at the checkpoint are then none that a fresh MPISimulation of the scene would choose."""
    d = par.dec
    if d.size == 1:
        return
    b = d.bounds.copy()
    b[1] += 1 if b[2] - b[1] > d.min_cells else -1
    d.set_bounds(b)
    par._update_lattice()
    par.migrator.migrate()
    par.n_owned = par.sim.state.n
    if par.sim.nlist is not None:
        par.sim.nlist.invalidate()   # as a rebalance does: the particles changed slots


@pytest.fixture(scope="module")
def ref(comm, shared):
    """The uninterrupted runs: MPI (checkpointed at step K, without disturbing it) and serial (rank 0)."""
    sc = dem_scene()
    par = MPISimulation(sc)
    par.step(K)
    _shift_bounds(par)
    mpi_ck = os.path.join(shared, "mpi.ckpt.h5")
    par.save_checkpoint(mpi_ck)
    bounds_k = par.dec.bounds.copy()
    local_k = par.sim.state.to_host()
    par.step(K)
    out = {"mpi_ck": mpi_ck, "bounds_k": bounds_k, "local_k": local_k, "counts_k": None,
           "local_2k": par.sim.state.to_host(), "bounds_2k": par.dec.bounds.copy(),
           "mpi_2k": par.gather(), "ser_ck": os.path.join(shared, "serial.ckpt.h5")}
    if comm.rank == 0:
        ser = Simulation(sc)
        ser.step(K)
        ser.save_checkpoint(out["ser_ck"])
        ser.step(K)
        out["ser_2k"] = ser.state.to_host()
    comm.Barrier()
    return out


def _close(a, b, names):
    """(ok, message): every attribute of ``names`` equal to RTOL relative (ids exactly)."""
    if not np.array_equal(a["id"], b["id"]):
        return False, "ids differ"
    for k in names:
        scale = np.abs(b[k]).max() if b[k].size else 1.0
        if not np.allclose(a[k], b[k], rtol=RTOL, atol=RTOL * max(scale, 1e-300)):
            return False, f"{k} differs by {np.abs(a[k] - b[k]).max():g} (> {RTOL} relative)"
    return True, ""


def test_file_has_the_serial_layout_and_the_mpi_group(comm, ref):
    ok, msg = True, ""
    if comm.rank == 0:
        assert not [p for p in os.listdir(os.path.dirname(ref["mpi_ck"])) if ".tmp-" in p]  # atomic
        with h5py.File(ref["mpi_ck"], "r") as f, h5py.File(ref["ser_ck"], "r") as s:
            ok &= set(f) == set(s) | {"mpi"}
            ok &= set(f["state"]) == set(s["state"]) and f["state"].attrs["n"] == s["state"].attrs["n"]
            ok &= set(f.attrs) == set(s.attrs) and f.attrs["step"] == s.attrs["step"] == K
            ok &= int(f["mpi"].attrs["size"]) == comm.size
            ok &= np.array_equal(f["mpi/bounds"][()], ref["bounds_k"])
            ok &= np.array_equal(f["state/id"][()], np.sort(f["state/id"][()]))   # serial (id) order
            # the MPI run is the serial run: at the checkpoint the states agree (bitwise, in fact)
            for name in s["state"]:
                ok &= np.allclose(f["state"][name][()], s["state"][name][()], rtol=RTOL, atol=RTOL)
            msg = "the MPI checkpoint is not the serial layout (plus /mpi) or differs from the serial one"
    collective_assert(comm, ok, msg)
    # each rank's slice of the file is its own particles, in its own order, bit for bit
    with h5py.File(ref["mpi_ck"], "r") as f:
        counts, rows = f["mpi/counts"][()], f["mpi/rows"][()]
        lo = int(counts[:comm.rank].sum())
        mine = rows[lo:lo + int(counts[comm.rank])]
        for name, a in ref["local_k"].items():
            np.testing.assert_array_equal(f["state"][name][()][mine], a, err_msg=name)


def test_same_p_resume_is_bitwise(comm, ref):
    if comm.size > 1:  # the bounds to restore are not the ones a fresh run of the scene picks
        assert not np.array_equal(MPISimulation(dem_scene()).dec.bounds, ref["bounds_k"])
    par = MPISimulation.from_checkpoint(ref["mpi_ck"])
    assert par.step_count == K and par.time == K * par.dt
    np.testing.assert_array_equal(par.dec.bounds, ref["bounds_k"])
    for name, a in ref["local_k"].items():       # exactly this rank's slice, in its order
        np.testing.assert_array_equal(par.sim.state.to_host([name])[name], a, err_msg=name)
    par.step(K)
    np.testing.assert_array_equal(par.dec.bounds, ref["bounds_2k"])
    for name, a in ref["local_2k"].items():
        np.testing.assert_array_equal(par.sim.state.to_host([name])[name], a, err_msg=name)
    h = par.gather()
    ok, msg = True, ""
    if comm.rank == 0:
        for name, a in ref["mpi_2k"].items():
            if not np.array_equal(h[name], a):
                ok, msg = False, f"{name}: the resumed run is not bitwise the uninterrupted one"
    collective_assert(comm, ok, msg)


def test_serial_checkpoint_resumed_under_mpi(comm, ref):
    par = MPISimulation.from_checkpoint(ref["ser_ck"])
    counts = par.slab_counts()
    assert counts.sum() == 500 and par.step_count == K
    par.step(K)
    h = par.gather()
    ok, msg = True, ""
    if comm.rank == 0:
        ok, msg = _close(h, ref["ser_2k"], ("pos", "vel", "force", "vel_pred"))
    collective_assert(comm, ok, "serial checkpoint under MPI: " + msg)


def test_mpi_checkpoint_resumed_serially(comm, ref):
    ok, msg = True, ""
    if comm.rank == 0:
        ser = Simulation.from_checkpoint(ref["mpi_ck"])
        ser.step(K)
        ok, msg = _close(ser.state.to_host(), ref["ser_2k"], ("pos", "vel", "force", "vel_pred"))
    collective_assert(comm, ok, "MPI checkpoint resumed serially: " + msg)


def test_checkpoint_resumed_with_fewer_ranks(comm, ref):
    """A P-rank checkpoint resumed on P-1 ranks (a sub-communicator; P = 1: the same rank)."""
    p = max(comm.size - 1, 1)
    sub = comm.Split(0 if comm.rank < p else 1, comm.rank)
    ok, msg = True, ""
    if comm.rank < p:
        par = MPISimulation.from_checkpoint(ref["mpi_ck"], comm=sub)
        assert par.size == p
        par.step(K)
        h = par.gather()
        if comm.rank == 0:
            ok, msg = _close(h, ref["ser_2k"], ("pos", "vel", "force", "vel_pred"))
    sub.Free()
    collective_assert(comm, ok, f"{comm.size}-rank checkpoint on {p} ranks: " + msg)


def test_bad_files_give_one_clear_error_on_every_rank(comm, ref, shared):
    junk, foreign, cut = (os.path.join(shared, n) for n in ("junk.h5", "foreign.h5", "cut.h5"))
    if comm.rank == 0:
        with open(junk, "wb") as f:
            f.write(b"\x00garbage" * 10)
        with h5py.File(foreign, "w") as f:
            f["x"] = 1
        data = open(ref["mpi_ck"], "rb").read()
        with open(cut, "wb") as f:
            f.write(data[:len(data) // 2])
    comm.Barrier()
    for path, what in ((junk, "not an HDF5 file"), (foreign, "not a particlesim checkpoint"),
                       (cut, ""), (os.path.join(shared, "none.h5"), "no such checkpoint file")):
        with pytest.raises(CheckpointError) as e:
            MPISimulation.from_checkpoint(path)
        assert os.path.basename(path) in str(e.value) and what in str(e.value), str(e.value)
        comm.Barrier()  # every rank raised: none is left in a collective


def test_boids_resume(comm, shared):
    from particlesim.scene import load_scene
    try:  # the same scene as test_mpi_boids.py (the compiled kernels are shared)
        sc = load_scene("flock", ["particles.count=300", "scene.precision='float64'", "scene.steps=200",
                                  "box.lo=[-8.0, -8.0, -4.0]", "box.hi=[8.0, 8.0, 4.0]",
                                  "boids.spheres=[[0.0, 0.0, 0.0, 2.0], [5.0, -5.0, 1.0, 1.5]]"])
    except Exception as e:  # noqa: BLE001 - the boids model is someone else's work in progress
        pytest.skip(f"flock scene unavailable: {e}")
    ck = os.path.join(shared, "boids.ckpt.h5")
    par = MPISimulation(sc)
    par.step(8)
    par.save_checkpoint(ck)
    par.step(8)
    want = par.gather()
    res = MPISimulation.from_checkpoint(ck)
    res.step(8)
    got = res.gather()
    ok, msg = True, ""
    if comm.rank == 0:
        for name in want:
            if not np.array_equal(got[name], want[name]):
                ok, msg = False, f"boids {name}: the resumed run is not bitwise the uninterrupted one"
        if ok:
            ser = Simulation.from_checkpoint(ck)   # the serial model resumes the MPI file
            ser.step(8)
            ok, msg = _close(ser.state.to_host(), want, ("pos", "vel", "heading"))
    collective_assert(comm, ok, msg)


def test_cli_checkpoint_and_resume_under_mpirun(comm, shared, capsys):
    """``mpirun -n P particlesim run SCENE --checkpoint-every K`` then ``--resume``: the trajectory of
    the uninterrupted run, no frame duplicated (frames written after the checkpoint are replaced)."""
    from particlesim.cli import _main
    from particlesim.io import Trajectory
    scene = os.path.join(shared, "cli.toml")
    if comm.rank == 0:
        raw = mixing_raw()
        raw["output"]["path"] = ""
        with open(scene, "w") as f:
            f.write(_toml(raw))
    comm.Barrier()
    full, part, ck = (os.path.join(shared, n) for n in ("full.h5", "part.h5", "part.ckpt.h5"))
    common = ["--every", "5"]
    assert _main(["run", scene, "--steps", str(2 * K), "--out", full, *common]) == 0
    assert _main(["run", scene, "--steps", str(K), "--out", part, "--checkpoint-every", str(K),
                  "--checkpoint", ck, *common]) == 0
    # a run that went on past the checkpoint (frames up to K + 10) and died before the next one
    assert _main(["run", "--resume", ck, "--steps", str(K + 10), "--out", part, *common]) == 0
    with h5py.File(ck, "r") as f:
        assert int(f.attrs["step"]) == K
        assert comm.size == 1 or int(f["mpi"].attrs["size"]) == comm.size   # P = 1: the serial CLI
    # resuming drops the frames after step K and makes them again
    assert _main(["run", "--resume", ck, "--steps", str(2 * K), "--out", part, *common]) == 0
    ok, msg = True, ""
    if comm.rank == 0:
        with Trajectory(part) as t, Trajectory(full) as f:
            if list(t.steps) != list(f.steps):
                ok, msg = False, f"frames {list(t.steps)} != {list(f.steps)}"
            else:
                for k in range(len(f.steps)):
                    if not np.array_equal(t.frame(k)["position"], f.frame(k)["position"]):
                        ok, msg = False, f"frame {k} differs"
                        break
    collective_assert(comm, ok, msg)
    bad = os.path.join(shared, "cli-junk.h5")
    if comm.rank == 0:
        with open(bad, "wb") as f:
            f.write(b"junk" * 8)
    comm.Barrier()
    capsys.readouterr()
    assert _main(["run", "--resume", bad]) == 2          # every rank: a clean exit, no hang
    assert "cli-junk.h5" in capsys.readouterr().err


def test_verlet_list_resume_equals_the_run_without_output(comm, shared):
    """With a Verlet list kept across the checkpoint step: the run that wrote observables and a
    checkpoint, the run that wrote nothing and the run resumed from the file are bit for bit the
    same (the file holds each rank's list reference, the output passes leave the rank's grid alone)."""
    raw = mixing_raw(n=400, seed=9, speed=0.0002)
    raw["collisions"]["skin"] = 0.00625
    raw["mpi"] = {"balance_every": 6, "balance_threshold": 1.01}
    sc = scene_from_text(_toml(raw), "<mpi list checkpoint scene>")
    path = os.path.join(shared, "list.ckpt.h5")
    a = MPISimulation(sc)
    a.step(7)
    a.observables()
    a.step(6)
    builds_at_k = a.sim.nlist.builds
    a.save_checkpoint(path)
    a.step(1)
    kept = a.sim.nlist.builds == builds_at_k      # not rebuilt because of the checkpoint
    a.step(12)
    b = MPISimulation(sc)
    b.step(26)
    c = MPISimulation.from_checkpoint(path)
    c.step(13)
    ha, hb, hc = a.gather(), b.gather(), c.gather()
    ok, msg = True, ""
    if comm.rank == 0:
        for name in ha:
            if not (np.array_equal(ha[name], hb[name]) and np.array_equal(hc[name], hb[name])):
                ok, msg = False, f"{name}: the written, unwritten and resumed runs differ"
                break
        with h5py.File(path, "r") as f:
            if "verlet_ref" not in f["mpi"]:
                ok, msg = False, "the checkpoint holds no Verlet list reference"
    collective_assert(comm, ok, msg)
    builds = comm.allgather((a.sim.nlist.builds, b.sim.nlist.builds))
    collective_assert(comm, all(x == builds[0] for x in builds) and builds[0][0] == builds[0][1] and kept,
                      f"Verlet list builds (written run, unwritten run) per rank: {builds}; kept: {kept}")
    collective_assert(comm, 2 < builds[0][1] < 26, f"{builds[0][1]} builds in 26 steps: the test needs a kept list")
