"""The trajectory layout: chunk shapes come from the capacity, one frame per chunk."""
import h5py
import numpy as np
import pytest

from particlesim.io import open_trajectory
from particlesim.io.h5md import Trajectory, TrajectoryWriter, bench_write

BOX = dict(box_lo=[0, 0, 0], box_hi=[1, 1, 1], boundary=["open"] * 3)
CAP = 4096


def _write_varying(path, counts, **kw):
    rng = np.random.default_rng(0)
    with TrajectoryWriter(path, n_capacity=CAP, **BOX, **kw) as w:
        for k, n in enumerate(counts):
            w.write_frame(k, 0.1 * k, position=rng.random((n, 3)), velocity=np.zeros((n, 3)),
                          extra={"color": np.ones((n, 3), np.float32),
                                 "alpha": np.ones(n, np.float32)},
                          observables={"particle_count": n})


def _per_frame_values(f):
    out = []
    f.visititems(lambda name, obj: out.append(obj) if isinstance(obj, h5py.Dataset)
                 and name.startswith("particles/") and name.endswith("/value")
                 and obj.ndim >= 2 and not name.endswith("box/edges/value") else None)
    return out


@pytest.mark.parametrize("compression", ["gzip", None])
def test_varying_count_chunks_come_from_capacity(tmp_path, compression):
    path = tmp_path / "fountain.h5"
    counts = [0, 0, 5, 300, 4096, 17]  # starts with no live particle
    _write_varying(path, counts, compression=compression)
    with h5py.File(path, "r") as f:
        values = _per_frame_values(f)
        assert {v.name.split("/")[-2] for v in values} == {"position", "velocity", "id",
                                                           "color", "alpha"}
        for v in values:
            assert v.chunks[0] == 1, v.name  # no chunk spans two frames
            assert v.chunks[1] == CAP, v.name  # sized from the capacity, not frame 0
            assert v.chunks[2:] == v.shape[2:]
            assert v.compression == compression
        # the per-frame scalar series are never compressed (written slot by slot)
        for name in ("particles/all/position/step", "particles/all/position/time",
                     "particles/all/box/edges/value", "observables/particle_count/value"):
            assert f[name].compression is None
    with Trajectory(path) as t:
        assert t.n_frames == len(counts) and t.dropped_frames == 0 and not t.recovered
        assert [t.n_live(k) for k in range(len(counts))] == counts


def test_each_chunk_holds_one_frame_and_empty_rows_are_unwritten(tmp_path):
    path = tmp_path / "few.h5"
    _write_varying(path, [0, 10, CAP], compression=None)
    with h5py.File(path, "r") as f:
        pos = f["particles/all/position/value"]
        dsid = pos.id
        chunks = [dsid.get_chunk_info(i) for i in range(dsid.get_num_chunks())]
        frames = sorted(c.chunk_offset[0] for c in chunks)
        # frame 0 (no live particle) has no chunk at all; frames 1 and 2 one each
        assert frames == [1, 2]
        assert all(c.size == CAP * 3 * pos.dtype.itemsize for c in chunks)  # uncompressed
        assert np.isnan(pos[0]).all() and np.isnan(pos[1, 10:]).all()


def test_small_capacity_gets_a_floor_and_growth_keeps_chunks(tmp_path):
    path = tmp_path / "grow.h5"
    with TrajectoryWriter(path, n_capacity=1, **BOX) as w:
        w.write_frame(0, 0.0, position=np.zeros((0, 3)))
        w.write_frame(1, 0.1, position=np.ones((5000, 3)))
    with h5py.File(path, "r") as f:
        pos = f["particles/all/position/value"]
        assert pos.chunks == (1, 1024, 3) and pos.shape[1] >= 5000


def test_open_trajectory_sizes_chunks_from_the_state_capacity(tmp_path):
    class State:
        capacity, n = 4096, 0

    class Sim:
        state = State()
        dtype = np.float32
        step_count = 0
        scene = {"box": {"lo": [0, 0, 0], "hi": [1, 1, 1], "boundary": ["open"] * 3}}

    Sim.scene = type("Scene", (dict,), {"text": "x = 1\n"})(Sim.scene)
    w = open_trajectory(Sim(), tmp_path / "t.h5", 1)
    w.close()
    with h5py.File(tmp_path / "t.h5", "r") as f:
        assert f["particles/all/position/value"].chunks == (1, 4096, 3)


def test_bench_write_reports_rates():
    r = bench_write(n=2048, frames=4)
    assert r["frames"] == 4 and r["mb_per_s"] > 0 and r["payload_mb"] > 0
    r = bench_write(n=2048, frames=4, varying=True, compression=None)
    assert r["file_mb"] > 0
