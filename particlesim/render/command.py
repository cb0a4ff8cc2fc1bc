"""``particlesim render FILE.h5 [--frame K] -o out.png [--movie out.gif|out.mp4]``.

Importing this module is cheap (no numba): the parser is built by :func:`add_parser`,
the work is done by :func:`run` when the subcommand is chosen.
"""
import math
import sys


#: the renderer's picture defaults (a scene's [render] section and the options override them)
PICTURE_DEFAULTS = {"width": 800, "height": 600, "camera": "perspective", "eye": None, "look_at": None,
                    "up": None, "fov": None, "view_height": None, "footprint": "gaussian", "size": None,
                    "exposure": "auto", "tonemap": "exp", "gain": 1.0, "shutter": 0.0, "motion_blur": False,
                    "color_by": None, "box": True, "heading_field": None, "render_backend": None}
#: picture settings a scene's [render] section may give
SCENE_PICTURE_KEYS = ("width", "height", "camera", "eye", "look_at", "up", "fov", "view_height",
                      "footprint", "exposure", "gain")


def add_render_options(p):
    """Picture options shared by ``render`` and ``run`` (``--render``, ``--render-every``).

    Every default is None here: an option not given takes the scene's ``[render]`` value, else
    :data:`PICTURE_DEFAULTS` (see :func:`picture_settings`)."""
    g = p.add_argument_group("picture")
    g.add_argument("--width", type=int, help="image width in pixels (default 800)")
    g.add_argument("--height", type=int, help="image height in pixels (default 600)")
    g.add_argument("--camera", choices=("perspective", "orthographic"), help="projection (default perspective)")
    g.add_argument("--eye", metavar="X,Y,Z", help="camera position (default: framing the box)")
    g.add_argument("--look-at", metavar="X,Y,Z", help="point at the image centre (default: box centre)")
    g.add_argument("--up", metavar="X,Y,Z", help="up direction (default: against the scene's gravity)")
    g.add_argument("--fov", type=float, help="vertical field of view, degrees (perspective, default 35)")
    g.add_argument("--view-height", type=float, help="world height of the view (orthographic)")
    g.add_argument("--footprint", choices=("gaussian", "disc", "sphere"), help="blob footprint (default gaussian)")
    g.add_argument("--size", type=float, help="particle radius when the file has no 'size' field")
    g.add_argument("--exposure", help="exposure factor or 'auto' (default)")
    g.add_argument("--tonemap", choices=("exp", "reinhard"),
                   help="1 - exp(-k x) (default) or Reinhard k x / (1 + k x)")
    g.add_argument("--gain", type=float, help="intensity factor per particle (default 1)")
    g.add_argument("--shutter", type=float,
                   help="motion blur: streak particles over this time interval (default 0: off)")
    g.add_argument("--motion-blur", action="store_true", default=None,
                   help="streak every particle, not only those of shape 2 (streak)")
    g.add_argument("--color-by", choices=("height", "speed", "id", "pressure", "density"),
                   help="colour particles that have no 'color' field by height, speed, id, or (SPH) pressure "
                        "or density; boundary particles grey")
    g.add_argument("--no-box", action="store_true", default=None, help="do not draw the box edges")
    g.add_argument("--heading-field", help="per-particle direction field for glyphs "
                                           "(default: 'orientation' or 'heading' if present)")
    g.add_argument("--render-backend", choices=("cpu", "cuda"), dest="render_backend",
                   help="backend that renders (default: cpu for `render`, the run's backend for "
                        "`run --render-every`)")


def picture_settings(a, section=None, defaults=None):
    """Resolved picture settings: each from the option ``a.<key>`` if given, else the scene's
    ``[render]`` ``section`` (a validated dict, or None), else the scene's ``defaults`` (the
    model's, :func:`~particlesim.render.files.scene_picture_defaults`), else
    :data:`PICTURE_DEFAULTS`.
    Vectors come back as 3-lists of floats, the exposure as 'auto' or a positive float.
    Raises RenderError naming the option."""
    from .core import RenderError
    section = section or {}
    base = {**PICTURE_DEFAULTS, **(defaults or {})}
    out = {}
    for key, default in base.items():
        v = getattr(a, key, None) if key != "box" else (False if getattr(a, "no_box", None) else None)
        if v is not None and key in ("eye", "look_at", "up"):
            v = _vec(v, key.replace("_", "-"))
        if v is None and key in SCENE_PICTURE_KEYS:
            v = section.get(key)
            if v is not None and key in ("eye", "look_at", "up"):
                v = [float(x) for x in v]
        out[key] = default if v is None else v
    if out["width"] < 1 or out["height"] < 1 or out["width"] * out["height"] > 2 ** 26:
        raise RenderError(f"--width/--height must be positive (at most 64 Mpixel), got "
                          f"{out['width']}x{out['height']}")
    if out["exposure"] != "auto":
        try:
            e = float(out["exposure"])
        except (TypeError, ValueError):
            e = float("nan")
        if not (e > 0 and math.isfinite(e)):
            raise RenderError(f"--exposure must be a positive number or 'auto', got {out['exposure']!r}")
        out["exposure"] = e
    return out


def picture_kwargs(s, camera):
    """:func:`~particlesim.render.files.render_file` keyword arguments of resolved settings."""
    return dict(width=s["width"], height=s["height"], camera=camera, backend=s["render_backend"] or "cpu",
                exposure=s["exposure"], operator=s["tonemap"], size=s["size"], heading_field=s["heading_field"],
                footprint=s["footprint"], shutter=s["shutter"], gain=s["gain"], motion_blur=s["motion_blur"],
                color_by=s["color_by"], box=s["box"])


def settings_camera(s, lo, hi, up_default):
    """The camera of resolved settings ``s`` for the box [lo, hi] (None: the default framing)."""
    from .files import framing_camera
    return framing_camera(lo, hi, s["width"], s["height"], up_default, kind=s["camera"], eye=s["eye"],
                          look_at=s["look_at"], up=s["up"], fov=s["fov"], view_height=s["view_height"])


def stored_render_section(path, text):
    """The validated ``[render]`` section of the scene text a trajectory stores ({} if none)."""
    from ..scene import SCHEMA, SceneError, _validate_entry
    from .core import RenderError
    from .files import _table_of_text
    raw = _table_of_text(text).get("render")
    if not isinstance(raw, dict):
        return {}
    try:
        return _validate_entry(f"{path} (stored scene)", "render", SCHEMA["render"], raw)
    except SceneError as e:
        raise RenderError(str(e)) from None


def add_parser(sub):
    r = sub.add_parser("render", help="render a trajectory frame to PNG or all frames to a movie")
    r.add_argument("file", help="trajectory (H5MD) written by particlesim run")
    r.add_argument("--frame", type=int, default=-1, help="frame index for -o (default -1: the last)")
    r.add_argument("-o", "--out", help="PNG picture of --frame")
    r.add_argument("--movie", help="movie of all frames (.gif; .mp4 needs imageio-ffmpeg)")
    r.add_argument("--fps", type=float, default=10.0, help="movie frames per second (default 10)")
    r.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    add_render_options(r)
    r.set_defaults(func=run)
    return r


def _vec(text, name):
    from .core import RenderError
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise RenderError(f"--{name} must be three numbers X,Y,Z, got {text!r}")
    return v


def options(a, traj_path):
    """kwargs for render_file/render_movie from parsed arguments and the trajectory's stored scene."""
    from .files import FrameSource, _box, scene_picture_defaults

    src = FrameSource(traj_path)
    try:
        s = picture_settings(a, stored_render_section(traj_path, src.traj.scene_text),
                             scene_picture_defaults(src.table))
        lo, hi = _box(src.traj)
        camera = None
        if lo is not None:
            camera = settings_camera(s, lo, hi, src.up)
        elif s["eye"] or s["look_at"] or s["up"] or s["camera"] != "perspective" or s["fov"] or s["view_height"]:
            from .camera import Camera
            from .core import RenderError
            from .files import default_camera
            base = default_camera(src.traj, s["width"], s["height"], kind=s["camera"], up=s["up"] or src.up)
            try:
                camera = Camera(s["camera"], s["eye"] or base.position, s["look_at"] or base.look_at,
                                s["up"] or base.up, fov=s["fov"] or 35.0,
                                view_height=s["view_height"] or base.view_height)
            except ValueError as e:
                raise RenderError(str(e)) from None
    finally:
        src.close()
    return picture_kwargs(s, camera)


def run(a):
    from .core import RenderError
    from .files import IMAGE_EXTENSIONS, MOVIE_EXTENSIONS, check_output, render_file, render_movie

    def fail(msg):
        print(f"particlesim: error: {msg}", file=sys.stderr)
        return 2

    try:
        if not a.out and not a.movie:
            return fail("render: give -o OUT.png and/or --movie OUT.gif|OUT.mp4")
        if a.out and a.movie and a.out == a.movie:
            return fail("render: -o and --movie name the same file")
        # every check before the first byte is written
        if a.out:
            check_output(a.out, IMAGE_EXTENSIONS, a.overwrite)
        if a.movie:
            check_output(a.movie, MOVIE_EXTENSIONS, a.overwrite)
        kw = options(a, a.file)
        if a.out:
            _, exposure = render_file(a.file, a.frame, a.out, overwrite=a.overwrite, **kw)
            print(f"picture    {a.out} (frame {a.frame}, {kw['width']}x{kw['height']}, exposure {exposure:.4g})")
        if a.movie:
            from ..timing import Progress
            n = render_movie(a.file, a.movie, fps=a.fps, overwrite=a.overwrite, progress=Progress(1), **kw)
            print(f"movie      {a.movie} ({n} frames at {a.fps:g} fps)")
    except RenderError as e:
        return fail(str(e))
    return 0


def check_run_render(png, trajectory, overwrite):
    """For ``particlesim run --render PNG``: an error message, or None when PNG can be written."""
    from .core import RenderError
    from .files import IMAGE_EXTENSIONS, check_output
    if not trajectory:
        return "--render needs a trajectory file (--out or the scene's [output] path)"
    try:
        check_output(png, IMAGE_EXTENSIONS, overwrite)
    except RenderError as e:
        return str(e)
    except FileExistsError:
        return f"{png}: output exists (use --overwrite to replace it)"
    return None


def render_after_run(png, trajectory, a=None):
    """Write the picture of the final frame of ``trajectory`` (after a run) and say so; ``a``:
    the run's parsed arguments (picture options), None for the defaults.

    Under MPI only rank 0 draws (the trajectory is one file)."""
    import os
    from .files import render_trajectory_frame
    for var in ("OMPI_COMM_WORLD_RANK", "PMI_RANK", "PMIX_RANK"):
        if os.environ.get(var, "0") not in ("", "0"):
            return
    kw = options(a, trajectory) if a is not None else {}
    render_trajectory_frame(trajectory, png, frame=-1, overwrite=True, **kw)
    print(f"picture    {png} (final frame)")
