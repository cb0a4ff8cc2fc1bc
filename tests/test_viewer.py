"""`particlesim view` in a real browser: headless Chromium over the DevTools protocol.

One server (the `cube_collider` scene, 4096 spheres, with a trajectory) and one browser for
the whole module; the tests run in file order against the same page, as a user would: the
particles are drawn, space pauses, Enter steps once, `m` and a drag move the collider, `d`
dumps the grid, malformed messages are refused while the run goes on, `q` ends it with the
trajectory closed. Then the trajectory is played back in the same browser. Without Chromium
(`make browser` installs it) or websocket-client the browser tests skip, saying which.

``PARTICLESIM_UPDATE_DOCS=1`` also writes the screenshot to docs/img/viewer.png.
"""
import json
import os
import re
import subprocess
import sys
import time
import urllib.error
import urllib.request
import warnings

import numpy as np
import pytest

from particlesim.viewer.stream import decode_frame

N = 4096
SCENE = "cube_collider"
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _browser_or_skip():
    from particlesim.viewer.browser import BrowserUnavailable, Chromium, find_chromium
    try:
        find_chromium()
        import websocket  # noqa: F401
    except (BrowserUnavailable, ImportError) as e:
        pytest.skip(f"browser tests need Chromium and websocket-client: {e}")
    return Chromium


class Server:
    """`particlesim view ...` in a subprocess; :attr:`url` from the line it prints."""

    def __init__(self, args):
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([sys.executable, "-m", "particlesim", "view", *args, "--port", "0",
                                      "--no-browser"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, env=env, cwd=ROOT)
        self.lines = []
        self._url = None

    @property
    def url(self):
        """The page's address, once the server prints it (it starts while the browser does)."""
        t0, timeout = time.monotonic(), 240
        while self._url is None:
            line = self.proc.stdout.readline()
            if not line:
                raise RuntimeError("viewer exited before serving:\n" + "".join(self.lines))
            self.lines.append(line)
            m = re.search(r"open (http://\S+)", line)
            if m:
                self._url = m.group(1)
            if time.monotonic() - t0 > timeout:
                raise RuntimeError("viewer did not start:\n" + "".join(self.lines))
        return self._url

    def get(self, path):
        with urllib.request.urlopen(self.url + path.lstrip("/"), timeout=30) as r:
            return r.status, r.read()

    def json(self, path):
        return json.loads(self.get(path)[1])

    def post(self, body):
        req = urllib.request.Request(self.url + "control", data=body, method="POST")
        try:
            with urllib.request.urlopen(req, timeout=30) as r:
                return r.status, json.loads(r.read())
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read())

    def finish(self, timeout=30):
        """Wait for the process; its exit status and the rest of its output."""
        out, _ = self.proc.communicate(timeout=timeout)
        self.lines.append(out)
        return self.proc.returncode, "".join(self.lines)

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


@pytest.fixture(scope="module")
def traj_path(tmp_path_factory):
    return str(tmp_path_factory.mktemp("viewer") / "viewed.h5")


@pytest.fixture(scope="module")
def server(traj_path):
    s = Server([SCENE, "--set", f"particles.count={N}", "--out", traj_path])
    yield s
    s.kill()


@pytest.fixture(scope="module")
def browser(server):
    Chromium = _browser_or_skip()
    b = Chromium(width=800, height=600)        # while the server loads its kernels
    try:
        b.navigate(server.url)
        b.wait_for("window.viewer && viewer.ready && viewer.framesReceived > 0", 120)
        yield b
    finally:
        b.close()


def _step(b):
    return int(b.evaluate("document.getElementById('step').textContent"))


def _frame(server, color="speed"):
    """The current frame coloured by ``color`` (the run puts a colouring into its snapshots
    once asked for it: the first answer may come without)."""
    t0 = time.monotonic()
    while True:
        f = decode_frame(server.get(f"/frame?color={color}")[1])
        if color == "none" or f["color"] is not None or time.monotonic() - t0 > 30:
            return f
        time.sleep(0.05)


# -- the live page -------------------------------------------------------------------------------
def test_loopback_only_and_assets_from_the_package(server):
    assert server.url.startswith("http://localhost:")
    status, page = server.get("/")
    assert status == 200 and b"/static/viewer.js" in page and b"http" not in page.split(b"<body>")[1]
    for name in ("viewer.js", "viewer.css"):
        assert server.get(f"/static/{name}")[0] == 200
    with pytest.raises(urllib.error.HTTPError) as e:
        server.get("/static/../server.py")
    assert e.value.code == 404
    info = server.json("/info")
    assert info["n"] == N and info["model"] == "dem" and info["collider"]["radius"] == pytest.approx(0.25)
    assert "stiffness" in info["tunables"]


def test_particles_are_drawn_and_change_between_frames(browser):
    b = browser
    assert b.evaluate("viewer.webgl") in (1, 2)
    first = b.evaluate("viewer.pixelStats()")
    assert first["lit"] > 500                   # 4096 spheres and the box edges on the dark background
    s0 = b.evaluate("viewer.serial")
    b.wait_for(f"viewer.serial > {s0} + 2", 60)
    later = b.evaluate("viewer.pixelStats()")
    assert later["checksum"] != first["checksum"]
    assert not b.console_errors()


def test_space_stops_the_step_counter(browser, server):
    b = browser
    b.key(" ")
    b.wait_for("viewer.paused && viewer.frame.paused", 30)
    time.sleep(0.3)                              # the last frame taken before the pause arrives
    s1, st1 = _step(b), server.json("/status")["step"]
    time.sleep(1.0)
    assert _step(b) == s1 and server.json("/status")["step"] == st1
    assert b.evaluate("document.getElementById('state').textContent") == "paused"


def test_enter_advances_exactly_one_step(browser, server):
    b = browser
    s0 = server.json("/status")["step"]
    b.key("Enter")
    b.wait_for(f"+document.getElementById('step').textContent === {s0 + 1}", 30)
    time.sleep(0.5)
    assert _step(b) == s0 + 1 and server.json("/status")["step"] == s0 + 1
    b.key("Enter")
    b.wait_for(f"+document.getElementById('step').textContent === {s0 + 2}", 30)
    assert server.json("/status")["step"] == s0 + 2


def test_malformed_messages_get_an_error_and_the_run_goes_on(browser, server):
    b = browser
    for body, says in [("not json", "not JSON"), ('{"cmd": "warp"}', "unknown command"),
                       ('{"cmd": "set", "name": "stiffness", "value": "hard"}', "finite number"),
                       ('{"cmd": "set", "name": "no_such", "value": 1}', "no tunable parameter"),
                       ('{"cmd": "set", "name": "stiffness", "value": 1e9}', "outside")]:
        r = b.evaluate(f"viewer.sendRaw({json.dumps(body)})", await_promise=True)
        assert r["status"] == 400 and not r["reply"]["ok"] and says in r["reply"]["error"], (body, r)
    assert "outside" in b.evaluate("document.getElementById('error').textContent")
    status, reply = server.post(b"x" * 70000)
    assert status == 413 and "too long" in reply["error"]
    # a good value still applies, and the run steps on after a resume
    assert server.post(b'{"cmd": "set", "name": "stiffness", "value": 1.0}')[0] == 200
    s0 = server.json("/status")["step"]
    b.key(" ")
    b.wait_for("!viewer.paused", 30)
    b.wait_for(f"+document.getElementById('step').textContent > {s0 + 5}", 60)
    assert server.json("/status")["error"] is None


def test_move_mode_drag_moves_the_collider_and_the_particles_respond(browser, server):
    b = browser
    before = _frame(server)
    c0 = np.array(server.json("/info")["collider"]["center"])
    assert before["collider"] is not None
    block = before["pos"].mean(axis=0)           # the block in its corner, (-0.75, -0.75, -0.75)
    inside = lambda f: int(np.sum(np.linalg.norm(f["pos"] - f["collider"][0], axis=1) < 0.25))  # noqa: E731
    assert inside(before) == 0
    # look down on the floor, so that a drag moves the sphere across it at the block's height
    b.evaluate("viewer.camera.pitch = 1.45, viewer.camera.yaw = 0.3, viewer.redraw(), 0")
    b.key("m")
    assert b.evaluate("viewer.mode") == "move"
    x0, y0 = b.evaluate(f"viewer.project({c0.tolist()})")
    x1, y1 = b.evaluate(f"viewer.project({block.tolist()})")
    b.drag(x0, y0, x1, y1, steps=8, pause=0.03)
    b.wait_for("!viewer.colliderBusy()", 30)     # the last position has reached the run
    c1 = np.array(server.json("/info")["collider"]["center"])
    assert np.linalg.norm(c1 - c0) > 0.5 and np.linalg.norm(c1[[0, 2]] - block[[0, 2]]) < 0.2
    # the sphere now sits in the block; the spheres it overlaps are pushed out of it, fast: the
    # fastest sphere, about 0.01 before (the block spreading on the floor), is several times that
    # within the first steps after. Watched over steps, not seconds: a loaded machine may take
    # seconds for a few steps
    slow = 4 * max(before["color_range"][1], 1e-3)
    moved_at, fastest, t0 = _frame(server, "none")["step"], 0.0, time.monotonic()
    while fastest <= slow and time.monotonic() - t0 < 120:
        after = _frame(server)
        fastest = max(fastest, after["color_range"][1])
        if after["step"] > moved_at + 200:
            break
        time.sleep(0.05)
    assert fastest > slow
    b.key("v")
    assert b.evaluate("viewer.mode") == "view"


def test_d_dumps_the_grid_on_the_page_and_the_console(browser, server):
    from particlesim.viewer.grid_dump import histogram_from_positions, summarize
    b = browser
    b.key(" ")
    b.wait_for("viewer.paused && viewer.frame.paused", 30)
    b.key("d")
    b.wait_for("viewer.grid !== null", 30)
    g = b.evaluate("viewer.grid")
    assert g["particles"] == N and g["cells"] == sum(g["histogram"]) and g["empty"] == g["histogram"][0]
    assert g["max_per_cell"] == len(g["histogram"]) - 1
    text = b.evaluate("document.getElementById('grid').textContent")
    assert f"{g['empty']} empty" in text and f"max {g['max_per_cell']} per cell" in text
    # the grid's own table against the (quantised) positions of the same step, binned on its
    # lattice: a sphere within 3e-5 of a cell face may
    # land in the next cell
    f = _frame(server, "none")
    assert f["step"] == g["step"]
    lo, hi = np.array([-1.0] * 3), np.array([1.0] * 3)
    dims = np.array([int(x) for x in re.search(r"(\d+) x (\d+) x (\d+) cells", g["source"]).groups()])
    binned = summarize(histogram_from_positions(f["pos"], lo, (hi - lo) / dims, dims), "")["histogram"]
    k = max(len(binned), len(g["histogram"]))
    pad = lambda h: np.array(h + [0] * (k - len(h)))  # noqa: E731
    assert np.abs(pad(g["histogram"]) - pad(binned)).sum() <= N // 100
    b.key(" ")
    b.wait_for("!viewer.paused", 30)


def test_screenshot(browser, tmp_path):
    b = browser
    b.evaluate("viewer.camera.pitch = 0.35, viewer.camera.yaw = 0.7, viewer.redraw(), 0")
    time.sleep(0.3)
    path = b.screenshot(str(tmp_path / "viewer.png"))
    with open(path, "rb") as f:
        png = f.read()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20000
    if os.environ.get("PARTICLESIM_UPDATE_DOCS") == "1":
        with open(os.path.join(ROOT, "docs", "img", "viewer.png"), "wb") as f:
            f.write(png)


def test_q_ends_the_server_cleanly_with_the_trajectory_closed(browser, server, traj_path):
    b = browser
    b.key("q")
    code, out = server.finish(30)
    assert code == 0, out
    assert "trajectory" in out and "closed" in out and "done" in out
    b.wait_for("viewer.ended", 30)
    from particlesim.io import Trajectory
    with warnings.catch_warnings():
        warnings.simplefilter("error")         # a file not closed cleanly warns (H5MDRecoveryWarning)
        with Trajectory(traj_path) as t:
            assert t.n_frames >= 2 and len(t.frame(-1)["position"]) == N


# -- playback ------------------------------------------------------------------------------------
def test_playback_of_the_trajectory(browser, traj_path):
    # in this process (a playback needs no kernels): the server of `particlesim view FILE.h5`
    import threading
    from particlesim.viewer.playback import Playback
    from particlesim.viewer.server import ViewerServer
    app = Playback(traj_path, log=lambda line: None)
    srv = ViewerServer(app, "127.0.0.1", 0, log=lambda line: None).start()
    done = threading.Thread(target=app.run)
    done.start()
    s = Server.__new__(Server)
    s._url = srv.url
    try:
        info = s.json("/info")
        assert info["mode"] == "playback" and info["n_frames"] >= 2 and info["n"] == N
        assert s.post(b'{"cmd": "pause"}')[0] == 400      # nothing to steer in a file
        b = browser
        b.navigate(s.url)
        b.wait_for("window.viewer && viewer.ready && viewer.framesReceived > 0", 60)
        assert not b.evaluate("document.getElementById('timeline').hidden")
        assert b.evaluate("viewer.pixelStats()")["lit"] > 500
        b.key(" ")                                          # play
        b.wait_for("viewer.frame && viewer.frame.serial > 0", 30)
        b.key("q")
        done.join(30)
        assert not done.is_alive()
    finally:
        app.quit_event.set()
        srv.stop()
