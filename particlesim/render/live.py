"""Pictures drawn during a run: ``particlesim run ... --render-every K --frames DIR [--movie out.gif]``.

Every ``K`` steps (and at step 0) the running simulation's state is splatted by the
renderer on the run's own backend, straight from the state arrays (no trajectory needed;
the host reads the positions only where the default camera frames them or ``color_by``
colours them), and written as ``DIR/frame_<step, 6 digits>.png``. The
picture is the one ``particlesim render TRAJ.h5 --frame J`` draws of the trajectory frame
of the same step: the same attributes (``color``, ``alpha``, ``size``, ``shape`` and a
``heading`` for glyphs, when the model has them), the same defaults (size from the
scene's ``[particles] radius``, *up* against gravity, the box edges, the model's colouring
and footprint), the same camera (the scene's ``[render]`` settings, then the picture
options; by default :func:`~particlesim.render.files.auto_camera` of the frame) and the same
per-frame automatic exposure and colour range. ``--movie`` assembles the PNGs into a GIF/MP4 after the run.

Under MPI the state is gathered to rank 0 (as for a trajectory frame) and drawn there.
"""
import os

import numpy as np

from .core import SHAPES, Renderer, RenderError, write_image
from .files import (MOVIE_EXTENSIONS, _render_attrs, _table_of_text, auto_camera, check_output, color_values,
                    is_planar, ramp, scene_picture_defaults, text_defaults, write_movie)

#: frame file names, by step
FRAME_NAME = "frame_{:06d}.png"
#: render attributes read from the state when the model has them (state name = trajectory field)
_FIELDS = {"color": 3, "alpha": 1, "size": 1, "shape": 1}


def frame_path(directory, step):
    return os.path.join(os.fspath(directory), FRAME_NAME.format(int(step)))


def check_frames_dir(directory, overwrite):
    """Refuse a frames directory that is a file, has no parent, or holds files (without
    ``overwrite``). Returns an error message, or None."""
    d = os.fspath(directory)
    if os.path.exists(d) and not os.path.isdir(d):
        return f"{d}: --frames must name a directory, and this is a file"
    if os.path.isdir(d):
        if os.listdir(d) and not overwrite:
            return f"{d}: frames directory is not empty (use --overwrite to write frames into it)"
        return None
    parent = os.path.dirname(os.path.abspath(d))
    if not os.path.isdir(parent):
        return f"{d}: cannot create the frames directory: {parent} does not exist"
    return None


class LivePlan:
    """What to draw during a run, checked before the run starts (see :func:`plan`)."""

    def __init__(self, every, frames, movie, fps, settings, overwrite):
        self.every, self.frames, self.movie, self.fps = every, frames, movie, fps
        self.settings, self.overwrite = settings, overwrite


def plan(a, scene):
    """``(LivePlan or None, error message or None)`` from the ``run`` arguments and the scene.

    Frames are drawn when ``--render-every`` / ``--frames`` (or the scene's ``[render] every``
    and ``frames``) ask for them; every output is checked here, before anything runs."""
    from .command import picture_settings
    sec = scene["render"] if "render" in scene.sections else {}
    if getattr(a, "render_every", None) is not None and a.render_every < 1:
        return None, f"--render-every must be >= 1, got {a.render_every}"
    every = getattr(a, "render_every", None) or sec.get("every")
    frames = getattr(a, "frames", None) or sec.get("frames")
    movie = getattr(a, "movie", None) or sec.get("movie")
    fps = getattr(a, "fps", None) or sec.get("fps") or 10.0
    asked = getattr(a, "render_every", None) or getattr(a, "frames", None) or getattr(a, "movie", None)
    if every is None and frames is None:
        return (None, "--movie needs frames: give --render-every K and --frames DIR") if movie else (None, None)
    if every is None:
        return None, "--frames needs --render-every K (or [render] every in the scene)"
    if frames is None:
        return None, (f"--render-every {every} needs --frames DIR (or [render] frames in the scene)" if asked
                      else f"{scene.source}: [render] every needs [render] frames (the frames directory)")
    err = check_frames_dir(frames, a.overwrite)
    if err:
        return None, err
    if movie:
        try:
            check_output(movie, MOVIE_EXTENSIONS, a.overwrite)
        except RenderError as e:
            return None, str(e)
        except FileExistsError:
            return None, f"{movie}: output exists (use --overwrite to replace it)"
        if not fps > 0:
            return None, f"--fps must be positive, got {fps}"
    try:
        s = picture_settings(a, sec, scene_picture_defaults(_table_of_text(scene.text)))
    except RenderError as e:
        return None, str(e)
    if getattr(a, "color_by", None) is not None or s["color_by"] in ("pressure", "density"):
        # frames during a run take the model's colouring (DEM: by height); another is chosen
        # when the trajectory is rendered
        return None, ("--color-by is not available for frames drawn during a run (they use the model's "
                      "default colouring); render the trajectory with `particlesim render --color-by`")
    return LivePlan(int(every), os.fspath(frames), movie, float(fps), s, a.overwrite), None


class LiveRenderer:
    """Draws ``plan`` pictures of ``sim`` (a Simulation, or an MPISimulation: rank 0 draws)."""

    def __init__(self, sim, plan):
        from .command import settings_camera
        self.sim, self.plan = sim, plan
        s = plan.settings
        self.mpi = getattr(sim, "size", 1) > 1 and hasattr(sim, "gather")
        self.root = (not self.mpi) or sim.rank == 0
        scene = sim.scene
        radius, up = text_defaults(scene.text)
        box = scene["box"]
        self.lo, self.hi = np.asarray(box["lo"], float), np.asarray(box["hi"], float)
        if s["size"] is None:
            s["size"] = radius if radius is not None else 0.004 * float((self.hi - self.lo).max())
        if not (s["size"] >= 0 and np.isfinite(s["size"])):
            raise RenderError(f"particle size must be a finite number >= 0, got {s['size']}")
        self.up = up
        self.planar = is_planar(_table_of_text(scene.text))
        # None: the default camera, fitted to each frame (auto_camera), as `render` does
        self.camera = settings_camera(s, self.lo, self.hi, up)
        names = sim.state.names
        self.fields = [f for f in _FIELDS if f in names]
        hf = s["heading_field"]
        if hf is None:
            hf = "heading" if "heading" in names else None
        elif hf not in names or sim_components(sim, hf) != 3:
            raise RenderError(f"--heading-field {hf!r}: the model has no 3-component attribute of that name")
        self.heading = hf
        self.written = []
        self.backend = s["render_backend"] or ("cpu" if self.mpi else sim.backend)
        self.renderer = Renderer(s["width"], s["height"], self.backend, "float32") if self.root else None
        self._bufs = {}
        self._opts = {k: s[k] for k in ("footprint", "shutter", "gain", "motion_blur")}
        if self.root:
            os.makedirs(plan.frames, exist_ok=True)

    # -- attributes ----------------------------------------------------------------------------
    def _cast(self, key, a, dtype):
        """``a`` as ``dtype`` on the render backend (a device-to-device copy when it differs)."""
        if a.dtype == dtype:
            return a
        buf = self._bufs.get(key)
        if buf is None or buf.shape != a.shape:
            buf = self.renderer.be.empty(a.shape, dtype)
            self._bufs[key] = buf
        m = a.shape[-1]
        self.renderer.ks.launch("k_put_vec" if a.ndim == 2 else "k_put_scalar", m, a, buf, 0)
        return buf

    def _state_attrs(self):
        st = self.sim.state
        rd = np.dtype(np.float32)
        get = lambda k: self._cast(k, st[k], np.dtype(np.int64) if k == "shape" else rd)  # noqa: E731
        attrs = {"n": st.n, "pos": get("pos"), "vel": get("vel"), "color": None, "alpha": None,
                 "size": np.array([self.plan.settings["size"]]), "shape": None, "heading": None,
                 "has_shape": "shape" in self.fields}
        for f in self.fields:
            attrs[f] = get(f)
        if self.heading:
            attrs["heading"] = get(self.heading)
        if attrs["shape"] is None:
            attrs["shape"] = np.array([SHAPES["glyph"] if self.heading else SHAPES["blob"]], np.int64)
        return attrs

    def _gathered_attrs(self):
        names = ("pos", "vel", "id") + tuple(self.fields) + ((self.heading,) if self.heading else ())
        full = self.sim.gather(tuple(dict.fromkeys(names)))
        if full is None:
            return None
        soa = lambda a: np.ascontiguousarray(np.asarray(a, float).T)  # noqa: E731
        attrs = {"n": len(full["pos"]), "pos": soa(full["pos"]), "vel": soa(full["vel"]), "id": full["id"],
                 "color": None,
                 "alpha": None, "size": np.array([self.plan.settings["size"]]), "shape": None,
                 "heading": None, "has_shape": "shape" in self.fields}
        for f in self.fields:
            attrs[f] = soa(full[f]) if _FIELDS[f] == 3 else np.asarray(full[f], np.int64 if f == "shape" else float)
        if self.heading:
            attrs["heading"] = soa(full[self.heading])
        if attrs["shape"] is None:
            attrs["shape"] = np.array([SHAPES["glyph"] if self.heading else SHAPES["blob"]], np.int64)
        return attrs

    # -- drawing -------------------------------------------------------------------------------
    def draw(self):
        """Write the picture of the current step (collective under MPI); returns its path or None."""
        attrs = self._gathered_attrs() if self.mpi else self._state_attrs()
        if not self.root or attrs is None:
            return None
        s = self.plan.settings
        r = self.renderer
        box = (self.lo, self.hi) if s["box"] else None
        camera = self.camera
        if camera is None or s["color_by"] is not None:
            h = self._host(attrs)
            if camera is None:
                camera = auto_camera(self.lo, self.hi, h["pos"], s["width"], s["height"], self.up, s["size"],
                                     self.planar)
            if s["color_by"] is not None and attrs["color"] is None and attrs["n"]:
                vals, _ = color_values(s["color_by"], h["pos"], h.get("vel"), h.get("id"), self.up)
                attrs["color"] = np.ascontiguousarray(ramp(vals).T)
        exposure = _render_attrs(r, attrs, camera, self._opts, s["exposure"], s["tonemap"], box)
        path = frame_path(self.plan.frames, self.sim.step_count)
        write_image(r.tonemap(exposure, s["tonemap"]), path)
        self.written.append(path)
        return path

    def _host(self, attrs):
        """Host (n, 3) positions, velocities and the ids of the frame being drawn."""
        if self.mpi:
            return {"pos": attrs["pos"].T, "vel": attrs["vel"].T, "id": attrs.get("id")}
        return self.sim.state.to_host(("pos", "vel", "id"))

    def run(self, steps, writer=None, every=None, progress=None):
        """``sim.run(steps, writer, every, progress)`` with a picture every ``plan.every`` steps
        (and at step 0). The run is split at the picture steps; frames go out as before."""
        sim, k = self.sim, self.plan.every
        if sim.step_count == 0 and not self.written:
            self.draw()
        done = 0
        while done < steps:
            seg = min(steps - done, k - sim.step_count % k)
            base = done
            sim.run(seg, writer=writer, every=every,
                    progress=None if progress is None else (lambda d, t, b=base: progress(b + d, steps)))
            done += seg
            if sim.step_count % k == 0:
                self.draw()

    def finish(self, progress=None):
        """Assemble the movie (rank 0); returns a one-line summary for the run report, or None."""
        if not self.root:
            return None
        line = (f"frames     {self.plan.frames} ({len(self.written)} pictures every {self.plan.every} steps, "
                f"{self.plan.settings['width']}x{self.plan.settings['height']})")
        if self.plan.movie and self.written:
            import imageio.v2 as iio
            out = self.plan.movie
            write_movie(out, (iio.imread(p) for p in self.written), self.plan.fps)
            line += f"\nmovie      {out} ({len(self.written)} frames at {self.plan.fps:g} fps)"
        return line


def sim_components(sim, name):
    a = sim.state[name]
    return a.shape[0] if a.ndim == 2 else 1


__all__ = ["plan", "LivePlan", "LiveRenderer", "check_frames_dir", "frame_path", "FRAME_NAME"]
