"""``particlesim view FILE.h5``: the page plays back a trajectory, no simulation.

Any H5MD file :mod:`particlesim.io.h5md` reads works, whatever model wrote it: positions,
and for colouring the velocity (speed), height along the scene's *up* (against its gravity,
from the scene text stored in the file) and every scalar or vector per-particle field the
file has; a file with a ``heading`` field (boids) is drawn as glyphs. The page owns the
timeline (frame index, speed, loop) and asks for ``/frame?frame=K``; frames are read from
the file when asked for, so a long trajectory costs no memory.
"""
import threading

import numpy as np

from ..io import Trajectory
from ..render.files import _table_of_text, scene_picture_defaults, text_defaults
from .stream import COLOR_HEIGHT, COLOR_MAGNITUDE, COLOR_NONE, COLOR_SCALAR, encode_soa

#: trajectory field -> colouring name (the live run's names)
_ALIASES = {"velocity": "speed"}
_NOT_COLORINGS = {"position", "id", "image", "species", "mass", "charge"}


class Playback:
    """The page's view of trajectory ``path`` (an open :class:`~particlesim.io.Trajectory`)."""

    def __init__(self, path, log=None):
        self.traj = Trajectory(path)
        self.path = self.traj.path
        self.log = log or (lambda line: print(line, flush=True))
        self.lock = threading.Lock()           # h5py is not safe across threads
        self.quit_event = threading.Event()
        t = self.traj
        text = t.scene_text
        table = _table_of_text(text)
        radius, up = text_defaults(text)
        self.up, self.radius = up, float(radius) if radius is not None else 0.0
        fields = t.field_names
        shapes = {}
        with self.lock:
            if t.n_frames:
                first = t.frame(0, "all")
                shapes = {k: v.shape for k, v in first.items()}
        self.colorings = ["height"] + ["speed" if f == "velocity" else f for f in fields
                                       if f not in _NOT_COLORINGS and f in shapes
                                       and (len(shapes[f]) == 1 or shapes[f][1:] == (3,))]
        self.colorings = list(dict.fromkeys(self.colorings))
        default = scene_picture_defaults(table).get("color_by") or ("speed" if "velocity" in fields else "height")
        self.default_color = default if default in self.colorings else "height"
        self.heading = "heading" if "heading" in fields else None
        lo, hi = t.box_lo, t.box_hi
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            lo, hi = np.zeros(3), np.ones(3)   # no box in the file: the frames' bounding boxes
        sc = table.get("scene", {}) if isinstance(table.get("scene"), dict) else {}
        self._info = {"mode": "playback", "file": self.path, "scene": sc.get("name"),
                      "model": sc.get("model", "dem" if table else None), "n_frames": t.n_frames,
                      "steps": [int(s) for s in t.steps], "times": [float(x) for x in t.times],
                      "box": {"lo": [float(x) for x in lo], "hi": [float(x) for x in hi]},
                      "up": [float(x) for x in up], "radius": self.radius, "colorings": self.colorings,
                      "default_color": self.default_color, "glyph": self.heading is not None, "tunables": {},
                      "collider": None, "movable_collider": False, "n": t.n_live(0) if t.n_frames else 0}
        self._cache = (None, None)

    def info(self):
        return dict(self._info)

    def status(self):
        return {"step": None, "paused": True, "steps_per_s": 0.0, "error": None, "grid": None, "serial": None,
                "n_frames": self.traj.n_frames}

    def control(self, cmd):
        if cmd.name == "quit":
            self.quit_event.set()
            return 200, {"ok": True}
        return 400, {"ok": False, "error": f"'{cmd.name}' is not available when playing back a trajectory "
                                           "(the page's timeline plays it; q quits)"}

    def frame(self, color, have, k):
        """Frame ``k`` (default 0) coloured by ``color``; None when ``have`` is already ``k``."""
        k = 0 if k is None else k
        color = color or self.default_color
        if have is not None and have == k:
            return None
        key = (k, color)
        if self._cache[0] == key:
            return self._cache[1]
        field = "velocity" if color == "speed" else color
        names = ["position"] + ([field] if color != "height" else []) + ([self.heading] if self.heading else [])
        with self.lock:
            f = self.traj.frame(k, list(dict.fromkeys(names)))
        pos = np.ascontiguousarray(f["position"].T)
        mode, vals = COLOR_HEIGHT, None
        if color != "height":
            v = f.get(field)       # None: the field is not sampled at this frame's step
            mode, vals = (COLOR_NONE, None) if v is None else (COLOR_MAGNITUDE if v.ndim == 2 else COLOR_SCALAR, v.T)
        box = self._info["box"]
        data = encode_soa(pos, box["lo"], box["hi"], color=mode, vals=vals, up=self.up,
                          heading=f.get(self.heading) if self.heading else None, step=self._info["steps"][k],
                          time=self._info["times"][k], radius=self.radius, serial=k, paused=True, playback=True)
        self._cache = (key, data)
        return data

    def run(self):
        """Wait until the page quits (or Ctrl-C); closes the file."""
        try:
            while not self.quit_event.wait(0.2):
                pass
        finally:
            with self.lock:
                self.traj.close()
        return 0
