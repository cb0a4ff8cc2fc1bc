"""A live run behind the page: the step loop, the controls, the frames it hands out.

The simulation steps in the main thread as fast as it can (:meth:`LiveSession.run`); the
HTTP threads never touch it. They put checked commands (:mod:`.protocol`) on a queue and
wait for the loop's reply, and read frames from the last snapshot. The loop takes a
snapshot (host copies of the positions and of what the colouring needs) only when the page
has fetched the previous one and at most every ``min_interval`` seconds, so a page that
asks for 30 frames a second costs the run 30 copies a second and nothing else; frames are
quantised (:mod:`.stream`) in the HTTP thread that serves them.

Under MPI every rank runs the loop; rank 0 serves. Each pass of the loop starts with a
broadcast of rank 0's plan (the commands, step or not, snapshot or not), so every rank
applies the same commands in the same order, steps together, and meets the same
collectives (the gather of a snapshot, a trajectory frame, a reset).
"""
import queue
import threading
import time

import numpy as np

from ..render.files import _table_of_text, scene_picture_defaults, text_defaults
from .grid_dump import dump_grid, format_dump
from .stream import COLOR_HEIGHT, COLOR_MAGNITUDE, COLOR_NONE, COLOR_SCALAR, encode_soa

#: colourings every run offers besides its attributes
BASE_COLORINGS = ("speed", "height")
#: attributes never offered as a colouring (bookkeeping, or what the page already shows)
_NOT_COLORINGS = {"pos", "id"}
#: a colouring asked for within this many seconds is in every snapshot
WANT_S = 3.0
#: how long an HTTP thread waits for the loop to apply a command (a reset recompiles nothing
#: but rebuilds the run; a step of 1M particles takes a second)
REPLY_TIMEOUT_S = 120.0


class _Pending:
    """A command waiting for the loop, and the reply the loop leaves for it."""

    __slots__ = ("cmd", "done", "reply")

    def __init__(self, cmd):
        self.cmd, self.done, self.reply = cmd, threading.Event(), None


class _Snapshot:
    """Host copies of one state, with what a frame header needs."""

    def __init__(self, serial, arrays, step, t, collider, rate, paused):
        self.serial, self.arrays, self.step, self.time = serial, arrays, step, t
        self.collider, self.rate, self.paused = collider, rate, paused
        self.encoded = {}          # colouring -> frame bytes (the first page to ask encodes)
        self.lock = threading.Lock()


class LiveSession:
    """The run the viewer shows and steers.

    Parameters
    ----------
    make_sim : callable ``make_sim() -> sim``, builds the run from its scene (called again by
        ``reset``; collective under MPI)
    out : trajectory path or None; frames every ``[output] every`` steps (a reset starts the
        file again)
    comm : mpi4py communicator of an MPI run, or None
    min_interval : float, seconds between two snapshots at least
    log : callable taking one line (the server console)
    """

    def __init__(self, make_sim, out=None, comm=None, min_interval=1 / 60, log=None):
        self.make_sim, self.out, self.comm = make_sim, out, comm
        self.rank = comm.rank if comm is not None else 0
        self.size = comm.size if comm is not None else 1
        self.root = self.rank == 0
        self.min_interval = float(min_interval)
        self.log = log or (lambda line: print(line, flush=True))
        self.queue = queue.Queue()
        self.paused = False
        self.error = None          # the run's failure (a NaN...): the run pauses until a reset
        self.last_dump = None
        self.writer = None
        self._snap = None
        self._serial = 0
        self._fetched = threading.Event()   # the page took the last snapshot
        self._fetched.set()
        self._dirty = True                  # the state changed since the last snapshot
        self._last_snap_t = 0.0
        self._want = {}                     # colouring -> when a page last asked for it
        self._rate = 0.0
        self._rate_mark = (time.perf_counter(), 0)
        self.quit_event = threading.Event()
        self._build()

    # -- the run -------------------------------------------------------------------------------
    def _build(self):
        sim = self.make_sim()
        self.sim = sim
        scene = sim.scene
        self.scene = scene
        table = _table_of_text(scene.text)
        radius, up = text_defaults(scene.text)
        self.up = up
        self.radius = float(radius) if radius is not None else 0.0
        st = sim.state
        names = st.travelling_names
        self.vectors = {k for k in names if st[k].ndim == 2}
        floats = [k for k in names if np.issubdtype(st[k].dtype, np.floating) and k not in _NOT_COLORINGS]
        self.colorings = tuple(c for c in BASE_COLORINGS if c != "speed" or "vel" in names) + tuple(
            k for k in floats if k != "vel")
        default = scene_picture_defaults(table).get("color_by") or ("speed" if "vel" in names else "height")
        self.default_color = default if default in self.colorings else self.colorings[0]
        self.heading = "heading" if "heading" in names else None
        if self.out and self.writer is None:
            self.writer = sim.open_writer(self.out, overwrite=True)
            sim.write_frame(self.writer)
        self.every = scene["output"]["every"]
        self._info = self._make_info()
        self._dirty = True

    def _tunables(self):
        t = getattr(self.sim, "tunables", None)
        return t() if callable(t) else {}

    def _collider(self):
        """(centre, radius) of the collider sphere, or None. The centre is where a pending move
        ends (``destination``): a move is applied by the next step, and the page, /info and a
        reply to the move itself must already show it, or a drag's last position would read as
        the one before it until the run steps."""
        c = getattr(self.sim, "collider", None)
        if c is None:
            return None
        center = getattr(c, "destination", c.center)
        return np.asarray(center, np.float64).reshape(3), float(c.radius)

    def _make_info(self):
        box = self.scene["box"]
        c = self._collider()
        return {"mode": "live", "scene": self.scene.name, "model": self.scene["scene"]["model"],
                "backend": self.sim.backend, "ranks": self.size,
                "n": int(self.sim.n) if self.size == 1 else None,
                "box": {"lo": [float(x) for x in box["lo"]], "hi": [float(x) for x in box["hi"]]},
                "up": [float(x) for x in self.up], "radius": self.radius, "dt": float(self.sim.dt),
                "colorings": list(self.colorings), "default_color": self.default_color,
                "glyph": self.heading is not None, "tunables": self._tunables(),
                "collider": None if c is None else {"center": c[0].tolist(), "radius": c[1]},
                "movable_collider": c is not None and hasattr(self.sim, "move_collider")}

    # -- what the HTTP threads call (rank 0) -----------------------------------------------------
    def info(self):
        info = dict(self._info)
        if info["n"] is None:
            info["n"] = self._snap_n()
        return info

    def _snap_n(self):
        s = self._snap
        return int(s.arrays["pos"].shape[1]) if s is not None else 0

    def status(self):
        return {"step": int(self.sim.step_count), "time": float(self.sim.time), "paused": self.paused,
                "steps_per_s": self._rate, "error": self.error, "grid": self.last_dump,
                "serial": self._snap.serial if self._snap is not None else None}

    def control(self, cmd):
        """Apply ``cmd`` (a checked :class:`~.protocol.Command`) in the loop; ``(http status, reply)``."""
        if cmd.name == "set" and cmd.args["name"] not in self._info["tunables"]:
            known = ", ".join(self._info["tunables"]) or "none in this scene"
            return 400, {"ok": False, "error": f"'set': no tunable parameter {cmd.args['name']!r} (tunable: {known})"}
        if cmd.name == "collider" and not self._info["movable_collider"]:
            return 400, {"ok": False, "error": "'collider': this scene has no collider sphere "
                                               "(the cube_collider scene has one)"}
        p = _Pending(cmd)
        self.queue.put(p)
        if not p.done.wait(REPLY_TIMEOUT_S):
            return 503, {"ok": False, "error": f"'{cmd.name}': the run did not answer in {REPLY_TIMEOUT_S:g} s"}
        return (200 if p.reply.get("ok") else 400), p.reply

    def frame(self, color, have):
        """The current frame's bytes coloured by ``color`` (or the default), or None when the
        page already holds it (``have`` is its serial)."""
        color = color or self.default_color
        self._want[color] = time.perf_counter()
        s = self._snap
        if s is None or (have is not None and have == s.serial):
            self._fetched.set()
            return None
        with s.lock:
            data = s.encoded.get(color)
            if data is None:
                data = self._encode(s, color)
                s.encoded[color] = data
        self._fetched.set()
        return data

    def _encode(self, s, color):
        a = s.arrays
        key = "vel" if color == "speed" else color
        if color == "height":
            mode, vals = COLOR_HEIGHT, None
        elif key in a:
            vals = a[key]
            mode = COLOR_MAGNITUDE if vals.ndim == 2 else COLOR_SCALAR
        else:          # the snapshot was taken for another colouring: the next one has this one
            mode, vals = COLOR_NONE, None
            self._dirty = True
        box = self._info["box"]
        h = a.get(self.heading) if self.heading else None
        return encode_soa(a["pos"], box["lo"], box["hi"], color=mode, vals=vals, up=self.up,
                          heading=None if h is None else h.T, step=s.step, time=s.time, collider=s.collider,
                          radius=self.radius, serial=s.serial, rate=s.rate, paused=s.paused)

    # -- the loop (every rank, main thread) -------------------------------------------------------
    def run(self):
        """Step, apply commands and take snapshots until ``quit`` (or Ctrl-C); closes the
        trajectory. Returns the number of steps run."""
        start = self.sim.step_count
        try:
            # the initial state, on the page before the first step (which may load kernels)
            self._take_snapshot()
            while True:
                plan = self._plan()
                if self.size > 1:
                    plan = self.comm.bcast(plan if self.root else None, root=0)
                commands, step, snap = plan
                stop = False
                for k, cmd in enumerate(commands):
                    reply = self._apply(cmd)
                    if self.root:
                        self._pending[k].reply = reply
                        self._pending[k].done.set()
                    stop = stop or cmd.name == "quit"
                if stop:
                    break
                if step:
                    self._step(1)
                if snap if self.size > 1 else self._snapshot_due():
                    self._take_snapshot()
                self._update_rate()
        finally:
            self._close()
        return self.sim.step_count - start

    def _plan(self):
        """Rank 0: ``(commands, step?, snapshot?)`` for this pass (waits a little when paused)."""
        if not self.root:
            return None
        self._pending = []
        block = self.paused or self.error is not None
        try:
            while True:
                self._pending.append(self.queue.get(block=block and not self._pending and not self._snapshot_due(),
                                                    timeout=0.02))
        except queue.Empty:
            pass
        cmds = [p.cmd for p in self._pending]
        step = not (self.paused or self.error is not None) and not any(c.name in ("pause", "step", "quit")
                                                                       for c in cmds)
        # under MPI the snapshot is collective: decided here, for every rank
        snap = self.size > 1 and self._snapshot_due()
        return cmds, step, snap

    def _snapshot_due(self):
        return (self._fetched.is_set() and self._dirty
                and time.perf_counter() - self._last_snap_t >= self.min_interval)

    def _step(self, k):
        from ..engine import SimulationError
        try:
            for _ in range(k):
                self.sim.step(1)
                if self.writer is not None and self.sim.step_count % self.every == 0:
                    self.sim.write_frame(self.writer)
        except SimulationError as e:
            self.error = str(e)
            self.paused = True
            if self.root:
                self.log(f"particlesim view: run stopped: {e} (press r to reset)")
        self._dirty = True

    def _apply(self, cmd):
        """Apply one command on this rank; the reply dict (used on rank 0)."""
        name, args = cmd.name, cmd.args
        try:
            if name == "pause":
                self.paused = args.get("paused", not self.paused)
                self._dirty = True
                return {"ok": True, "paused": self.paused, "step": int(self.sim.step_count)}
            if name == "step":
                self.paused = True
                if self.error is None:
                    self._step(args["count"])
                self._dirty = True
                return {"ok": self.error is None, "step": int(self.sim.step_count), "paused": True,
                        **({"error": self.error} if self.error else {})}
            if name == "quit":
                self.quit_event.set()
                return {"ok": True, "step": int(self.sim.step_count)}
            if name == "reset":
                self._reset()
                return {"ok": True, "step": int(self.sim.step_count), "info": self._info}
            if name == "set":
                self.sim.set_tunable(args["name"], args["value"])
                self._info["tunables"] = self._tunables()
                self._dirty = True
                return {"ok": True, "tunables": self._info["tunables"]}
            if name == "collider":
                self.sim.move_collider(np.asarray(args["center"], np.float64))
                c = self._collider()
                self._info["collider"] = {"center": c[0].tolist(), "radius": c[1]}
                self._dirty = True
                return {"ok": True, "collider": self._info["collider"]}
            if name == "dump_grid":
                return self._dump()
        except (KeyError, ValueError) as e:
            msg = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
            return {"ok": False, "error": f"'{name}': {msg}"}
        return {"ok": False, "error": f"'{name}' is not handled by a live run"}

    def _dump(self):
        pos = None
        if self.size > 1 or getattr(self.sim, "grid", None) is None:
            pos = self._host(("pos",))
            if not self.root:
                return {"ok": True}
            pos = pos["pos"].T
        d = dump_grid(self.sim, pos)
        d["step"] = int(self.sim.step_count)
        self.last_dump = d
        for line in format_dump(d):
            self.log(line)
        return {"ok": True, "grid": d}

    def _reset(self):
        if self.writer is not None:
            self.writer.close()
            self.writer = None
        self.error = None
        self._build()
        if self.root:
            self.log(f"particlesim view: reset to step {self.sim.step_count}")

    def _host(self, names):
        """Host copies of the live particles' arrays as the state holds them, vectors (3, n),
        scalars (n,); under MPI gathered to rank 0 (None elsewhere). Collective under MPI."""
        if self.size > 1:
            full = self.sim.gather(names)
            if full is None:
                return None
            return {k: np.ascontiguousarray(v.T) if v.ndim == 2 else v for k, v in full.items()}
        st = self.sim.state
        # one contiguous copy per row: no transpose on the run's thread
        return {k: np.array(st.be.to_host(st[k])[..., :st.n]) for k in names}

    def _take_snapshot(self):
        # what the colourings pages asked for in the last WANT_S seconds need (two pages, or
        # a page and a script, may colour differently)
        now = time.perf_counter()
        colors = [c for c, t in list(self._want.items()) if now - t < WANT_S] or [self.default_color]
        names = ["pos"]
        for color in colors:
            if color == "speed":
                names.append("vel")
            elif color != "height":
                names.append(color)
        if self.heading:
            names.append(self.heading)
        if self.size > 1:
            names.append("id")     # gather sorts by id
        arrays = self._host(tuple(dict.fromkeys(names)))
        self._last_snap_t = time.perf_counter()
        self._dirty = False
        if not self.root:
            return
        self._fetched.clear()
        self._serial += 1
        self._snap = _Snapshot(self._serial, arrays, int(self.sim.step_count), float(self.sim.time),
                               self._collider(), 0.0 if self.paused else self._rate, self.paused)

    def _update_rate(self):
        now = time.perf_counter()
        t0, s0 = self._rate_mark
        if now - t0 >= 0.5:
            steps = self.sim.step_count - s0
            self._rate = steps / (now - t0) if not self.paused else 0.0
            self._rate_mark = (now, self.sim.step_count)

    def _close(self):
        if self.writer is not None:
            w, self.writer = self.writer, None
            w.close()
            if self.root:
                self.log(f"particlesim view: trajectory {self.out} closed ({w.n_frames} frames)")

