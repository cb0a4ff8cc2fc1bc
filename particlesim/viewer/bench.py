"""What watching costs: ``python -m particlesim.viewer.bench [--n 1048576] [--seconds 8] [--repeats 3]``.

One live session of the DEM benchmark scene (:func:`particlesim.bench.dem_scene`, ``n``
spheres) steps in a thread for the whole run while the main thread measures, in turn:

``unviewed``    the session's steps per second with no page attached (nothing fetched);
``client``      the same while a plain HTTP client takes a quantised frame every 0.1 s (what a
                page on another machine, through an SSH tunnel, costs the run: the snapshots and
                their encoding);
``page``        the same while headless Chromium on this machine shows the page (30 frames a
                second asked; the browser draws with SwiftShader on the same cores as the run);
``page_bench``  the page in ``?bench=1`` mode, taking whole frames as fast as it can: the frames
                per second that reach it (fetched, parsed, uploaded to WebGL, drawn);
``page_nodraw`` the same without drawing (``?bench=1&draw=0``): the transfer alone, as a page
                on a machine with a GPU would see it (SwiftShader draws 1M sprites on the CPU).

Each phase runs ``--seconds`` and the cycle ``--repeats`` times (best of each is reported, with
the machine's load). Also timed: the bare ``sim.step`` loop before the session, and encoding one
frame. Prints one JSON record.
"""
import argparse
import json
import os
import threading
import time
import urllib.request


def _loadavg():
    try:
        with open("/proc/loadavg") as f:
            return f.read().split()[0]
    except OSError:
        return None


def _steps_during(session, seconds, during=None):
    """Steps per second of the session's loop over ``seconds`` (``during()`` runs meanwhile)."""
    c0, t0 = session.sim.step_count, time.perf_counter()
    if during is not None:
        during(seconds)
    else:
        time.sleep(seconds)
    return (session.sim.step_count - c0) / (time.perf_counter() - t0)


def _client(url, seconds, interval=0.1):
    """Take a frame every ``interval`` s for ``seconds``; the frames' sizes."""
    sizes = []
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        t = time.perf_counter()
        with urllib.request.urlopen(url + "frame?color=height", timeout=60) as r:
            sizes.append(len(r.read()))
        time.sleep(max(0.0, interval - (time.perf_counter() - t)))
    return sizes


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=1 << 20)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--backend", choices=("cpu", "cuda"), default="cpu")
    ap.add_argument("--no-browser", action="store_true", help="skip the phases that need Chromium")
    a = ap.parse_args(argv)

    import numba

    from ..bench import dem_scene
    from ..simulation import make_simulation
    from .live import LiveSession
    from .protocol import Command
    from .server import ViewerServer

    scene = dem_scene(a.n)
    rec = {"n": a.n, "backend": a.backend, "threads": numba.get_num_threads(), "seconds": a.seconds,
           "load_start": _loadavg()}
    t = time.perf_counter()
    session = LiveSession(lambda: make_simulation(scene, backend=a.backend), log=lambda line: None)
    sim = session.sim
    sim.step(2)                                   # kernels loaded or compiled
    sim.be.synchronize()
    rec["setup_s"] = time.perf_counter() - t
    bare = []
    for _ in range(a.repeats):
        c0, t0 = sim.step_count, time.perf_counter()
        while time.perf_counter() - t0 < a.seconds / 2:
            sim.step(1)
        sim.be.synchronize()
        bare.append((sim.step_count - c0) / (time.perf_counter() - t0))
    rec["bare_steps_per_s"] = max(bare)
    # one frame, encoded as the server does it
    session._want["height"] = time.perf_counter()
    session._take_snapshot()
    enc = []
    for _ in range(5):
        t0 = time.perf_counter()
        data = session._encode(session._snap, "height")
        enc.append(time.perf_counter() - t0)
    rec["encode_ms"] = 1e3 * min(enc)
    rec["frame_bytes"] = len(data)

    server = ViewerServer(session, "127.0.0.1", 0, log=lambda line: None).start()
    loop = threading.Thread(target=session.run, name="particlesim-session")
    loop.start()
    phases = {"unviewed": [], "client": [], "page": [], "page_bench": [], "page_nodraw": []}
    fps = {"page": [], "page_bench": [], "page_nodraw": []}
    query = {"page": "", "page_bench": "?bench=1", "page_nodraw": "?bench=1&draw=0"}
    browser = None
    try:
        if not a.no_browser:
            from .browser import Chromium
            browser = Chromium(width=800, height=600, timeout=120)
            time.sleep(5)                       # its start-up done: an idle about:blank costs nothing
        for _ in range(a.repeats):
            rec_load = _loadavg()
            phases["unviewed"].append(_steps_during(session, a.seconds))
            phases["client"].append(_steps_during(session, a.seconds,
                                                  lambda s: _client(server.url, s)))
            if browser is None:
                continue
            for mode in fps:
                browser.navigate(server.url + query[mode])
                browser.wait_for("window.viewer && viewer.framesReceived > 0", 120)
                f0 = browser.evaluate("viewer.framesReceived")
                t0 = time.perf_counter()
                phases[mode].append(_steps_during(session, a.seconds))
                fps[mode].append((browser.evaluate("viewer.framesReceived") - f0) / (time.perf_counter() - t0))
                browser.navigate("about:blank")
            rec.setdefault("load_per_cycle", []).append(rec_load)
    finally:
        session.control(Command("quit"))
        loop.join(60)
        server.stop()
        if browser is not None:
            browser.close()
    for k, v in phases.items():
        if v:
            rec[f"{k}_steps_per_s"] = max(v)
            rec[f"{k}_all"] = [round(x, 3) for x in v]
    for k, v in fps.items():
        if v:
            rec[f"{k}_fps"] = max(v)
            rec[f"{k}_fps_all"] = [round(x, 2) for x in v]
    rec["load_end"] = _loadavg()
    rec["cpus"] = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(json.dumps(rec, indent=1))
    return rec


if __name__ == "__main__":
    main()
