"""`particlesim view` under mpirun: rank 0 serves, every rank steps the run.

The command runs in-process on every rank (as `mpirun -n P particlesim view ...` would); a
thread on rank 0 is the page: it reads /info, pauses, asks for ten steps, fetches the frame of
the last, moves the collider and quits. The frame holds every rank's spheres, at the serial
run's positions (within the frame's quantisation).
"""
import json
import socket
import threading
import time
import urllib.error
import urllib.request

import numpy as np

from particlesim.scene import load_scene
from particlesim.simulation import make_simulation
from particlesim.viewer.stream import QMAX, decode_frame
from scenes import collective_assert

N = 512
SCENE = ("cube_collider", [f"particles.count={N}"])


def _free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _page(url, out):
    """What the browser would do; results (or the error) into ``out``; always ends the run."""
    def get(path):
        with urllib.request.urlopen(url + path, timeout=120) as r:
            return r.read()

    def post(body):
        req = urllib.request.Request(url + "control", data=json.dumps(body).encode(), method="POST")
        with urllib.request.urlopen(req, timeout=120) as r:
            return json.loads(r.read())
    try:
        t0 = time.monotonic()
        while True:                       # the server starts once every rank has built the run
            try:
                out["info"] = json.loads(get("info"))
                break
            except (urllib.error.URLError, ConnectionError):
                if time.monotonic() - t0 > 600:
                    raise
                time.sleep(0.2)
        post({"cmd": "pause", "paused": True})
        s0 = json.loads(get("status"))["step"]
        out["step_reply"] = post({"cmd": "step", "count": 10})
        out["steps"] = (s0, json.loads(get("status"))["step"])
        t0 = time.monotonic()
        while True:                       # the snapshot of the stepped state
            f = decode_frame(get("frame?color=none"))
            if f["step"] == out["steps"][1] or time.monotonic() - t0 > 120:
                break
            time.sleep(0.05)
        out["frame"] = f
        out["collider"] = post({"cmd": "collider", "center": [0.3, -0.75, -0.2]})
    except Exception as e:  # noqa: BLE001 - reported by the test on rank 0
        out["error"] = repr(e)
    finally:
        try:
            out["quit"] = post({"cmd": "quit"})
        except Exception as e:  # noqa: BLE001
            out.setdefault("error", f"quit: {e!r}")


def test_view_under_mpirun_serves_the_gathered_run(comm):
    from particlesim.cli import _main
    port = comm.bcast(_free_port() if comm.rank == 0 else None, root=0)
    out, page = {}, None
    if comm.rank == 0:
        page = threading.Thread(target=_page, args=(f"http://127.0.0.1:{port}/", out), daemon=True)
        page.start()
    rc = _main(["view", SCENE[0], *sum((["--set", s] for s in SCENE[1]), []), "--port", str(port),
                "--no-browser"])
    ok, msg = rc == 0, f"particlesim view exited {rc}"
    if comm.rank == 0 and ok:
        page.join(60)
        if "error" in out:
            ok, msg = False, f"the page failed: {out['error']}"
        else:
            s0, s1 = out["steps"]
            f = out["frame"]
            info = out["info"]
            ok = (info["ranks"] == comm.size and info["n"] == N and s1 == s0 + 10
                  and out["step_reply"]["ok"] and f["step"] == s1 and f["pos"].shape == (N, 3)
                  and out["collider"]["collider"]["center"] == [0.3, -0.75, -0.2] and out["quit"]["ok"])
            msg = f"info {info}, steps {s0} -> {s1}, frame step {f['step']} shape {f['pos'].shape}, {out['collider']}"
            if ok:
                # the serial run at the same step: every sphere within a quantisation step of one in the frame
                ser = make_simulation(load_scene(*SCENE))
                ser.step(s1)
                want = ser.host_state()["pos"]
                box = np.array(info["box"]["hi"]) - np.array(info["box"]["lo"])
                d = np.abs(want[:, None, :] - f["pos"][None, :, :]).max(axis=2).min(axis=1)
                tol = 1.5 * box.max() / QMAX + 1e-5
                # (the spheres move 1.5e-4 in the first 2 steps, so a frame of another step fails)
                ok, msg = bool(d.max() < tol), f"worst sphere {d.max():.3g} from the frame (tolerance {tol:.3g})"
    collective_assert(comm, ok, msg)
