"""Renderer benchmark: splats per second into a full-HD image.

``python -m particlesim.render.bench [--n 4000000] [--footprint point|blob|streak]
[--order random|cell]`` draws ``n`` particles spread uniformly through a cube that fills
the view of a perspective camera into a 1920x1080 float32 image (24.9 MB, larger than
the caches). ``order`` is the order of the particles in memory: ``random`` sends
consecutive splats to random pixels (every atomic add a cache miss, the worst case);
``cell`` sorts them by a 128^3 uniform grid's linear cell index, the order the grid's
counting sort leaves a particle state in (consecutive splats land near each other).
``accumulate`` is 'private' (per-thread image copies, plain adds, then a sum; the CPU
default for many particles) or 'atomic' (atomic adds into one image; the GPU path).
Compilation and the host-to-device copy are excluded (a warm-up launch compiles first);
the image is cleared before each timed launch, outside the timing. Reported: best and
median wall seconds of ``repeats`` launches, splats per second (wall), the process CPU
seconds of the best launch and ``splats_per_cpu_s`` = n / CPU seconds (on a shared
machine the CPU time shows what the kernel costs when other jobs steal the cores: with
``t`` dedicated cores the wall rate would be about ``t`` times it), and how much of the
total intensity landed in the image.
"""
import argparse
import json
import os
import platform
import statistics
import time

import numba
import numpy as np

from .camera import Camera
from .core import SHAPES, Renderer

#: case -> (shape, particle radius in length units (the cube is 2 wide), shutter)
CASES = {
    "point": ("point", 0.0, 0.0),       # one pixel per particle: 3 atomic adds
    "blob": ("blob", 0.004, 0.0),       # Gaussian, radius ~1.3 px (3x3 to 5x5 pixels)
    "streak": ("streak", 0.0, 0.02),    # motion-blurred point, ~10 px long
}


ORDERS = ("random", "cell")


def bench_render(n=4_000_000, footprint="point", width=1920, height=1080, backend="cpu",
                 precision="float32", repeats=5, seed=1, order="random", accumulate="auto"):
    """Run one case; returns a dict record (see the module docstring)."""
    shape, size, shutter = CASES[footprint]
    if order not in ORDERS:
        raise ValueError(f"order must be one of {ORDERS}, got {order!r}")
    rng = np.random.default_rng(seed)
    rd = np.dtype(precision)
    pos = rng.uniform(-1.0, 1.0, (3, n))
    if order == "cell":
        c = np.minimum(((pos + 1.0) * 64).astype(np.int64), 127)
        pos = pos[:, np.argsort((c[2] * 128 + c[1]) * 128 + c[0], kind="stable")]
    pos = np.ascontiguousarray(pos, dtype=rd)
    vel = rng.normal(0.0, 1.0, (3, n)).astype(rd)
    col = rng.uniform(0.0, 1.0, (3, n)).astype(rd)
    cam = Camera.fit((-1, -1, -1), (1, 1, 1), aspect=width / height, margin=0.9)
    r = Renderer(width, height, backend, precision)
    be = r.be
    d_pos, d_vel, d_col = be.asarray(pos), be.asarray(vel), be.asarray(col)
    d_size = be.asarray(np.array([size], rd))
    d_shape = be.asarray(np.array([SHAPES[shape]], np.int64))
    kw = dict(vel=d_vel, color=d_col, size=d_size, shape=d_shape, footprint="gaussian", shutter=shutter,
              accumulate=accumulate)
    t0 = time.perf_counter()
    r.splat(d_pos, n, cam, **kw)  # compiles (and warms the caches)
    be.synchronize()
    accumulate = r.accumulation(n, accumulate)
    compile_s = time.perf_counter() - t0
    walls, cpus = [], []
    for _ in range(repeats):
        r.clear()
        be.synchronize()
        c0 = os.times()
        t = time.perf_counter()
        r.splat(d_pos, n, cam, **kw)
        be.synchronize()
        walls.append(time.perf_counter() - t)
        c1 = os.times()
        cpus.append((c1.user - c0.user) + (c1.system - c0.system))
    img = r.image()
    best = min(walls)
    cpu = cpus[walls.index(best)]
    return {
        "case": "render", "footprint": footprint, "order": order, "accumulate": accumulate, "n": n, "width": width, "height": height,
        "backend": backend, "precision": precision, "wall_s_min": best,
        "wall_s_median": statistics.median(walls), "splats_per_s": n / best,
        "cpu_s": cpu, "splats_per_cpu_s": n / cpu if cpu > 0 else float("nan"),
        "load_average": os.getloadavg()[0],
        "fraction_in_image": float(img.astype(np.float64).sum() / col.astype(np.float64).sum()),
        "compile_s": compile_s, "threads": numba.get_num_threads(), "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "simulator": bool(getattr(be.target, "simulator", False)),
    }


def format_record(r):
    return (f"render {r['footprint']:<6} order={r['order']:<6} {r['accumulate']:<7} n={r['n']} {r['width']}x{r['height']} "
            f"{r['backend']} {r['precision']}: {r['wall_s_min'] * 1e3:.1f} ms "
            f"(median {r['wall_s_median'] * 1e3:.1f}), {r['splats_per_s'] / 1e6:.1f} M splats/s wall, "
            f"{r['splats_per_cpu_s'] / 1e6:.1f} M per CPU-s; {100 * r['fraction_in_image']:.1f}% of the "
            f"light in the image (threads {r['threads']}, load {r['load_average']:.1f})")


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m particlesim.render.bench")
    p.add_argument("--n", type=int, default=4_000_000)
    p.add_argument("--footprint", choices=tuple(CASES) + ("all",), default="all")
    p.add_argument("--width", type=int, default=1920)
    p.add_argument("--height", type=int, default=1080)
    p.add_argument("--backend", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--precision", choices=("float32", "float64"), default="float32")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--order", choices=ORDERS + ("all",), default="all")
    p.add_argument("--accumulate", choices=("auto", "atomic", "private", "both"), default="both")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    cases = list(CASES) if a.footprint == "all" else [a.footprint]
    orders = list(ORDERS) if a.order == "all" else [a.order]
    accs = ["private", "atomic"] if a.accumulate == "both" else [a.accumulate]
    if a.backend == "cuda" and a.accumulate == "both":
        accs = ["atomic"]
    for c in cases:
        for o in orders:
            for acc in accs:
                rec = bench_render(a.n, c, a.width, a.height, a.backend, a.precision, a.repeats, order=o,
                                   accumulate=acc)
                print(json.dumps(rec) if a.json else format_record(rec), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
