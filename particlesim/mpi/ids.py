"""Globally unique particle ids under MPI, without a per-step global round trip.

Two schemes:

:class:`EmissionIds` - ids that do not depend on P. An emitter's births are numbered by a
global emission counter that every rank advances by the same amount each step (the number
of births per step is a deterministic function of the scene, the step and the
counter-based random numbers, so every rank computes it without talking to the others);
birth ``k`` gets id ``base + k`` and draws its random numbers from the counter-based
generator keyed on that id. Every rank can therefore compute every birth of a step and keep
the ones whose position lies in its slab (:func:`owned_births`), or one rank can create them
all and let migration deliver them: the particles born are the same for every P.

:class:`BlockIds` - for births only one rank knows about (a particle dividing where it is):
rank ``r`` of ``P`` hands out ids from blocks ``base + (j P + r) B .. + B - 1``, ``j = 0, 1, ...``,
so ranks never collide and never communicate. These ids depend on P (document it where used).
"""
import numpy as np


class EmissionIds:
    """``take(m)``: the ids of the next ``m`` births of a global emission counter (same on every rank)."""

    def __init__(self, base, start=0):
        self.base = int(base)
        self.count = int(start)

    def take(self, m):
        m = int(m)
        ids = np.arange(self.base + self.count, self.base + self.count + m, dtype=np.int64)
        self.count += m
        return ids

    def state(self):
        return {"base": self.base, "count": self.count}


class BlockIds:
    """Rank-strided id blocks: unique across ranks with no communication."""

    def __init__(self, base, rank, size, block=1 << 16):
        if not (0 <= rank < size):
            raise ValueError(f"rank {rank} outside 0..{size - 1}")
        self.base, self.rank, self.size, self.block = int(base), int(rank), int(size), int(block)
        self._j = 0
        self._left = 0
        self._next = 0

    def take(self, m):
        out = np.empty(int(m), np.int64)
        k = 0
        while k < m:
            if self._left == 0:
                self._next = self.base + (self._j * self.size + self.rank) * self.block
                self._left = self.block
                self._j += 1
            t = min(self._left, m - k)
            out[k:k + t] = np.arange(self._next, self._next + t, dtype=np.int64)
            self._next += t
            self._left -= t
            k += t
        return out


def owned_births(decomp, positions):
    """Mask of the births (positions ``(m, 3)``) that this rank owns under ``decomp``."""
    pos = np.asarray(positions, np.float64).reshape(-1, 3)
    return decomp.owner_of(pos[:, decomp.axis]) == decomp.rank
