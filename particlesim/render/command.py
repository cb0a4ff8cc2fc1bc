"""``particlesim render FILE.h5 [--frame K] -o out.png [--movie out.gif|out.mp4]``.

Importing this module is cheap (no numba): the parser is built by :func:`add_parser`,
the work is done by :func:`run` when the subcommand is chosen.
"""
import math
import sys


def add_render_options(p):
    """Picture options shared by ``render`` and ``run --render``."""
    g = p.add_argument_group("picture")
    g.add_argument("--width", type=int, default=800, help="image width in pixels (default 800)")
    g.add_argument("--height", type=int, default=600, help="image height in pixels (default 600)")
    g.add_argument("--camera", choices=("perspective", "orthographic"), default="perspective")
    g.add_argument("--eye", metavar="X,Y,Z", help="camera position (default: framing the box)")
    g.add_argument("--look-at", metavar="X,Y,Z", help="point at the image centre (default: box centre)")
    g.add_argument("--up", metavar="X,Y,Z", help="up direction (default: against the scene's gravity)")
    g.add_argument("--fov", type=float, default=35.0, help="vertical field of view, degrees (perspective)")
    g.add_argument("--view-height", type=float, help="world height of the view (orthographic)")
    g.add_argument("--footprint", choices=("gaussian", "disc", "sphere"), default="gaussian",
                   help="blob footprint (default gaussian)")
    g.add_argument("--size", type=float, help="particle radius when the file has no 'size' field")
    g.add_argument("--exposure", default="auto", help="exposure factor or 'auto' (default)")
    g.add_argument("--tonemap", choices=("exp", "reinhard"), default="exp",
                   help="1 - exp(-k x) (default) or Reinhard k x / (1 + k x)")
    g.add_argument("--gain", type=float, default=1.0, help="intensity factor per particle")
    g.add_argument("--shutter", type=float, default=0.0,
                   help="motion blur: streak particles over this time interval (default 0: off)")
    g.add_argument("--motion-blur", action="store_true",
                   help="streak every particle, not only those of shape 2 (streak)")
    g.add_argument("--color-by", choices=("height", "speed", "id"),
                   help="colour particles that have no 'color' field by height, speed or id")
    g.add_argument("--no-box", action="store_true", help="do not draw the box edges")
    g.add_argument("--heading-field", help="per-particle direction field for glyphs "
                                           "(default: 'orientation' or 'heading' if present)")
    g.add_argument("--render-backend", choices=("cpu", "cuda"), default="cpu", dest="render_backend",
                   help="backend that renders (default cpu)")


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
    """(camera or None, kwargs for render_file/render_movie) from parsed arguments."""
    from .camera import Camera
    from .core import RenderError
    from .files import FrameSource, default_camera

    if a.width < 1 or a.height < 1 or a.width * a.height > 2 ** 26:
        raise RenderError(f"--width/--height must be positive (at most 64 Mpixel), got {a.width}x{a.height}")
    if a.exposure == "auto":
        exposure = "auto"
    else:
        try:
            exposure = float(a.exposure)
        except ValueError:
            exposure = float("nan")
        if not (exposure > 0 and math.isfinite(exposure)):
            raise RenderError(f"--exposure must be a positive number or 'auto', got {a.exposure!r}")
    camera = None
    if a.eye or a.look_at or a.up or a.camera != "perspective" or a.fov != 35.0 or a.view_height:
        src = FrameSource(traj_path)
        try:
            base = default_camera(src.traj, a.width, a.height, kind=a.camera,
                                  up=_vec(a.up, "up") if a.up else src.up)
        finally:
            src.close()
        try:
            camera = Camera(a.camera, _vec(a.eye, "eye") if a.eye else base.position,
                            _vec(a.look_at, "look-at") if a.look_at else base.look_at,
                            _vec(a.up, "up") if a.up else base.up, fov=a.fov,
                            view_height=a.view_height or base.view_height)
        except ValueError as e:
            raise RenderError(str(e)) from None
    kw = dict(width=a.width, height=a.height, camera=camera, backend=a.render_backend, exposure=exposure,
              operator=a.tonemap, size=a.size, heading_field=a.heading_field, footprint=a.footprint,
              shutter=a.shutter, gain=a.gain, motion_blur=a.motion_blur, color_by=a.color_by,
              box=not a.no_box)
    return kw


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
            print(f"picture    {a.out} (frame {a.frame}, {a.width}x{a.height}, exposure {exposure:.4g})")
        if a.movie:
            from ..cli import Progress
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


def render_after_run(png, trajectory):
    """Write the picture of the final frame of ``trajectory`` (after a run) and say so.

    Under MPI only rank 0 draws (the trajectory is one file)."""
    import os
    from .files import render_trajectory_frame
    for var in ("OMPI_COMM_WORLD_RANK", "PMI_RANK", "PMIX_RANK"):
        if os.environ.get(var, "0") not in ("", "0"):
            return
    render_trajectory_frame(trajectory, png, frame=-1, overwrite=True)
    print(f"picture    {png} (final frame)")
