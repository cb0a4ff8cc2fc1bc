"""Regenerate the pictures and movies of the n-body, PBD/PBF and cellular pages.

    .venv/bin/python docs/make_media.py                 # every job, two at a time
    .venv/bin/python docs/make_media.py --only galaxies collapse --jobs 1
    .venv/bin/python docs/make_media.py --skip-run      # draw again from the trajectories kept in --work

Each job runs one built-in scene with ``particlesim run SCENE --out WORK/JOB.h5 --every K``
and then draws it with ``particlesim render`` (the same commands the pages quote): a PNG of
one frame and/or a GIF (or MP4) of all its frames, of which some jobs keep only every k-th,
written to ``docs/img/`` (tracked files: review the diff). The trajectories stay in
``--work`` (default ``out/media``, untracked).

Movies are sized for the repository: 480 x 360 pixels or smaller, 12 frames per second, at
most 201 frames (some jobs keep every other frame of the render, ``keep_every``), one exposure
and one colour range per movie (the renderer's rule: the last frame's), which keeps each GIF
under about 2 MB; ``pbf_dam_break`` is an MP4 (see its job). The script prints each
output's size and the wall time of each run and render. Runs use the environment's
``NUMBA_NUM_THREADS`` (the pages' timings: 1 thread on the shared 2-core machine).
"""
import argparse
import concurrent.futures
import os
import subprocess
import sys
import time
from pathlib import Path

DOCS = Path(__file__).resolve().parent
IMG = DOCS / "img"
ROOT = DOCS.parent

#: movie options shared by every job: small frames, 12 fps
MOVIE = ["--width", "480", "--height", "360", "--fps", "12"]

# Point masses: with the renderer's defaults (white blobs of 1/250 of the box's largest edge:
# 0.032 in the 8-unit box, 0.08 in the 20-unit one; the box edges) a Plummer sphere's core is
# a white patch of overlapping blobs and the box of an open scene, which only sets the MPI
# slabs, crosses the view. Smaller blobs (0.02), Reinhard tone mapping (y / (1 + y) saturates
# slowly) and colour by speed (blue slow, red fast: the hot core, the bodies thrown out).
NBODY_LOOK = ["--size", "0.02", "--tonemap", "reinhard", "--color-by", "speed", "--no-box"]

#: name -> job. ``run``: extra ``particlesim run`` arguments; ``picture``: (png name,
#: frame, extra render arguments) or None; ``movie``: (gif/mp4 name, extra render arguments) or
#: None; ``keep_every``: keep every k-th frame of the rendered GIF; ``trail``: (png name,
#: render_file options, Camera arguments), a long exposure (:func:`trail_picture`).
JOBS = {
    # -- n-body (docs/nbody.md) -------------------------------------------------------------------
    "plummer": dict(scene="plummer", run=["--steps", "100", "--every", "50"],
                    picture=("nbody_plummer.png", -1, NBODY_LOOK + ["--eye", "0,-9,4", "--look-at", "0,0,0",
                                                                    "--up", "0,0,1"]),
                    movie=None),
    # two bodies: one frame is two dots, so the picture is a long exposure of the first orbit
    # (the brightest value of each pixel over its 200 frames, see trail_picture)
    "kepler": dict(scene="kepler", run=["--steps", "200", "--every", "1"], picture=None, movie=None,
                   trail=("nbody_kepler.png", dict(width=600, height=450, size=0.02, color_by="id", box=False,
                                                   footprint="sphere"),
                          dict(kind="orthographic", position=(0, 0, 5), look_at=(0, 0, 0), up=(0, 1, 0),
                               view_height=1.5))),
    "collapse": dict(scene="collapse", run=["--set", "nbody.count=2048", "--set", "nbody.accumulate='native'",
                                            "--every", "10"],
                     picture=("nbody_collapse.png", 80, NBODY_LOOK + ["--eye", "0,-6,2.5", "--look-at", "0,0,0",
                                                                     "--up", "0,0,1"]),
                     # 251 frames of a lit, noisy cloud: 400 x 300 and every other frame (126, 10 s at
                     # 12 fps) keep the GIF under 2 MB (all 251 at 400 x 300: 2.98 MB)
                     movie=("nbody_collapse.gif", NBODY_LOOK + ["--eye", "0,-6,2.5", "--look-at", "0,0,0",
                                                               "--up", "0,0,1", "--width", "400", "--height", "300"]),
                     keep_every=2),
    "galaxies": dict(scene="galaxies", run=["--set", "nbody.count=2048", "--set", "nbody.accumulate='native'",
                                            "--every", "30"],
                     picture=("nbody_galaxies.png", 80, NBODY_LOOK + ["--eye", "0,0,14", "--look-at", "0,0,0",
                                                                      "--up", "0,1,0"]),
                     # every other frame (101 of 201) keeps the GIF under 2 MB (all 201: 2.9 MB)
                     movie=("nbody_galaxies.gif", NBODY_LOOK + ["--eye", "0,0,14", "--look-at", "0,0,0",
                                                               "--up", "0,1,0"]),
                     keep_every=2),
    # -- PBD / PBF (docs/pbd.md, docs/pbf.md): rope and pbf_dam_break with the scenes' own
    # [render] cameras ---------------------------------------------------------------------------
    # the camera of docs/img/pbd_cloth.png (closer than the scene's [render] one); the sheet's
    # shaded spheres fill much of the frame: 400 x 300 and every other frame keep the GIF under
    # 2 MB (all 151 frames at 480 x 360: 3.7 MB)
    "cloth": dict(scene="cloth", run=["--every", "10"], picture=None,
                  movie=("pbd_cloth.gif", ["--eye", "1.6,0.5,1.9", "--look-at", "0,-0.3,0", "--up", "0,1,0",
                                           "--footprint", "sphere", "--no-box", "--width", "400", "--height", "300"]),
                  keep_every=2),
    "rope": dict(scene="rope", run=["--every", "5"], picture=None,
                 movie=("pbd_rope.gif", ["--camera", "orthographic", "--view-height", "1.5", "--no-box"])),
    # an MP4: the walls' lattice of boundary particles draws a moire that a GIF cannot compress
    # (the 101 frames as a 480 x 360 GIF: 10.9 MB)
    "pbf_dam_break": dict(scene="pbf_dam_break", run=["--every", "2"], picture=None,
                          movie=("pbf_dam_break.mp4", ["--color-by", "speed"])),
    # -- cellular (docs/cellular.md): lit spheres (the scenes' [render] footprint), coloured by
    # generation (the model writes it as the 'color' field) ---------------------------------------
    # thousands of shaded spheres: 320 x 320 and every 2nd (line) or 3rd (sheet) frame keep each
    # GIF under about 2 MB (cellular_line's 151 frames at 480 x 480: 6.4 MB; the sheet's 76
    # frames at 320 x 320: 2.5 MB)
    "cellular_sheet": dict(scene="cellular_sheet", run=["--every", "20"], picture=None,
                           movie=("cellular_sheet.gif", ["--width", "320", "--height", "320", "--no-box"]),
                           keep_every=3),
    "cellular_line": dict(scene="cellular_line", run=["--every", "20"], picture=None,
                          movie=("cellular_line.gif", ["--width", "320", "--height", "320", "--no-box"]),
                          keep_every=2),
}


def _cli(args, log):
    """Run ``particlesim ARGS``; returns its wall seconds. A failure stops the job with the log's tail."""
    t = time.perf_counter()
    with open(log, "a") as f:
        f.write("$ particlesim " + " ".join(args) + "\n")
        f.flush()
        rc = subprocess.call([sys.executable, "-m", "particlesim", *args], stdout=f, stderr=subprocess.STDOUT,
                             cwd=ROOT)
    if rc:
        tail = Path(log).read_text()[-2000:]
        raise RuntimeError(f"particlesim {' '.join(args[:2])} failed (exit {rc}); {log}:\n{tail}")
    return time.perf_counter() - t


def trail_picture(traj, png, options, camera):
    """A long exposure: every frame of ``traj`` drawn with one camera and one exposure, and each
    pixel's brightest value over the frames kept (an 8-bit maximum, so a body passing a pixel
    leaves it lit). ``options`` go to ``render_file``; ``camera``: Camera keyword arguments."""
    import numpy as np

    from particlesim.io import Trajectory
    from particlesim.render.camera import Camera
    from particlesim.render.core import write_image
    from particlesim.render.files import render_file

    with Trajectory(str(traj)) as t:
        n = t.n_frames
    cam = Camera(**camera)
    # one exposure for every frame (the first frame's automatic one), as a movie has
    first, exposure = render_file(str(traj), 0, camera=cam, **options)
    out = first.copy()
    for k in range(1, n):
        np.maximum(out, render_file(str(traj), k, camera=cam, exposure=exposure, **options)[0], out=out)
    write_image(out, str(png))


def thin_movie(gif, every, fps):
    """Keep every ``every``-th frame of the GIF ``gif`` (from the first), rewritten at ``fps``."""
    import imageio.v2 as iio

    from particlesim.render.files import write_movie

    frames = [f[..., :3] for f in iio.mimread(str(gif))][::every]
    tmp = gif.with_suffix(".thin.gif")
    write_movie(str(tmp), frames, float(fps))
    os.replace(tmp, gif)


def run_job(name, work, skip_run=False):
    """Run job ``name`` and draw its outputs; returns the lines to print."""
    job = JOBS[name]
    traj = work / f"{name}.h5"
    log = work / f"{name}.log"
    lines = []
    if not (skip_run and traj.exists()):
        s = _cli(["run", job["scene"], "--out", str(traj), "--overwrite", *job["run"]], log)
        lines.append(f"{name}: run {s:.1f} s")
    if job["picture"]:
        png, frame, extra = job["picture"]
        s = _cli(["render", str(traj), "--frame", str(frame), "-o", str(IMG / png), "--overwrite", *extra], log)
        lines.append(f"{name}: {png} {os.path.getsize(IMG / png) / 1e3:.0f} kB, {s:.1f} s")
    if job.get("trail"):
        png, options, camera = job["trail"]
        t = time.perf_counter()
        trail_picture(traj, IMG / png, options, camera)
        lines.append(f"{name}: {png} {os.path.getsize(IMG / png) / 1e3:.0f} kB, {time.perf_counter() - t:.1f} s")
    if job["movie"]:
        gif, extra = job["movie"]
        # later options win in argparse, so a job's --width/--height override MOVIE's
        s = _cli(["render", str(traj), "--movie", str(IMG / gif), "--overwrite", *MOVIE, *extra], log)
        if job.get("keep_every", 1) > 1:
            thin_movie(IMG / gif, job["keep_every"], MOVIE[MOVIE.index("--fps") + 1])
        lines.append(f"{name}: {gif} {os.path.getsize(IMG / gif) / 1e6:.2f} MB, {s:.1f} s")
    return lines


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", nargs="+", choices=sorted(JOBS), help="these jobs only (default: all)")
    p.add_argument("--work", default=str(ROOT / "out" / "media"), help="trajectories and logs (default out/media)")
    p.add_argument("--jobs", type=int, default=2, help="jobs at a time (default 2: the machine is shared)")
    p.add_argument("--skip-run", action="store_true", help="reuse trajectories already in --work")
    a = p.parse_args(argv)
    if a.jobs < 1:
        p.error("--jobs must be at least 1")
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    IMG.mkdir(exist_ok=True)
    names = a.only or list(JOBS)
    failed = 0
    with concurrent.futures.ThreadPoolExecutor(a.jobs) as pool:
        futures = {pool.submit(run_job, n, work, a.skip_run): n for n in names}
        for fut in concurrent.futures.as_completed(futures):
            try:
                print("\n".join(fut.result()), flush=True)
            except RuntimeError as e:
                failed += 1
                print(f"{futures[fut]}: {e}", file=sys.stderr, flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
