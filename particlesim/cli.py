"""The ``particlesim`` command line: a thin layer over the Python API.

Exit status: 0 on success; 2 for bad input (a scene file, an argument, an HDF5 file, an output
path that cannot be written), reported before anything is written; 1 when a run fails (NaN,
instability, a disk that fills up), keeping what was written so far. Either way one line on
stderr (docs/user-guide.md, *Exit codes and what is kept*).
"""
import argparse
import math
import errno
import os
import re
import signal
import sys
import tempfile
import time
import warnings

from .backend.compiler import COMPILE
from .timing import Progress

EXIT_BAD_INPUT = 2
EXIT_RUN_FAILED = 1

#: set on MPI ranks other than 0 by :func:`main`: every rank meets the same bad input, and the
#: user should read about it once
_QUIET = False


def _say(msg):
    if not _QUIET:
        print(msg, file=sys.stderr)
        sys.stderr.flush()


def _rate(x):
    """Millions per second with three significant digits (small runs no longer print 0.00)."""
    return f"{x / 1e6:.3g} M"


def _thread_summary():
    """The CPU backend's threading layer, thread count and wait policy (issue 17: a shared machine
    collapses OpenMP's spinning threads, so a summary says what ran)."""
    from . import thread_summary
    return thread_summary()


def _backend_label(name):
    if name == "cuda" and os.environ.get("NUMBA_ENABLE_CUDASIM", "0") == "1":
        return "cuda (numba's CUDA simulator: correctness only, not speed)"
    return name


def _report_compiling():
    """Say once, while it happens, that kernels are being compiled (a first run of a scene);
    loads from the kernel cache are quick and stay quiet."""
    said = {"done": False}

    def listener(name, seconds):
        if not said["done"] and seconds > 0.5:
            said["done"] = True
            # on stdout, with the summary: stderr carries only the one line of a failure
            if not _QUIET:
                print(f"particlesim: compiling kernels for this scene ({name} took {seconds:.1f} s); "
                      "they are cached, so the next run starts at once", flush=True)
    COMPILE.listener = listener


def _fail(msg):
    _say(f"particlesim: error: {msg}")
    return EXIT_BAD_INPUT


class _Parser(argparse.ArgumentParser):
    """argparse's own error() prints the whole usage (18 lines for ``run``) before the problem;
    one line that names the problem and where the usage is keeps the error readable."""

    def error(self, message):
        _say(f"particlesim: error: {message} (see '{self.prog} --help')")
        self.exit(EXIT_BAD_INPUT)


def _positive_float(v):
    try:
        x = float(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {v!r}") from None
    if not (x > 0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {v}")
    return x


def _int_at_least(lo):
    def check(v):
        try:
            k = int(v)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {v!r}") from None
        if k < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got {k}")
        return k
    check.__name__ = "int"
    return check


def _substeps_arg(v):
    if v == "auto":
        return v
    try:
        k = int(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number or 'auto', got {v!r}") from None
    if k < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {k}")
    return k


# -- output paths, checked before anything runs ---------------------------------------------------

#: kernel and device file systems: a file there is never a trajectory (/dev/shm is ordinary memory)
_SYSTEM_DIRS = ("/proc", "/sys", "/dev")

_CAUSES = {errno.ENOSPC: "no space left on device", errno.EFBIG: "file size limit reached",
           errno.EDQUOT: "disk quota exceeded", errno.EIO: "input/output error",
           errno.EROFS: "read-only file system", errno.EACCES: "permission denied",
           errno.EPERM: "operation not permitted", errno.ENOENT: "no such file or directory"}


def _errno_of(e):
    code = getattr(e, "errno", None)
    if isinstance(code, int) and code > 0:
        return code
    m = re.search(r"errno = (\d+)", str(e))   # h5py folds the OS error into its message
    return int(m.group(1)) if m else None


def _cause(e):
    code = _errno_of(e)
    if code in _CAUSES:
        return _CAUSES[code]
    if code:
        return os.strerror(code).lower()
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


def _is_system_path(path):
    real = os.path.realpath(path)
    if real == "/dev/shm" or real.startswith("/dev/shm/"):
        return False
    return any(real == d or real.startswith(d + "/") for d in _SYSTEM_DIRS)


def _dir_writable(d):
    """Why no file can be created in directory ``d``, or None. A real file is made and removed:
    permission bits say nothing for root, and nothing at all about read-only mounts."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".particlesim-probe-", dir=d)
    except OSError as e:
        return _cause(e)
    os.close(fd)
    os.unlink(probe)
    return None


def _output_problem(path, label, overwrite=True, must_exist=False, directory=False):
    """Why ``path`` (named ``label`` in the message) cannot be written, or None."""
    p = os.fspath(path)
    where = f"{p} ({label})"
    if _is_system_path(p):
        return f"{where}: {os.path.realpath(p)} is a system path, not a place for output"
    if directory:
        if os.path.isdir(p):
            problem = _dir_writable(p)
            return f"{where}: cannot write in this directory: {problem}" if problem else None
        if os.path.lexists(p):
            return f"{where}: exists and is not a directory"
    elif os.path.isdir(p):
        return f"{where}: is a directory; give a file name (e.g. {os.path.join(p, 'run.h5')})"
    if must_exist and not os.path.isfile(p):
        return (f"{where}: no such trajectory; --resume appends to the trajectory of the run that "
                f"wrote the checkpoint (give its --out), or run without --out")
    if not directory and os.path.lexists(p):
        if not os.path.isfile(p):
            return f"{where}: exists and is not a regular file"
        if not overwrite:
            return f"{where}: output exists (use --overwrite to replace it)"
        if not os.access(p, os.W_OK):
            return f"{where}: the existing file is not writable"
    parent = os.path.dirname(os.path.abspath(p))
    if not os.path.isdir(parent):
        return f"{where}: directory {parent} does not exist"
    problem = _dir_writable(parent)
    if problem:
        return f"{where}: cannot write in {parent}: {problem}"
    return None


def _check_outputs(outputs):
    """The first problem among ``outputs`` ((path, label, options) triples), or None; also two
    outputs that are one file (the checkpoint would replace the trajectory)."""
    seen = {}
    for path, label, kw in outputs:
        problem = _output_problem(path, label, **kw)
        if problem:
            return problem
        real = os.path.realpath(path)
        if real in seen:
            return f"{path}: given as {seen[real]} and as {label}; they must be different files"
        seen[real] = label
    return None


def _agreed(err):
    """Under MPI, the first error any rank found, on every rank: a rank that went on alone would
    wait forever in the first collective."""
    if _mpi_size() <= 1:
        return err
    from .mpi import world
    return next((e for e in world().allgather(err) if e), None)


def _rank():
    if _mpi_size() <= 1:
        return 0
    from .mpi import world
    return world().rank


def _label(a, option, scene):
    return option if getattr(a, option.lstrip("-").replace("-", "_"), None) else f"[output] path of {scene.source}"


def cmd_run(a):
    from .checkpoint import CheckpointError, clean_stale_temporaries
    from .io import H5MDError
    from .scene import SceneError, check_precision, load_scene
    from .simulation import Simulation, SimulationError, make_simulation

    t0 = time.perf_counter()
    _report_compiling()
    compile_start = COMPILE.seconds
    if a.resume:
        if a.scene is not None or a.set:
            return _fail("--resume takes the scene from the checkpoint; do not give a scene or --set")
        try:
            if _mpi_size() > 1:  # every rank resumes its part (particlesim.mpi.checkpoint)
                from .mpi.driver import MPISimulation
                sim = MPISimulation.from_checkpoint(a.resume, backend=a.backend)
            else:
                sim = Simulation.from_checkpoint(a.resume, backend=a.backend)
        except CheckpointError as e:
            return _fail(str(e))
        scene = sim.scene
    else:
        scene = load_scene(a.scene or "cube", a.set or ())
        if a.precision is not None and a.precision != scene["scene"]["precision"]:
            try:
                check_precision(scene, a.precision)
            except SceneError as e:
                return _fail(f"{e} (with --precision {a.precision})")
        sim = None
    total = a.steps if a.steps is not None else scene["scene"]["steps"]
    every = a.every or scene["output"]["every"]
    out = a.out or scene["output"]["path"]
    ckpt = a.checkpoint or (f"{out}.ckpt.h5" if out else "particlesim.ckpt.h5")
    if not a.resume and out and os.path.isfile(out) and not a.overwrite:
        return _fail(f"{out}: output exists (use --overwrite to replace it, or --resume a checkpoint)")
    if a.render:
        from .render.command import check_run_render
        err = check_run_render(a.render, out, a.overwrite)
        if err:
            return _fail(err)
    from .render.live import plan as plan_live_frames
    live_plan, err = plan_live_frames(a, scene)  # --render-every K --frames DIR [--movie] (particlesim.render.live)
    if err:
        return _fail(err)
    # every file the run will write, checked now: a missing directory found at the first
    # checkpoint would throw away the whole run before it
    outputs = []
    if out:
        outputs.append((out, _label(a, "--out", scene),
                        {"must_exist": True} if a.resume else {"overwrite": a.overwrite}))
    if a.checkpoint_every:
        outputs.append((ckpt, "--checkpoint", {}))
    if a.render:
        outputs.append((a.render, "--render", {"overwrite": True}))
    if live_plan is not None:
        outputs.append((live_plan.frames, "--frames", {"directory": True}))
        if live_plan.movie:
            outputs.append((live_plan.movie, "--movie", {"overwrite": True}))
    err = _agreed(_check_outputs(outputs))
    if err:
        return _fail(err)
    if sim is None and _mpi_size() > 1:
        # under mpirun with several ranks: the slab decomposition (particlesim.mpi, docs/mpi.md)
        from .mpi.driver import MPISimulation
        sim = MPISimulation(scene, backend=a.backend, precision=a.precision, substeps=a.substeps)
    if sim is None:
        sim = make_simulation(scene, backend=a.backend, precision=a.precision, substeps=a.substeps)
    if a.time is not None:
        # a run length in simulated time: the steps that reach it (dt may come from the scene's
        # target_dt_over_tc, so it is known only now)
        total = int(math.ceil(a.time / sim.dt - 1e-9))
    steps = total - sim.step_count
    if steps < 0:
        what = f"--time {a.time:g} (step {total})" if a.time is not None else f"--steps {total}"
        return _fail(f"{what}: the checkpoint is already at step {sim.step_count}")
    live = None
    if live_plan is not None:
        from .render import RenderError
        from .render.live import LiveRenderer
        try:
            live = LiveRenderer(sim, live_plan)
        except RenderError as e:
            return _fail(str(e))
    if a.checkpoint_every and _rank() == 0:
        clean_stale_temporaries(ckpt)   # left by a run killed while saving
    writer = None
    if out:
        try:
            if a.resume and _mpi_size() > 1:
                from .mpi.checkpoint import open_resume_writer
                writer = open_resume_writer(sim, out)  # rank 0 appends, as below
            elif a.resume:
                from .io import open_trajectory
                # frames after the checkpoint (written before a crash) are dropped, then re-made
                writer = open_trajectory(sim, out, sim.state.n, resume=True)
            else:
                writer = sim.open_writer(out, overwrite=a.overwrite)
        except OSError as e:
            return _fail(f"{out}: cannot open the trajectory: {_cause(e)}")
    obs0 = sim.observables()
    t1 = time.perf_counter()
    compile0 = COMPILE.seconds
    progress = Progress(steps, a.progress)
    writing = out                # the file a write failure is about
    failed = n_frames = None
    try:
        done = 0
        chunk = a.checkpoint_every or steps
        while done < steps:
            k = min(chunk, steps - done)
            writing = out
            (live.run if live is not None else sim.run)(k, writer=writer, every=every,
                                                        progress=lambda d, t: progress(done + d, steps))
            done += k
            if a.checkpoint_every:
                writing = ckpt
                sim.save_checkpoint(ckpt)
        if writer is not None:
            writing = out
            w, writer = writer, None
            n_frames = w.n_frames
            w.close()           # the last flush can fail too: a write failure like the others
    except SimulationError as e:
        failed = f"{e}" + (f"; {out} holds every frame up to the last good one" if writer is not None else "")
    except (OSError, H5MDError, CheckpointError, RuntimeError) as e:
        if isinstance(e, RuntimeError) and _errno_of(e) is None:
            raise                  # not a write failure: a bug, with its traceback
        failed = _write_failure(e, writing, sim, out if writer is not None else None,
                                ckpt if a.checkpoint_every else None)
        if _mpi_size() > 1 and not isinstance(e, CheckpointError):
            # only rank 0 writes frames: the other ranks wait in the next step's collectives
            # and would never hear of it, so the job ends here (what was written stays)
            print(f"particlesim: run failed: {failed}", file=sys.stderr, flush=True)
            from .mpi import world
            world().Abort(EXIT_RUN_FAILED)
    finally:
        if writer is not None:
            try:
                writer.close()
            except (OSError, H5MDError, RuntimeError):
                pass               # the failure being reported already says what is kept
    if failed is not None:
        _say(f"particlesim: run failed: {failed}")
        return EXIT_RUN_FAILED
    t2 = time.perf_counter()
    obs1 = sim.observables()
    compile_run = COMPILE.seconds - compile0      # first calls of kernels inside the run
    run_s = max(t2 - t1 - compile_run, 1e-12)
    print(f"scene      {scene.name} ({scene.source}), model {scene['scene']['model']}")
    print(f"backend    {_backend_label(a.backend)}, {sim.precision}, {sim.integrator or 'model step'}, "
          f"grid {sim.grid.build_kind if sim.grid is not None else 'none'}"
          + (f", {_thread_summary()}" if a.backend == "cpu" else ""))
    tuner = sim.thread_tuner() if hasattr(sim, "thread_tuner") else None
    if tuner is not None and tuner.probes:
        print(f"threads    adaptive: {tuner.probes} probe(s) of 1 thread against {tuner.full}; "
              + (", ".join(f"{k} from step {s}" for s, k in tuner.history) if tuner.history
                 else f"kept {tuner.full}"))
    print(f"particles  {sim.n}")
    neighbours = _neighbour_summary(sim)
    if neighbours:
        print(f"neighbours {neighbours}")
    print(f"steps      {steps} x dt {sim.dt:g} = t {sim.time:g}"
          + (f" (from step {total - steps})" if a.resume else "")
          + (f"   (dt/t_c = {sim.dt_over_tc():.3g}, {sim.substeps} substep(s))" if sim.dt_over_tc() > 0 else ""))
    for name in obs1:
        before = obs0.get(name)
        print(f"{'observed' if name == next(iter(obs1)) else '':<10} {name} "
              + (f"{before:.6g} -> " if before is not None else "") + f"{obs1[name]:.6g}")
    compiled = COMPILE.seconds - compile_start
    print(f"wall       {run_s:.2f} s run + {t1 - t0 - (compile0 - compile_start):.2f} s setup"
          + (f" + {compiled:.2f} s compiling {COMPILE.kernels} kernels (cached for the next run)"
             if compiled > 0.5 else "")
          + f"; {_rate(sim.n * max(steps, 1) / run_s)} particle-steps/s")
    if n_frames is not None:
        print(f"output     {out} ({n_frames} frames every {every} steps)")
    if a.checkpoint_every:
        print(f"checkpoint {ckpt} (step {sim.step_count})")
    if live is not None:
        line = live.finish()
        if line:
            print(line)
    if a.render:
        from .render.command import render_after_run
        render_after_run(a.render, out, a)
    return 0


def _neighbour_summary(sim):
    """The run's neighbour search in words: the Verlet list (its skin, why, builds in passes) or
    the 27-cell pass; None for a model without a grid."""
    if getattr(sim, "grid", None) is None:
        return None
    nl, why = getattr(sim, "nlist", None), getattr(sim, "skin_choice", None)
    if nl is None:
        return "27-cell grid pass at every step" + (f"; skin {why}" if why else "")
    st = nl.stats()
    return (f"Verlet list{' (half: each contact once)' if st['half'] else ''}, skin {why or st['skin']}, "
            f"{st['builds']} builds in {st['passes']} passes")


def _write_failure(e, writing, sim, out, ckpt):
    """One line: the file that could not be written, why, and what the run leaves behind."""
    name = getattr(e, "filename", None)
    if not name:
        m = re.search(r"filename = '([^']*)'", str(e))
        name = m.group(1) if m else writing
    msg = f"{name}: cannot write: {_cause(e)} (at step {sim.step_count})"
    kept = []
    if out and os.path.isfile(out):
        kept.append(f"{out} keeps the frames written before")
    if ckpt and os.path.isfile(ckpt):
        kept.append(f"{ckpt} keeps the last complete checkpoint")
    return msg + ("; " + ", ".join(kept) if kept else "")


def cmd_scenes(a):
    from .scene import builtin_scenes, load_scene
    for name in builtin_scenes():
        sc = load_scene(name)
        print(f"{name:<16} {sc['scene']['description']}")
    return 0


def cmd_info(a):
    from .io import summarize
    print(summarize(a.file))
    if a.rows:
        from .plot import observables_table
        print(observables_table(a.file, rows=a.rows))
    return 0


def cmd_plot(a):
    from .io import Trajectory
    from .plot import PlotError, plot_observables
    out = a.out or os.path.splitext(a.file)[0] + ".png"
    if os.path.exists(out) and not a.overwrite:
        return _fail(f"{out}: output exists (use --overwrite to replace it)")
    parent = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(parent):
        return _fail(f"{out}: no such directory {parent}")
    Trajectory(a.file).close()      # a missing or foreign file: its one-line H5MDError
    try:
        names = plot_observables(a.file, out, a.names)
    except PlotError as e:
        return _fail(str(e))
    print(f"{out}: {len(names)} observables ({', '.join(names)}) against time")
    return 0


def cmd_export(a):
    """``particlesim export FILE.h5 --to OUT.gsd|OUT.xyz|OUT.lammpstrj`` (particlesim/export.py)."""
    from .export import ExportError, export
    try:
        info = export(a.file, a.to, overwrite=a.overwrite)
    except ExportError as e:
        return _fail(str(e))
    except OSError as e:
        return _fail(f"{a.to}: cannot write: {_cause(e)}")
    first, last = info["particles"]
    print(f"{a.to}: {info['frames']} frames ({info['format']}), {first} particles in the first, "
          f"{last} in the last")
    return 0


#: models whose benchmark lives in their package (``python -m particlesim.models.<model>.bench``)
_MODEL_BENCHES = ("nbody", "cellular")


def cmd_bench(a):
    from .bench import bench_dem, dumps, format_record
    if a.model == "suite":   # the work-precision suite of `make bench` (particlesim.benchmarks)
        from .benchmarks import run
        return 1 if run()["failures"] else 0
    if a.model == "fountain":  # Reeves particle system at ~--n live particles (docs/performance_reeves.md)
        from .bench import bench_fountain, format_fountain
        if a.n <= 0 or a.steps <= 0:
            return _fail("bench: --n and --steps must be positive")
        rec = bench_fountain(a.n, a.steps, a.backend, a.precision, a.repeats)
        print(dumps(rec) if a.json else format_fountain(rec))
        return 0
    if a.model in ("boids", "vicsek"):  # Reynolds flock / Vicsek at --n boids (docs/performance_boids.md)
        from .bench import bench_boids, format_boids
        if a.n <= 0 or a.steps <= 0:
            return _fail("bench: --n and --steps must be positive")
        rec = bench_boids(a.n, a.steps, a.grid, a.hash, a.backend, a.precision, a.repeats,
                          rules="reynolds" if a.model == "boids" else "vicsek", skin=a.skin)
        print(dumps(rec) if a.json else format_boids(rec))
        return 0
    if a.model in _MODEL_BENCHES:  # a model package's own benchmark (particlesim/models/<model>/bench.py)
        if a.n <= 0 or a.steps <= 0:
            return _fail("bench: --n and --steps must be positive")
        import importlib
        bench = importlib.import_module(f"particlesim.models.{a.model}.bench")
        argv = ["--n", str(a.n), "--backend", a.backend, "--precision", a.precision] + (["--json"] if a.json else [])
        if a.model == "cellular":
            argv += ["--steps", str(a.steps)]
        else:
            argv += ["--repeat", str(a.repeats)]
        rc = bench.main(argv)
        return rc or 0
    if a.model == "sph":  # 3-D dam break, --n fluid particles (docs/sph.md)
        from .models.sph.bench import bench_sph, format_sph
        if a.n <= 0 or a.steps <= 0:
            return _fail("bench: --n and --steps must be positive")
        rec = bench_sph(a.n, a.steps, a.backend, a.precision, a.repeats)
        print(dumps(rec) if a.json else format_sph(rec))
        return 0
    if a.model == "pbf":  # 3-D PBF dam break, --n fluid particles, --iterations (docs/pbf.md)
        from .models.pbf.bench import bench_pbf, format_pbf
        iterations = 4 if a.iterations is None else a.iterations
        if a.n <= 0 or a.steps <= 0 or iterations <= 0:
            return _fail("bench: --n, --steps and --iterations must be positive")
        rec = bench_pbf(a.n, a.steps, a.backend, a.precision, a.repeats, iterations)
        print(dumps(rec) if a.json else format_pbf(rec))
        return 0
    if a.model == "pbd":  # cloth (--body rope: a rope) of about --n particles (docs/performance.md)
        from .bench import bench_pbd, format_pbd
        iterations = 10 if a.iterations is None else a.iterations
        if a.n <= 0 or a.steps <= 0 or iterations <= 0:
            return _fail("bench: --n, --steps and --iterations must be positive")
        rec = bench_pbd(a.n, a.steps, a.body, a.backend, a.precision, a.repeats, iterations)
        print(dumps(rec) if a.json else format_pbd(rec))
        return 0
    if a.model != "dem":
        return _fail(f"bench: unknown case {a.model!r}; available: dem, fountain, boids, vicsek, sph, pbf, pbd, "
                     f"{', '.join(_MODEL_BENCHES)}, suite")
    if a.n <= 0 or a.steps <= 0:
        return _fail("bench: --n and --steps must be positive")
    rec = bench_dem(a.n, a.steps, a.grid, a.hash, a.backend, a.precision, a.repeats, skin=a.skin)
    print(dumps(rec) if a.json else format_record(rec))
    return 0


def build_parser():
    p = _Parser(prog="particlesim", description="Particle systems on CPU, CUDA and MPI.")
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run a scene")
    r.add_argument("scene", nargs="?", default=None, help="built-in scene name or FILE.toml (default: cube)")
    length = r.add_mutually_exclusive_group()
    length.add_argument("--steps", type=_int_at_least(0), help="steps to run to (default: [scene] steps)")
    length.add_argument("--time", type=_positive_float, metavar="T",
                        help="simulated time to run to (steps = ceil(T / dt)), instead of --steps")
    r.add_argument("--out", help="trajectory file (H5MD); default: the scene's [output] path")
    r.add_argument("--every", type=_int_at_least(1), help="write a frame every K steps")
    r.add_argument("--backend", choices=("cpu", "cuda"), default="cpu")
    r.add_argument("--precision", choices=("float32", "float64"))
    r.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a scene key")
    r.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    r.add_argument("--progress", action="store_true", default=None, help="force the progress bar")
    r.add_argument("--substeps", type=_substeps_arg, help="substeps per step, or 'auto' (from dt/t_c)")
    r.add_argument("--checkpoint-every", type=_int_at_least(1), metavar="K", help="write a checkpoint every K steps")
    r.add_argument("--checkpoint", metavar="FILE", help="checkpoint path (default: OUT.ckpt.h5)")
    r.add_argument("--resume", metavar="CHECKPOINT", help="continue a run from a checkpoint")
    r.add_argument("--render", metavar="PNG", help="also write a picture of the final frame")
    r.add_argument("--render-every", type=int, metavar="K", help="draw a picture every K steps during the run")
    r.add_argument("--frames", metavar="DIR", help="directory of the --render-every pictures (frame_<step>.png)")
    r.add_argument("--movie", metavar="GIF", help="assemble the --render-every pictures into a .gif/.mp4")
    r.add_argument("--fps", type=float, help="--movie frames per second (default 10)")
    from .render.command import add_render_options
    add_render_options(r)
    r.set_defaults(func=cmd_run)
    s = sub.add_parser("scenes", help="list the built-in scenes")
    s.set_defaults(func=cmd_scenes)
    i = sub.add_parser("info", help="summarise a trajectory file (with its observables as a table)")
    i.add_argument("file")
    i.add_argument("--rows", type=_int_at_least(0), default=10, help="rows of the observables table (0: none)")
    i.set_defaults(func=cmd_info)
    pl = sub.add_parser("plot", help="draw a trajectory's observables against time (PNG)")
    pl.add_argument("file")
    pl.add_argument("names", nargs="*", help="observables to draw (default: all)")
    pl.add_argument("--out", help="PNG path (default: FILE with .png)")
    pl.add_argument("--overwrite", action="store_true")
    pl.set_defaults(func=cmd_plot)
    ex = sub.add_parser("export", help="write a trajectory as GSD, XYZ or a LAMMPS dump for other tools")
    ex.add_argument("file", help="H5MD trajectory")
    ex.add_argument("--to", required=True, metavar="OUT",
                    help="OUT.gsd (HOOMD, needs the gsd package), OUT.xyz (extended XYZ) or OUT.lammpstrj")
    ex.add_argument("--overwrite", action="store_true", help="replace an existing OUT")
    ex.set_defaults(func=cmd_export)
    b = sub.add_parser("bench", help="benchmark a model")
    b.add_argument("model", help="dem, fountain (Reeves, --n live particles), or suite "
                                 "(every accuracy/speed case; writes out/bench/accuracy.md: "
                                 "python -m particlesim.benchmarks --update-docs for docs/)")
    b.add_argument("--n", type=int, default=65536)
    b.add_argument("--steps", type=int, default=100)
    b.add_argument("--grid", choices=("sort", "atomic"), default="sort")
    b.add_argument("--hash", choices=("linear", "morton"), default="linear")
    b.add_argument("--backend", choices=("cpu", "cuda"), default="cpu")
    b.add_argument("--precision", choices=("float32", "float64"), default="float32")
    b.add_argument("--repeats", type=int, default=3)
    b.add_argument("--skin", type=float, default=None,
                   help="boids and dem: Verlet list skin (default: the scene's; 0: the 27-cell loop every step)")
    b.add_argument("--iterations", type=int, default=None,
                   help="pbf and pbd: constraint iterations per step (default: pbf 4, pbd 10, the cloth scene's)")
    b.add_argument("--body", choices=("cloth", "rope"), default="cloth", help="pbd: the body (default cloth)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench)
    from .render.command import add_parser as add_render_parser
    add_render_parser(sub)
    from .viewer.command import add_parser as add_view_parser
    add_view_parser(sub)       # particlesim view (particlesim.viewer, docs/viewer.md)
    return p


def _mpi_size():
    """Ranks of the MPI job this process was launched in (1 outside mpirun; imports nothing)."""
    from .mpi import launched_size
    return launched_size()


def main(argv=None):
    global _QUIET
    if _mpi_size() > 1:
        # like `python -m mpi4py`: an exception on any rank aborts the whole job with its message;
        # only rank 0 prints the run summary and the error line (every rank meets the same
        # bad input: P copies of it would only bury it)
        from .mpi import abort_on_exception, world
        stdout, quiet = sys.stdout, _QUIET
        if world().rank != 0:
            sys.stdout = open(os.devnull, "w")
            _QUIET = True
        try:
            return abort_on_exception(_main, argv)
        finally:
            if sys.stdout is not stdout:
                sys.stdout.close()
                sys.stdout = stdout
            _QUIET = quiet
    return _main(argv)


def _main(argv=None):
    from .checkpoint import CheckpointError
    from .io import H5MDError
    from .scene import SceneError

    try:
        # a `ulimit -f` limit would kill the process mid-write (SIGXFSZ, no message); ignored,
        # the write fails with EFBIG and the run ends with one line naming the file
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    except (ValueError, AttributeError, OSError):   # not the main thread, or no such signal
        pass
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:    # --help (0) or a usage error (2, already reported in one line)
        return e.code if isinstance(e.code, int) else EXIT_BAD_INPUT
    try:
        return args.func(args)
    except (SceneError, H5MDError, CheckpointError) as e:
        return _fail(str(e))
    except FileExistsError as e:
        return _fail(f"{e.filename or e}: output exists (use --overwrite to replace it)")
    except RuntimeError as e:
        if "backend 'cuda'" in str(e):
            return _fail(str(e))
        raise


if __name__ == "__main__":
    sys.exit(main())
