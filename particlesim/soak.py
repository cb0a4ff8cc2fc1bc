"""Soak benchmark: many particles for many steps, checking that memory stays flat.

``python -m particlesim.soak --n 1000000 --steps 1000`` runs the cube scene (float32, sort grid)
and samples the resident set size (RSS) every ``--sample`` steps. It reports the peak RSS, the
RSS growth between the first and the last sample (flat memory: no allocation per step is kept),
and the peak RSS per particle. A benchmark, not a test.
"""
import argparse
import json
import resource
import time


def rss_bytes():
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * resource.getpagesize()


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m particlesim.soak")
    p.add_argument("--n", type=int, default=1_000_000)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--sample", type=int, default=100)
    p.add_argument("--precision", default="float32")
    a = p.parse_args(argv)
    from .bench import dem_scene
    from .simulation import Simulation

    base = rss_bytes()
    sim = Simulation(dem_scene(a.n, precision=a.precision))
    # warm up past the first check so every kernel (checks included) is compiled
    warm = sim.scene["scene"]["check_every"] + 1
    sim.step(warm)
    samples = []
    t0 = time.perf_counter()
    done = warm
    while done < a.steps:
        k = min(a.sample, a.steps - done)
        sim.step(k)
        done += k
        samples.append((done, rss_bytes()))
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    rec = {"n": a.n, "steps": a.steps, "precision": a.precision, "wall_s": wall,
           "particle_steps_per_s": a.n * (a.steps - warm) / wall, "rss_before_bytes": base,
           "peak_rss_bytes": peak, "peak_rss_per_particle_bytes": peak / a.n,
           "rss_growth_first_to_last_bytes": samples[-1][1] - samples[0][1] if samples else 0,
           "state_bytes_per_particle": int(sim.state.nbytes_per_particle()),
           "samples": samples}
    print(json.dumps(rec, indent=1))


if __name__ == "__main__":
    main()
