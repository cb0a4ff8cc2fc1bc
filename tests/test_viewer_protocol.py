"""The viewer's messages and frames, without a browser or a run (particlesim.viewer)."""
import json

import numpy as np
import pytest

from particlesim.viewer import grid_dump
from particlesim.viewer.protocol import (MAX_BODY, Command, ProtocolError, parse_control,
                                         parse_frame_query)
from particlesim.viewer.stream import (FLAG_COLLIDER, FLAG_COLOR, FLAG_HEADING, HEADER_SIZE, QMAX,
                                       decode_frame, encode_frame)


# -- control messages ----------------------------------------------------------------------------
@pytest.mark.parametrize("body, cmd", [
    ('{"cmd": "pause"}', Command("pause")),
    ('{"cmd": "pause", "paused": false}', Command("pause", {"paused": False})),
    ('{"cmd": "step"}', Command("step", {"count": 1})),
    ('{"cmd": "step", "count": 5}', Command("step", {"count": 5})),
    ('{"cmd": "quit"}', Command("quit")),
    ('{"cmd": "reset"}', Command("reset")),
    ('{"cmd": "dump_grid"}', Command("dump_grid")),
    ('{"cmd": "set", "name": "stiffness", "value": 2}', Command("set", {"name": "stiffness", "value": 2.0})),
    ('{"cmd": "collider", "center": [0, -0.5, 0.25]}', Command("collider", {"center": [0.0, -0.5, 0.25]})),
])
def test_commands_parse(body, cmd):
    assert parse_control(body.encode()) == cmd


@pytest.mark.parametrize("body, says", [
    (b"not json", "not JSON"),
    (b"\xff\xfe", "not UTF-8"),
    (b"[1, 2]", "must be a JSON object"),
    (b'{"command": "pause"}', "no 'cmd'"),
    (b'{"cmd": "warp"}', "unknown command 'warp'"),
    (b'{"cmd": "pause", "paused": "yes"}', "true or false"),
    (b'{"cmd": "step", "count": 0}', "1 .. 1000"),
    (b'{"cmd": "step", "count": 1001}', "1 .. 1000"),
    (b'{"cmd": "step", "count": true}', "1 .. 1000"),
    (b'{"cmd": "step", "count": 1.5}', "1 .. 1000"),
    (b'{"cmd": "set", "name": "stiffness"}', "no 'value'"),
    (b'{"cmd": "set", "value": 1}', "'name'"),
    (b'{"cmd": "set", "name": "stiffness", "value": "2"}', "finite number"),
    (b'{"cmd": "set", "name": "stiffness", "value": NaN}', "finite number"),
    (b'{"cmd": "set", "name": "stiffness", "value": Infinity}', "finite number"),
    (b'{"cmd": "collider", "center": [0, 1]}', "list of 3 numbers"),
    (b'{"cmd": "collider", "center": [0, 1, null]}', "finite number"),
    (b'{"cmd": "quit", "now": true}', "unknown field"),
    (b"{" + b" " * MAX_BODY + b"}", "too long"),
])
def test_malformed_messages_are_refused_with_a_reason(body, says):
    with pytest.raises(ProtocolError, match=None) as e:
        parse_control(body)
    assert says in str(e.value)


def test_frame_query():
    colorings = ("speed", "height")
    assert parse_frame_query("", colorings) == {"color": None, "have": None, "frame": None}
    assert parse_frame_query("color=speed&have=7", colorings) == {"color": "speed", "have": 7, "frame": None}
    assert parse_frame_query("color=none", colorings)["color"] is None
    assert parse_frame_query("frame=3", colorings, n_frames=4)["frame"] == 3
    for q, says in [("color=mass", "not offered"), ("have=x", "whole number"), ("zoom=2", "unknown parameter"),
                    ("frame=1", "live run")]:
        with pytest.raises(ProtocolError, match=says):
            parse_frame_query(q, colorings)
    with pytest.raises(ProtocolError, match="out of range"):
        parse_frame_query("frame=4", colorings, n_frames=4)


# -- frames --------------------------------------------------------------------------------------
def test_frame_roundtrip_is_within_the_quantisation_step():
    rng = np.random.default_rng(3)
    lo, hi = np.array([-1.0, -2.0, 0.0]), np.array([1.0, 2.0, 0.5])
    n = 1001                       # odd: the sections after the positions need padding
    pos = lo + rng.random((n, 3)) * (hi - lo)
    speed = rng.random(n) * 3.0
    heading = rng.normal(size=(n, 3))
    buf = encode_frame(pos, lo, hi, values=speed, heading=heading, step=12, time=0.48,
                       collider=((0.1, 0.2, 0.3), 0.25), radius=0.01, serial=9, rate=55.0)
    assert len(buf) == HEADER_SIZE + 6 * n + 2 + n + 3 + 3 * n + 1
    f = decode_frame(buf)
    assert f["flags"] == FLAG_COLOR | FLAG_HEADING | FLAG_COLLIDER
    assert (f["n"], f["step"], f["time"], f["serial"], f["rate"]) == (n, 12, 0.48, 9, 55.0)
    np.testing.assert_allclose(f["lo"], lo)
    np.testing.assert_allclose(f["hi"], hi)
    step = (hi - lo) / QMAX
    assert np.all(np.abs(f["pos"] - pos) <= 0.5 * step + 1e-6 * (hi - lo))
    vmin, vmax = f["color_range"]
    assert vmin == pytest.approx(speed.min(), rel=1e-6) and vmax == pytest.approx(speed.max(), rel=1e-6)
    back = vmin + f["color"] / 255.0 * (vmax - vmin)
    assert np.all(np.abs(back - speed) <= 0.5 * (vmax - vmin) / 255 + 1e-6)
    u = heading / np.linalg.norm(heading, axis=1)[:, None]
    h = f["heading"] / 127.0
    assert np.all(np.einsum("ij,ij->i", u, h / np.linalg.norm(h, axis=1)[:, None]) > 0.999)
    c, r = f["collider"]
    np.testing.assert_allclose(c, [0.1, 0.2, 0.3], rtol=1e-6)
    assert r == pytest.approx(0.25)


def test_frame_grows_to_particles_outside_the_box_and_survives_nan():
    pos = np.array([[0.0, 0.0, 0.0], [3.0, 0.5, 0.5], [np.nan, 0.2, 0.2], [0.5, 0.5, 0.5]])
    f = decode_frame(encode_frame(pos, [0, 0, 0], [1, 1, 1], values=np.array([1.0, np.nan, 2.0, 3.0])))
    assert f["hi"][0] == pytest.approx(3.0) and f["lo"][0] == 0.0
    np.testing.assert_allclose(f["pos"][[0, 1, 3]], pos[[0, 1, 3]], atol=1e-4 * 3)
    assert np.all(np.isfinite(f["pos"]))
    assert f["color"].tolist() == [0, 0, 128, 255]
    # a flat (2-D) box still quantises: its zero extent becomes a unit one
    g = decode_frame(encode_frame(np.array([[0.2, 0.3, 0.0]]), [0, 0, 0], [1, 1, 0]))
    np.testing.assert_allclose(g["pos"], [[0.2, 0.3, 0.0]], atol=1e-4)


def test_a_frame_carries_only_what_is_drawn():
    n = 4096
    pos = np.zeros((n, 3))
    plain = encode_frame(pos, [0, 0, 0], [1, 1, 1])
    assert len(plain) == HEADER_SIZE + 6 * n                      # positions only: 6 bytes a particle
    assert len(encode_frame(pos, [0, 0, 0], [1, 1, 1], values=np.zeros(n))) == HEADER_SIZE + 7 * n
    with pytest.raises(ValueError, match="not a particlesim viewer frame"):
        decode_frame(b"PNG" + plain[3:])
    with pytest.raises(ValueError, match="truncated"):
        decode_frame(plain[:-2])


def test_frame_header_is_the_documented_json_free_layout():
    buf = encode_frame(np.zeros((2, 3)), [0, 0, 0], [1, 1, 1], step=2 ** 40, paused=True)
    assert buf[:4] == b"PSV1" and int.from_bytes(buf[4:8], "little") == HEADER_SIZE
    assert decode_frame(buf)["step"] == 2 ** 40 and decode_frame(buf)["paused"]
    json.dumps({"n": decode_frame(buf)["n"]})   # the header's numbers are plain Python numbers


# -- the grid dump -------------------------------------------------------------------------------
def test_histogram_from_positions_and_summary():
    pos = np.array([[0.1, 0.1, 0.1], [0.15, 0.1, 0.1], [0.9, 0.9, 0.9], [5.0, 0.1, 0.1], [np.nan, 0, 0]])
    counts = grid_dump.histogram_from_positions(pos, [0, 0, 0], [0.5, 0.5, 0.5], [2, 2, 2])
    assert counts.tolist() == [2, 0, 0, 0, 1, 0, 0, 1]            # (5, .1, .1) goes to the edge cell
    d = grid_dump.summarize(counts, "test")
    assert (d["cells"], d["particles"], d["empty"], d["max_per_cell"]) == (8, 4, 5, 2)
    assert d["histogram"] == [5, 2, 1] and d["mean_occupied"] == pytest.approx(4 / 3)
    text = grid_dump.format_dump(d)
    assert "5 empty" in text[0] and "max 2 per cell" in text[0] and len(text) == 4


class _Lattice:
    """The attributes of a UniformGrid that real_cells reads (its lattice and hash)."""

    def __init__(self, dims, hash_kind):
        self.dims, self.hash_kind = np.array(dims), hash_kind


@pytest.mark.parametrize("dims", [(3, 5, 2), (8, 8, 8), (1, 7, 4)])
def test_real_cells_of_the_morton_hash_are_the_lattice(dims):
    codes = grid_dump.real_cells(_Lattice(dims, "morton"))
    assert len(codes) == np.prod(dims) and len(np.unique(codes)) == len(codes)
    gx, gy, gz = (d - 1 for d in dims)
    top = int(grid_dump._spread3(gx) | (grid_dump._spread3(gy) << 1) | (grid_dump._spread3(gz) << 2))
    assert codes.max() == top
    assert grid_dump.real_cells(_Lattice(dims, "linear")).tolist() == list(range(int(np.prod(dims))))


def test_live_colourings_are_computed_in_the_encoding_pass():
    from particlesim.viewer.stream import COLOR_HEIGHT, COLOR_MAGNITUDE, encode_soa
    rng = np.random.default_rng(5)
    pos = rng.random((3, 500)).astype(np.float32)
    vel = rng.normal(size=(3, 500)).astype(np.float32)
    up = np.array([0.0, 0.6, 0.8])
    for mode, vals, expect in [(COLOR_HEIGHT, None, up @ pos), (COLOR_MAGNITUDE, vel, np.linalg.norm(vel, axis=0))]:
        f = decode_frame(encode_soa(pos, [0, 0, 0], [1, 1, 1], color=mode, vals=vals, up=up))
        assert f["color_range"] == pytest.approx((expect.min(), expect.max()), rel=1e-5)
        want = np.rint((expect - expect.min()) / (expect.max() - expect.min()) * 255)
        assert np.abs(f["color"].astype(int) - want).max() <= 1
        np.testing.assert_allclose(f["pos"], pos.T, atol=0.5 / QMAX + 1e-7)


def test_a_collider_move_shows_its_destination_before_the_run_steps():
    """A move is applied by the next step; /info and the reply to the move must already say
    where it ends, or a drag's last position reads as the one before it on a slow run."""
    from particlesim.scene import load_scene
    from particlesim.simulation import make_simulation
    from particlesim.viewer.live import LiveSession
    from particlesim.viewer.protocol import Command
    scene = load_scene("cube_collider", ["particles.count=512"])
    live = LiveSession(lambda: make_simulation(scene, backend="cpu"), log=lambda line: None)
    step = live.sim.step_count
    reply = live._apply(Command("collider", {"center": [0.3, -0.75, -0.2]}))
    assert live.sim.step_count == step
    assert reply["ok"] and reply["collider"]["center"] == pytest.approx([0.3, -0.75, -0.2])
    assert live.info()["collider"]["center"] == pytest.approx([0.3, -0.75, -0.2])
    live.sim.run(1)
    assert live._collider()[0] == pytest.approx([0.3, -0.75, -0.2])
