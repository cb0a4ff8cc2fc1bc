"""The ``particlesim`` command line: a thin layer over the Python API.

Exit status: 0 on success, 2 for bad input (a scene file, an argument, an HDF5 file),
1 when a run fails (NaN, instability).
"""
import argparse
import os
import sys
import time
import warnings

from .timing import Progress

EXIT_BAD_INPUT = 2


def _fail(msg):
    print(f"particlesim: error: {msg}", file=sys.stderr)
    return EXIT_BAD_INPUT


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


def cmd_run(a):
    from .checkpoint import CheckpointError
    from .scene import load_scene
    from .simulation import Simulation, SimulationError, make_simulation

    t0 = time.perf_counter()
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
        sim = None
    total = a.steps if a.steps is not None else scene["scene"]["steps"]
    every = a.every or scene["output"]["every"]
    out = a.out or scene["output"]["path"]
    ckpt = a.checkpoint or (f"{out}.ckpt.h5" if out else "particlesim.ckpt.h5")
    if not a.resume and out and os.path.exists(out) and not a.overwrite:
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
    if sim is None and _mpi_size() > 1:
        # under mpirun with several ranks: the slab decomposition (particlesim.mpi, docs/mpi.md)
        from .mpi.driver import MPISimulation
        sim = MPISimulation(scene, backend=a.backend, precision=a.precision, substeps=a.substeps)
    if sim is None:
        sim = make_simulation(scene, backend=a.backend, precision=a.precision, substeps=a.substeps)
    steps = total - sim.step_count
    if steps < 0:
        return _fail(f"--steps {total}: the checkpoint is already at step {sim.step_count}")
    live = None
    if live_plan is not None:
        from .render import RenderError
        from .render.live import LiveRenderer
        try:
            live = LiveRenderer(sim, live_plan)
        except RenderError as e:
            return _fail(str(e))
    writer = None
    if out:
        if a.resume and _mpi_size() > 1:
            from .mpi.checkpoint import open_resume_writer
            writer = open_resume_writer(sim, out)  # rank 0 appends, as below
        elif a.resume:
            from .io import open_trajectory
            # frames after the checkpoint (written before a crash) are dropped, then re-made
            writer = open_trajectory(sim, out, sim.state.n, resume=True)
        else:
            writer = sim.open_writer(out, overwrite=a.overwrite)
    ke0 = sim.kinetic_energy()
    t1 = time.perf_counter()
    progress = Progress(steps, a.progress)
    try:
        done = 0
        chunk = a.checkpoint_every or steps
        while done < steps:
            k = min(chunk, steps - done)
            (live.run if live is not None else sim.run)(k, writer=writer, every=every,
                                                        progress=lambda d, t: progress(done + d, steps))
            done += k
            if a.checkpoint_every:
                sim.save_checkpoint(ckpt)
    except SimulationError as e:
        print(f"particlesim: run failed: {e}", file=sys.stderr)
        if writer is not None:
            print(f"particlesim: {out} holds every frame up to the last good one", file=sys.stderr)
        return 1
    finally:
        if writer is not None:
            writer.close()
    t2 = time.perf_counter()
    ke1 = sim.kinetic_energy()
    print(f"scene      {scene.name} ({scene.source})")
    print(f"backend    {a.backend}, {sim.precision}, {sim.integrator}, "
          f"grid {sim.grid.build_kind if sim.grid is not None else 'none'}")
    print(f"particles  {sim.n}")
    print(f"steps      {steps} x dt {sim.dt:g} = t {sim.time:g}"
          + (f" (from step {total - steps})" if a.resume else "")
          + (f"   (dt/t_c = {sim.dt_over_tc():.3g}, {sim.substeps} substep(s))" if sim.grid is not None else ""))
    print(f"kinetic    {ke0:.6g} -> {ke1:.6g}")
    print(f"wall       {t2 - t1:.2f} s run + {t1 - t0:.2f} s setup/compile; "
          f"{sim.n * max(steps, 1) / max(t2 - t1, 1e-12) / 1e6:.2f} M particle-steps/s")
    if writer is not None:
        print(f"output     {out} ({writer.n_frames} frames every {every} steps)")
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


def cmd_scenes(a):
    from .scene import builtin_scenes, load_scene
    for name in builtin_scenes():
        sc = load_scene(name)
        print(f"{name:<16} {sc['scene']['description']}")
    return 0


def cmd_info(a):
    from .io import summarize
    print(summarize(a.file))
    return 0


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
    if a.model != "dem":
        return _fail(f"bench: unknown case {a.model!r}; available: dem, fountain, boids, vicsek, suite")
    if a.n <= 0 or a.steps <= 0:
        return _fail("bench: --n and --steps must be positive")
    rec = bench_dem(a.n, a.steps, a.grid, a.hash, a.backend, a.precision, a.repeats, skin=a.skin or 0.0)
    print(dumps(rec) if a.json else format_record(rec))
    return 0


def build_parser():
    p = argparse.ArgumentParser(prog="particlesim", description="Particle systems on CPU, CUDA and MPI.")
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run a scene")
    r.add_argument("scene", nargs="?", default=None, help="built-in scene name or FILE.toml (default: cube)")
    r.add_argument("--steps", type=int)
    r.add_argument("--out", help="trajectory file (H5MD); default: the scene's [output] path")
    r.add_argument("--every", type=int, help="write a frame every K steps")
    r.add_argument("--backend", choices=("cpu", "cuda"), default="cpu")
    r.add_argument("--precision", choices=("float32", "float64"))
    r.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a scene key")
    r.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    r.add_argument("--progress", action="store_true", default=None, help="force the progress bar")
    r.add_argument("--substeps", type=_substeps_arg, help="substeps per step, or 'auto' (from dt/t_c)")
    r.add_argument("--checkpoint-every", type=int, metavar="K", help="write a checkpoint every K steps")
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
    i = sub.add_parser("info", help="summarise a trajectory file")
    i.add_argument("file")
    i.set_defaults(func=cmd_info)
    b = sub.add_parser("bench", help="benchmark a model")
    b.add_argument("model", help="dem, fountain (Reeves, --n live particles), or suite "
                                 "(every accuracy/speed case; writes docs/accuracy.md)")
    b.add_argument("--n", type=int, default=65536)
    b.add_argument("--steps", type=int, default=100)
    b.add_argument("--grid", choices=("sort", "atomic"), default="sort")
    b.add_argument("--hash", choices=("linear", "morton"), default="linear")
    b.add_argument("--backend", choices=("cpu", "cuda"), default="cpu")
    b.add_argument("--precision", choices=("float32", "float64"), default="float32")
    b.add_argument("--repeats", type=int, default=3)
    b.add_argument("--skin", type=float, default=None,
                   help="boids and dem: Verlet list skin (default: the scene's; 0: the 27-cell loop every step)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench)
    from .render.command import add_parser as add_render_parser
    add_render_parser(sub)
    return p


def _mpi_size():
    """Ranks of the MPI job this process was launched in (1 outside mpirun; imports nothing)."""
    from .mpi import launched_size
    return launched_size()


def main(argv=None):
    if _mpi_size() > 1:
        # like `python -m mpi4py`: an exception on any rank aborts the whole job with its message;
        # only rank 0 prints the run summary
        from .mpi import abort_on_exception, world
        if world().rank != 0:
            sys.stdout = open(os.devnull, "w")
        return abort_on_exception(_main, argv)
    return _main(argv)


def _main(argv=None):
    from .io import H5MDError
    from .scene import SceneError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (SceneError, H5MDError) as e:
        return _fail(str(e))
    except FileExistsError as e:
        return _fail(f"{e.filename or e}: output exists (use --overwrite to replace it)")
    except RuntimeError as e:
        if "backend 'cuda'" in str(e):
            return _fail(str(e))
        raise


if __name__ == "__main__":
    sys.exit(main())
