"""Per-phase wall-clock timing of the step (integrate, hash, sort, reorder, collide)."""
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
