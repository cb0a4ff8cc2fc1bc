"""Per-phase wall-clock timing of the step (integrate, hash, sort, reorder, collide), and the
terminal progress bar of long runs."""
import sys
import time
from contextlib import contextmanager

PHASES = ("integrate", "hash", "sort", "reorder", "collide")


class PhaseTimer:
    """Accumulates seconds per phase. When ``enabled`` it synchronises the device around
    each phase so that GPU time is charged to the phase that queued it."""

    def __init__(self, backend, enabled=False):
        self.be = backend
        self.enabled = enabled
        self.seconds = {p: 0.0 for p in PHASES}

    def reset(self):
        self.seconds = {p: 0.0 for p in PHASES}

    @contextmanager
    def phase(self, name):
        if not self.enabled:
            yield
            return
        self.be.synchronize()
        t = time.perf_counter()
        yield
        self.be.synchronize()
        self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t


class Progress:
    """A one-line progress bar on stderr (only when stderr is a terminal)."""

    def __init__(self, total, enabled=None):
        self.total = total
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.t0 = time.perf_counter()

    def __call__(self, done, total):
        if not self.enabled:
            return
        frac = done / max(total, 1)
        bar = "#" * int(30 * frac)
        el = time.perf_counter() - self.t0
        eta = el / frac - el if frac > 0 else 0
        sys.stderr.write(f"\r[{bar:<30}] {done}/{total} steps  {el:.1f} s  eta {eta:.1f} s")
        if done >= total:
            sys.stderr.write("\n")
        sys.stderr.flush()
