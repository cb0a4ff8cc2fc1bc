"""Thread count chosen at run time from the step times: all threads, or one when that is faster.

On a shared machine a second thread can cost more than it brings. With one busy process on
a 2-core machine, two threads and that process share two cores; every parallel region then
waits for whichever thread is off its core, and a 2-thread run went at 0.95-0.96 of a 1-thread
run's speed (dem, boids, fountain; docs/performance.md, *Threads on a shared machine*). Results do not
depend on the thread count (every kernel's sums run in an order fixed by the data), so a run
may change its thread count between steps and give the same bits.

:class:`ThreadTuner` times each step. Now and then it runs :data:`PROBE` steps on one thread and
compares the median step time with the median of the last :data:`PROBE` steps on all threads;
it keeps the faster count until the next probe. A probe that confirms the choice doubles the
interval to the next one (up to :data:`MAX_INTERVAL` steps), a switch resets it to
:data:`FIRST_INTERVAL`, so a quiet machine pays for 12 steps at about half speed at steps 512,
1,536, 3,584 and so on: under 1 % of a 2,500-step run, and less the longer it runs.

The tuner sets the thread count only inside :meth:`Engine.step` and restores the caller's on the
way out, so code outside the step (another simulation in the same process, output) sees the
count it set. ``PARTICLESIM_ADAPT_THREADS=0`` turns it off; it is off with one thread, on the
CUDA backend, and where the threading layer cannot change its count.
"""
import os
import time

#: steps per probe (and the window of all-thread steps it is compared with); medians, so a
#: list rebuild or a check step inside a window does not decide
PROBE = 12
#: steps before the first probe, and after a probe that switched
FIRST_INTERVAL = 512
#: the longest interval between probes (a probe that confirms the choice doubles it)
MAX_INTERVAL = 8192
#: one thread must be this much faster (median step time ratio) to be chosen, and all threads
#: this much faster to be chosen back: no flapping on noise
MARGIN = 1.03


def enabled(backend_name):
    return backend_name == "cpu" and os.environ.get("PARTICLESIM_ADAPT_THREADS", "1") not in ("0", "", "no", "false")


class ThreadTuner:
    """Chooses between ``full`` threads (numba's count at the first step) and 1, from step times.

    Use: ``with tuner.stepping():`` around a batch of steps, and ``tuner.timed(fn)`` for each
    step. ``history``: ``(step index, chosen threads)`` at each switch; ``probes``: how many
    probes ran; ``threads``: the current choice.
    """

    def __init__(self, clock=time.perf_counter):
        import numba
        self._numba = numba
        self.clock = clock
        self.full = None
        self.threads = None
        self.steps = 0
        self.probes = 0
        self.history = []
        self._interval = FIRST_INTERVAL
        self._next_probe = FIRST_INTERVAL
        self._recent = []        # the last PROBE step times at the current choice
        self._probe = None       # step times of the probe under way (other count), or None

    # -- the batch of steps -----------------------------------------------------------------
    def stepping(self):
        return _Stepping(self)

    def _enter(self):
        prev = self._numba.get_num_threads()
        if self.full is None:
            self.full = prev
            self.threads = prev
        self._apply(self._current())
        return prev

    def _exit(self, prev):
        self._numba.set_num_threads(prev)

    def _current(self):
        """The count the next step runs with (a probe runs the other one)."""
        if self._probe is not None:
            return 1 if self.threads == self.full else self.full
        return self.threads

    def _apply(self, k):
        if self._numba.get_num_threads() != k:
            self._numba.set_num_threads(k)

    # -- one step ---------------------------------------------------------------------------
    def timed(self, fn):
        """Run ``fn()`` (one step) timed, and choose the count of the next step."""
        if self.full is None or self.full <= 1:
            return fn()
        t = self.clock()
        out = fn()
        self.record(self.clock() - t)
        return out

    def record(self, dt):
        """Account one step of ``dt`` seconds at the current count (the clock-free entry: tests)."""
        self.steps += 1
        if self._probe is not None:
            self._probe.append(dt)
            if len(self._probe) >= PROBE:
                self._decide()
        else:
            self._recent.append(dt)
            if len(self._recent) > PROBE:
                del self._recent[0]
            if self.steps >= self._next_probe and len(self._recent) >= PROBE:
                self._probe = []
                self.probes += 1
        self._apply(self._current())

    def _decide(self):
        here, there = _median(self._recent), _median(self._probe)
        other = 1 if self.threads == self.full else self.full
        self._probe = None
        if there * MARGIN < here:
            self.threads = other
            self.history.append((self.steps, other))
            self._recent = []
            self._interval = FIRST_INTERVAL
        else:
            self._interval = min(2 * self._interval, MAX_INTERVAL)
        self._next_probe = self.steps + self._interval


class _Stepping:
    def __init__(self, tuner):
        self.tuner = tuner

    def __enter__(self):
        self.prev = self.tuner._enter()
        return self.tuner

    def __exit__(self, *exc):
        self.tuner._exit(self.prev)
        return False


def _median(v):
    s = sorted(v)
    m = len(s)
    return s[m // 2] if m % 2 else 0.5 * (s[m // 2 - 1] + s[m // 2])
