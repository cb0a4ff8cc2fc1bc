"""``particlesim view SCENE|FILE.toml|FILE.h5 [--backend cpu|cuda] [--port N] [--host H] [--out traj.h5]``.

Importing this module is cheap (no numba); :func:`run` does the work. A scene (a built-in
name or a TOML file) is run live and steered from the page; a trajectory (``.h5``) is
played back. Under ``mpirun -n P`` every rank runs its slab and rank 0 serves.
"""
import os
import sys

#: trajectory file endings: those are played back, anything else is a scene
TRAJECTORY_EXTENSIONS = (".h5", ".hdf5", ".h5md")


def add_parser(sub):
    v = sub.add_parser("view", help="watch and steer a run (or play back a trajectory) in the browser")
    v.add_argument("target", help="built-in scene name, FILE.toml, or a trajectory FILE.h5 to play back")
    v.add_argument("--backend", choices=("cpu", "cuda"), default="cpu")
    v.add_argument("--precision", choices=("float32", "float64"))
    v.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a scene key")
    v.add_argument("--port", type=int, default=8000, help="port to serve on (0: a free one; default 8000)")
    v.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1, this machine only: reach a remote node "
                        "through an SSH tunnel)")
    v.add_argument("--out", help="also write the run's trajectory (H5MD), every [output] every steps")
    v.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    v.add_argument("--paused", action="store_true", help="start paused (space or Enter in the page to go on)")
    v.add_argument("--no-browser", action="store_true", help="do not open a browser, only print the URL")
    v.set_defaults(func=run)
    return v


def _say(msg):
    print(msg, file=sys.stderr, flush=True)


def _fail(msg):
    from ..cli import EXIT_BAD_INPUT
    _say(f"particlesim: error: {msg}")
    return EXIT_BAD_INPUT


def _open_browser(url):
    """Open ``url`` where a desktop can show it; a text-mode browser would take the terminal."""
    if sys.platform in ("darwin", "win32") or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        import webbrowser
        try:
            webbrowser.open(url)
        except webbrowser.Error:
            pass


def run(a):
    from ..cli import _mpi_size, _report_compiling
    if not 0 <= a.port <= 65535:
        return _fail(f"--port must be 0 .. 65535, got {a.port}")
    playback = a.target.lower().endswith(TRAJECTORY_EXTENSIONS)
    size = _mpi_size()
    comm = None
    if size > 1:
        from ..mpi import world
        comm = world()
    root = comm is None or comm.rank == 0
    if playback:
        if a.out or a.set or size > 1:
            return _fail(f"{a.target}: a trajectory is played back as it is: --out, --set and mpirun are for "
                         "running a scene")
        from .playback import Playback
        app = Playback(a.target)   # H5MDError: one line from the cli
        what = f"{app.path}: {app.traj.n_frames} frames of {app.info()['n']} particles"
    else:
        from ..scene import load_scene
        scene = load_scene(a.target, a.set or ())
        if a.out and os.path.exists(a.out) and not a.overwrite:
            return _fail(f"{a.out}: output exists (use --overwrite to replace it)")
        if a.out and not os.path.isdir(os.path.dirname(os.path.abspath(a.out))):
            return _fail(f"{a.out}: --out directory {os.path.dirname(os.path.abspath(a.out))} does not exist")
        _report_compiling()

        def make_sim():
            if comm is not None:
                from ..mpi.driver import MPISimulation
                return MPISimulation(scene, backend=a.backend, precision=a.precision)
            from ..simulation import make_simulation
            return make_simulation(scene, backend=a.backend, precision=a.precision)

        from .live import LiveSession
        app = LiveSession(make_sim, out=a.out, comm=comm)
        app.paused = bool(a.paused)
        what = (f"scene {scene.name} ({scene['scene']['model']}, {app.sim.n} particles, "
                f"{a.backend}{f', {size} ranks' if size > 1 else ''})")
    server = None
    if root:
        from .server import ViewerServer
        try:
            server = ViewerServer(app, a.host, a.port).start()
        except OSError as e:
            if comm is not None:
                comm.Abort(2)
            return _fail(f"cannot listen on {a.host}:{a.port}: {e.strerror or e}")
        print(f"particlesim view: {what}", flush=True)
        print(f"particlesim view: open {server.url}  (space pause, Enter step, q quit; Ctrl-C here ends it)",
              flush=True)
        if not a.no_browser:
            _open_browser(server.url)
    import signal

    def _terminate(signum, frame):   # a batch system's SIGTERM ends the run as Ctrl-C does
        raise KeyboardInterrupt
    previous = None
    try:
        previous = signal.signal(signal.SIGTERM, _terminate)
    except ValueError:               # not the main thread (the viewer run from a script's thread)
        pass
    try:
        app.run()
    except KeyboardInterrupt:
        if root:
            print("particlesim view: interrupted", flush=True)
    finally:
        if server is not None:
            server.stop()
        if previous is not None:     # the caller's handler again (a script, a test process)
            signal.signal(signal.SIGTERM, previous)
    if root:
        print("particlesim view: done", flush=True)
    return 0
