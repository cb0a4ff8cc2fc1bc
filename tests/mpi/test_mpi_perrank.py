"""``[output] layout = "per-rank"`` (particlesim/io/perrank.py), under mpirun -n 1, 2, 3, 4: the
trajectory read through its master file (virtual datasets over the rank files) equals the gathered
one frame by frame; MDAnalysis reads it; a kill inside a frame keeps the completed frames and a
resume continues them (same P bitwise, another P to 1e-9 in a new segment of rank files);
per-rank checkpoints resume bitwise on the same P and to 1e-9 on another P; the writer's buffers
are its own rows plus blocks of a fixed size."""
import os
import shutil
import tempfile

import h5py
import numpy as np
import pytest

from particlesim.checkpoint import CheckpointError
from particlesim.io import H5MDRecoveryWarning, Trajectory
from particlesim.io import perrank
from particlesim.mpi.checkpoint import open_resume_writer
from particlesim.mpi.driver import MPISimulation
from particlesim.scene import SceneError, scene_from_text, validate
from particlesim.simulation import Simulation
from scenes import _velocities, collective_assert

RTOL = 1e-9
N = 300
EVERY = 3
K = 6           # the checkpoint's step; the runs end at 2 K (frames at 0, 3, ..., 2 K)


def _raw(layout="per-rank", n=N, seed=5):
    """tests/mpi/scenes.py's mixing scene (the same kernels: compiled code is shared), rebalanced
    often so that particles change ranks between frames."""
    return {
        "scene": {"name": "mpi-perrank", "dt": 0.04, "steps": 200, "precision": "float64",
                  "integrator": "velocity-verlet", "seed": seed, "check_every": 10},
        "box": {"lo": [-0.2, -0.2, -0.2], "hi": [0.2, 0.2, 0.2], "boundary": ["reflect", "periodic", "periodic"],
                "wall_restitution": 0.8},
        "particles": {"count": n, "radius": 0.0125, "mass": 1.0, "init": "random",
                      "velocities": _velocities(n, seed, 0.0015 / 0.04)},
        "collisions": {"stiffness": 1.0, "damping": 0.02, "shear": 0.1, "attraction": 0.0},
        "output": {"every": EVERY, "layout": layout},
        "mpi": {"balance_every": 5, "balance_threshold": 1.01},
    }


def _toml(raw):
    def val(v):
        if isinstance(v, str):
            return '"' + v + '"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v) if isinstance(v, float) else str(v).lower() if isinstance(v, bool) else str(v)
    return "".join(f"[{s}]\n" + "".join(f"{k} = {val(v)}\n" for k, v in keys.items()) for s, keys in raw.items())


def _scene():
    return scene_from_text(_toml(_raw()), "<per-rank test scene>")   # a checkpoint stores the text


@pytest.fixture(scope="module")
def shared(comm):
    d = comm.bcast(tempfile.mkdtemp(prefix="ps-mpi-perrank-") if comm.rank == 0 else None, root=0)
    yield d
    comm.Barrier()
    if comm.rank == 0:
        shutil.rmtree(d, ignore_errors=True)


@pytest.fixture(scope="module")
def ref(comm, shared):
    """One run to step 2 K writing a gathered and a per-rank trajectory of the same frames, and a
    per-rank checkpoint at K; the per-rank writer is 'killed' inside the frame at step 2 K (its
    values written on every rank, the master's step never)."""
    from particlesim.io import open_trajectory
    from particlesim.mpi.driver import _NullWriter
    p = {k: os.path.join(shared, k) for k in ("gathered.h5", "per-rank.h5", "ck.h5")}
    par = MPISimulation(_scene())
    assert par.output_layout() == "per-rank"
    total = par.n
    gw = open_trajectory(par.sim, p["gathered.h5"], total) if comm.rank == 0 else _NullWriter()
    pw = par.open_writer(p["per-rank.h5"])
    assert isinstance(pw, perrank.PerRankWriter)
    counts = []
    while True:
        s = par.step_count
        if s == 2 * K:   # the kill: rank 0 publishes the frame's box and observables, not its step
            def half(step, time, obs, w=pw):
                w._edges_ds.resize(w.n_frames + 1, axis=0)
                w._edges_ds[w.n_frames] = w._edges
                w._master.flush()
            pw._publish = half
        for w in (gw, pw):
            par.write_frame(w)
        counts.append(par.sim.state.n)
        if s == K:
            par.save_checkpoint(p["ck.h5"])
            local_k = par.sim.state.to_host()
            bounds_k = par.dec.bounds.copy()
        if s == 2 * K:
            break
        par.step(EVERY)
    gw.close()
    for f, path in ((pw._rank.f, pw._rank.path), (pw._master, p["per-rank.h5"])):
        perrank._freeze(f, path)        # no close: HDF5 writes nothing more, as after SIGKILL
    pw._rank.f = pw._master = None
    out = dict(p, par=par, local_k=local_k, bounds_k=bounds_k, local_2k=par.sim.state.to_host(),
               full_2k=par.gather(), peak=pw.peak_buffer_rows, counts=counts, capacity=pw.capacity,
               block=pw.ex.block, frames=2 * K // EVERY + 1)
    comm.Barrier()
    return out


def _frames(path):
    with Trajectory(path) as t:
        return list(t.steps), [t.frame(k) for k in range(t.n_frames)]


def _same_frames(a, b, n=None, rtol=0.0):
    """(ok, message): the first ``n`` frames of trajectories a and b (Trajectory.frame dicts)."""
    sa, fa = a
    sb, fb = b
    n = len(sa) if n is None else n
    if sa[:n] != sb[:n]:
        return False, f"steps {sa[:n]} != {sb[:n]}"
    for k in range(n):
        if not np.array_equal(fa[k]["id"], fb[k]["id"]):
            return False, f"frame {k}: ids differ"
        for name in ("position", "velocity"):
            x, y = fa[k][name], fb[k][name]
            if not (np.array_equal(x, y) if rtol == 0 else np.allclose(x, y, rtol=rtol, atol=rtol * np.abs(y).max())):
                return False, f"frame {k}: {name} differs by {np.abs(x - y).max():g}"
    return True, ""


@pytest.mark.filterwarnings("ignore::particlesim.io.H5MDRecoveryWarning")
def test_master_equals_the_gathered_trajectory_and_a_kill_keeps_the_completed_frames(comm, ref):
    ok, msg = True, ""
    done = ref["frames"] - 1        # the frames completed before the kill
    if comm.rank == 0:
        with pytest.warns(H5MDRecoveryWarning, match=f"kept {done} complete frame"):
            t = Trajectory(ref["per-rank.h5"])
        with t:
            ok = t.n_frames == done and int(t.steps[-1]) == 2 * K - EVERY and t.dropped_frames == 1
        g, p = _frames(ref["gathered.h5"]), _frames(ref["per-rank.h5"])
        ok &= len(g[0]) == ref["frames"]
        if ok:
            ok, msg = _same_frames(p, g, n=done)
        with h5py.File(ref["per-rank.h5"], "r") as f:
            v = f["particles/all/position/value"]
            ok &= v.is_virtual and len(v.virtual_sources()) == comm.size
            ok &= int(f["parameters/particlesim/per_rank"].attrs["capacity"]) == ref["capacity"]
            with Trajectory(ref["gathered.h5"]) as t:   # the observables every model has
                ok &= np.array_equal(f["observables/particle_count/value"][:done],
                                     t.observable("particle_count")[2][:done])
                ok &= np.allclose(f["observables/kinetic_energy/value"][:done],
                                  t.observable("kinetic_energy")[2][:done], rtol=1e-12)
        msg = msg or "per-rank master: frames, layout or observables differ from the gathered file"
    collective_assert(comm, ok, msg)
    # each rank wrote its own file: the rows of its id block, nothing else
    rdir = ref["per-rank.h5"] + ".ranks"
    with h5py.File(os.path.join(rdir, f"s000-r{comm.rank:05d}.h5"), "r") as f:
        ids = f["id"][()]
        live = ids[ids >= 0]
        lo = comm.rank * ref["block"]
        assert f["position"].shape[1] == ref["block"]
        assert np.all((live >= lo) & (live < lo + ref["block"]))
        assert np.array_equal(np.nonzero(ids[0] >= 0)[0] + lo, ids[0][ids[0] >= 0])   # row = id - lo


def test_writer_holds_its_own_rows_and_fixed_blocks(comm, ref):
    """The writer's buffers: this rank's own rows and, per field, the rows it receives and its
    block, each at most B = ceil(C / P) rows, allocated at that size whatever the counts."""
    peak, B, C = ref["peak"], ref["block"], ref["capacity"]
    assert B == -(-C // comm.size)
    assert peak["block"] == B and peak["received"] <= B
    assert peak["own"] == max(ref["counts"])       # its own particles, never another rank's
    if comm.size > 1:
        assert B < N and peak["own"] < N           # no rank ever held the whole frame


def test_checkpoint_layout(comm, ref):
    """Each rank's part is its own particles in its own order; the manifest's /state is one view."""
    ck = ref["ck.h5"]
    with h5py.File(ck, "r") as f:
        m = f["mpi"]
        files = [x.decode() for x in m["files"][()]]
        assert m.attrs["layout"] == "per-rank" and len(files) == comm.size
        assert np.array_equal(m["bounds"][()], ref["bounds_k"])
    with h5py.File(os.path.join(os.path.dirname(ck), files[comm.rank]), "r") as f:
        for name, a in ref["local_k"].items():
            if name in f["state"]:
                np.testing.assert_array_equal(f["state"][name][()], a, err_msg=name)
    ok = True
    if comm.rank == 0:
        with h5py.File(ck, "r") as f:
            ids = f["state/id"][()]
            ok = f["state/id"].is_virtual and np.array_equal(np.sort(ids), np.arange(N))
        ok &= not [x for x in os.listdir(ck + ".ranks") if ".tmp-" in x]
    collective_assert(comm, ok, "the per-rank checkpoint's manifest does not view every particle once")


@pytest.mark.filterwarnings("ignore::particlesim.io.H5MDRecoveryWarning")
def test_same_p_resume_is_bitwise_and_continues_the_killed_trajectory(comm, ref, shared):
    cross = os.path.join(shared, "cross")
    if comm.rank == 0:   # a copy of the killed run for the other-P resume below
        os.makedirs(cross)
        shutil.copy(ref["per-rank.h5"], cross)
        shutil.copytree(ref["per-rank.h5"] + ".ranks", os.path.join(cross, "per-rank.h5.ranks"))
    par = MPISimulation.from_checkpoint(ref["ck.h5"])
    assert par.step_count == K and par.output_layout() == "per-rank"
    np.testing.assert_array_equal(par.dec.bounds, ref["bounds_k"])
    for name, a in ref["local_k"].items():
        np.testing.assert_array_equal(par.sim.state.to_host([name])[name], a, err_msg=name)
    w = open_resume_writer(par, ref["per-rank.h5"])    # frames after K are dropped, a new segment
    assert w.n_frames == K // EVERY + 1
    par.run(K, writer=w, every=EVERY)
    w.close()
    for name, a in ref["local_2k"].items():
        np.testing.assert_array_equal(par.sim.state.to_host([name])[name], a, err_msg=name)
    ok, msg = True, ""
    if comm.rank == 0:
        ok, msg = _same_frames(_frames(ref["per-rank.h5"]), _frames(ref["gathered.h5"]))
        with h5py.File(ref["per-rank.h5"], "r") as f:
            ok &= int(f["parameters/particlesim/per_rank"].attrs["segments"]) == 2
        msg = msg or "the resumed master does not have two segments"
    collective_assert(comm, ok, "same-P resume: " + msg)


def test_mdanalysis_reads_the_resumed_master(comm, ref):
    import importlib.util
    if importlib.util.find_spec("MDAnalysis") is None:   # the same answer on every rank
        pytest.skip("MDAnalysis is not installed")
    ok, msg = True, ""
    if comm.rank == 0:   # only the root reads (and imports MDAnalysis: seconds on a loaded machine)
        import MDAnalysis as mda
        u = mda.Universe.empty(ref["capacity"], trajectory=True)
        u.load_new(ref["per-rank.h5"], format="H5MD", convert_units=False)   # resumed: two segments
        steps, frames = _frames(ref["gathered.h5"])
        ok &= u.trajectory.n_frames == len(steps)
        for k, ts in enumerate(u.trajectory):
            want = frames[k]
            got = ts.positions[want["id"]]
            if not np.array_equal(got, want["position"].astype(got.dtype)):
                ok, msg = False, f"MDAnalysis frame {k}: positions differ"
                break
            # the frame interval (/observables/dt) is what MDAnalysis reads as ts.dt
            if k and not np.isclose(ts.dt, ts.time - last_time, rtol=1e-9):
                ok, msg = False, f"MDAnalysis frame {k}: dt {ts.dt} is not the frame interval"
                break
            last_time = ts.time
        msg = msg or f"MDAnalysis read {u.trajectory.n_frames} frames, expected {len(steps)}"
    collective_assert(comm, ok, msg)


@pytest.mark.filterwarnings("ignore::particlesim.io.H5MDRecoveryWarning")
def test_other_p_resume_to_round_off(comm, ref, shared):
    """The P-rank checkpoint on P - 1 ranks (a sub-communicator; P = 1: the same rank), writing
    the rest of the trajectory as a new segment of P - 1 rank files."""
    p = max(comm.size - 1, 1)
    sub = comm.Split(0 if comm.rank < p else 1, comm.rank)
    ok, msg = True, ""
    if comm.rank < p:
        par = MPISimulation.from_checkpoint(ref["ck.h5"], comm=sub)
        assert par.size == p and par.step_count == K
        w = open_resume_writer(par, os.path.join(shared, "cross", "per-rank.h5"))
        par.run(K, writer=w, every=EVERY)
        w.close()
        h = par.gather()
        if comm.rank == 0:
            want = ref["full_2k"]
            ok = np.array_equal(h["id"], want["id"])
            for name in ("pos", "vel", "force", "vel_pred"):
                scale = np.abs(want[name]).max()
                if ok and not np.allclose(h[name], want[name], rtol=RTOL, atol=RTOL * scale):
                    ok, msg = False, f"{name} differs by {np.abs(h[name] - want[name]).max():g}"
            if ok:
                ok, msg = _same_frames(_frames(os.path.join(shared, "cross", "per-rank.h5")),
                                       _frames(ref["gathered.h5"]), rtol=RTOL)
    sub.Free()
    collective_assert(comm, ok, f"{comm.size}-rank per-rank checkpoint on {p} ranks: " + msg)


def test_serial_run_resumes_the_manifest(comm, ref):
    ok, msg = True, ""
    if comm.rank == 0:
        ser = Simulation.from_checkpoint(ref["ck.h5"])   # /state: the virtual view in rank order
        ser.step(K)
        h = ser.state.to_host()
        order = np.argsort(h["id"])
        want = ref["full_2k"]
        ok = np.array_equal(h["id"][order], want["id"])
        for name in ("pos", "vel"):
            if ok and not np.allclose(h[name][order], want[name], rtol=RTOL, atol=RTOL * np.abs(want[name]).max()):
                ok, msg = False, f"{name} differs by {np.abs(h[name][order] - want[name]).max():g}"
    collective_assert(comm, ok, "serial resume of a per-rank checkpoint: " + msg)


def test_a_failed_commit_keeps_the_previous_checkpoint(comm, ref, monkeypatch):
    """Every part written, the manifest's write fails (a full disk): one CheckpointError on every
    rank, and the previous checkpoint (its manifest and its parts) still resumes."""
    import errno

    import particlesim.checkpoint as ckmod
    before = comm.bcast(sorted(os.listdir(ref["ck.h5"] + ".ranks")) if comm.rank == 0 else None, root=0)
    par = MPISimulation.from_checkpoint(ref["ck.h5"])
    real = ckmod.write

    def full_disk(sim, path, *args, **kw):
        if os.fspath(path) == ref["ck.h5"]:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), path)
        return real(sim, path, *args, **kw)

    monkeypatch.setattr(ckmod, "write", full_disk)
    with pytest.raises(CheckpointError, match="No space left"):
        par.save_checkpoint(ref["ck.h5"])
    monkeypatch.setattr(ckmod, "write", real)
    comm.Barrier()
    if comm.rank == 0:
        now = sorted(os.listdir(ref["ck.h5"] + ".ranks"))
        assert set(before) <= set(now) and len(now) == len(before) + comm.size   # the new parts: orphans
    again = MPISimulation.from_checkpoint(ref["ck.h5"])
    assert again.step_count == K
    for name, a in ref["local_k"].items():
        np.testing.assert_array_equal(again.sim.state.to_host([name])[name], a, err_msg=name)


def test_a_missing_part_is_one_clear_error_on_every_rank(comm, ref, shared):
    bad = os.path.join(shared, "bad")
    if comm.rank == 0:
        os.makedirs(bad)
        shutil.copy(ref["ck.h5"], bad)
        shutil.copytree(ref["ck.h5"] + ".ranks", os.path.join(bad, "ck.h5.ranks"))
        with h5py.File(ref["ck.h5"], "r") as f:
            gone = f["mpi/files"][()][0].decode()
        os.unlink(os.path.join(bad, gone))
    gone = comm.bcast(gone if comm.rank == 0 else None, root=0)
    with pytest.raises(CheckpointError) as e:
        MPISimulation.from_checkpoint(os.path.join(bad, "ck.h5"))
    assert os.path.basename(gone) in str(e.value) and "no such checkpoint file" in str(e.value), str(e.value)
    comm.Barrier()


def test_layout_key_auto_and_mpio():
    raw = _raw("auto")
    sc = validate(raw, "<t>")
    assert perrank.resolve_layout(sc, 2, 1000) == "gathered"
    assert perrank.resolve_layout(sc, 2, perrank.AUTO_PER_RANK_ABOVE) == "per-rank"
    assert perrank.resolve_layout(sc, 1, perrank.AUTO_PER_RANK_ABOVE) == "gathered"
    if h5py.get_config().mpi:
        pytest.skip("h5py has MPI here: the mpio refusal does not apply")
    with pytest.raises(SceneError) as e:
        validate(_raw("mpio"), "scene.toml")
    msg = str(e.value)
    assert "\n" not in msg and "scene.toml: [output] layout:" in msg and "get_config().mpi" in msg, msg
