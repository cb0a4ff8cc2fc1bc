"""Deterministic exclusive prefix sums of integer counts, on the device: a multi-block scan.

One level of the scan is three launches, no atomics: one thread per tile sums its counts
(``k_tile_sum``), the tile sums are scanned, then one thread per tile writes its elements'
offsets (``k_tile_offsets``). The scan of the tile sums is the same three launches one level
up, until an array of at most :data:`SERIAL_MAX` sums is left, which one thread scans
(``k_scan_exclusive``). The total moves down the levels on the device (``k_copy_int``).

The tiling is a function of ``n`` and the backend alone (:func:`tile_layout`); integer sums
do not depend on the order of additions, so the offsets are the same on every backend and
thread count:

* CPU: at most 256 tiles of at least 64 elements, so one level and a serial top (the cores
  are few; long sequential tiles are what a core streams fastest).
* CUDA: tiles of :data:`CUDA_TILE` elements, so a scan of ``n`` counts runs ``n / 32`` threads
  at the first level, ``n / 1024`` at the second and so on (1M counts: 32,768, 1,024 and 32
  threads, then one thread over 32 sums) instead of one thread over everything.

Births (one slot per child), compaction (kept particles per tile), the radix sort's
digit-major histograms and anything else that places a variable number of items per
particle use it. The level buffers are kept between calls (:class:`PrefixSum`): no
allocation once the largest ``n`` has been seen.
"""
import weakref

import numpy as np

#: the largest array one thread scans alone (the top level of every scan)
SERIAL_MAX = 256
#: elements per thread of a CUDA level (32 int32 counts: one 128-byte line per thread)
CUDA_TILE = 32


def tile_layout(n, backend="cpu"):
    """(tile, nt) of one scan level over ``n`` elements on ``backend`` ('cpu' or 'cuda'):
    CPU at most 256 tiles of at least 64 elements, CUDA tiles of :data:`CUDA_TILE` (the last
    tile may be short); nt = 0 for n = 0."""
    n = int(n)
    tile = CUDA_TILE if backend == "cuda" else max(64, -(-n // 256))
    nt = -(-n // tile) if n > 0 else 0
    return tile, nt


class PrefixSum:
    """Multi-block exclusive scans on one backend, with level buffers kept between calls.

    Parameters
    ----------
    be : Backend
    ks : KernelSet of ``be`` (any precision: the kernels are integer only)
    """

    def __init__(self, be, ks):
        self.be, self.ks = be, ks
        self._levels = []          # int64 device arrays: level k's tile sums (+ 1 for the total)

    def _level(self, k, size):
        """Level ``k``'s buffer of at least ``size`` entries (grown, never shrunk)."""
        while len(self._levels) <= k:
            self._levels.append(None)
        a = self._levels[k]
        if a is None or a.shape[0] < size:
            # room to spare: a slowly growing n must not allocate every step
            a = self.be.empty(max(size, 2 * (a.shape[0] if a is not None else 0), 64), np.int64)
            self._levels[k] = a
        return a

    def reserve(self, n):
        """Allocate every level a scan of ``n`` elements needs (so no later call of at most
        ``n`` allocates)."""
        m = tile_layout(n, self.be.name)[1]
        self._level(0, m + 1)
        k = 0
        while m > SERIAL_MAX:
            m, k = tile_layout(m, self.be.name)[1], k + 1
            self._level(k, m + 1)

    def scan_in_place(self, arr, m, level=1):
        """arr[0:m] <- exclusive prefix sum of arr[0:m]; arr[m] <- the total (``arr`` is a
        backend integer array of at least ``m + 1`` entries). ``level``: the first level buffer
        this scan may use (buffers below it hold the caller's sums)."""
        m = int(m)
        ks = self.ks
        if m <= SERIAL_MAX:
            ks.launch("k_scan_exclusive", 1, arr, m)
            return
        tile, nt = tile_layout(m, self.be.name)
        sums = self._level(level, nt + 1)
        ks.launch("k_tile_sum", nt, arr, m, tile, sums)
        self.scan_in_place(sums, nt, level + 1)
        ks.launch("k_tile_offsets_in_place", nt, arr, m, tile, sums)
        ks.launch("k_copy_int", 1, sums, nt, arr, m)

    def offsets(self, cnt, n, off):
        """off[k] = cnt[0] + ... + cnt[k-1] for k < n, on the device; returns a one-entry
        backend int64 array holding the total ``sum(cnt[:n])`` (valid until the next call).

        ``cnt``: backend integer array of at least ``n`` entries; ``off``: backend int64 array
        of at least ``n`` entries, not ``cnt`` (entries from ``n`` on are not written).
        """
        n = int(n)
        tile, nt = tile_layout(n, self.be.name)
        sums = self._level(0, nt + 1)
        if n <= 0:
            self.ks.launch("k_clear_counts", 1, sums)
            return sums[0:1]
        self.ks.launch("k_tile_sum", nt, cnt, n, tile, sums)
        self.scan_in_place(sums, nt, 1)
        self.ks.launch("k_tile_offsets", nt, cnt, n, tile, sums, off)
        return sums[nt:nt + 1]


_SCANS = weakref.WeakKeyDictionary()


def prefix_sum(be, ks):
    """The process's :class:`PrefixSum` for kernel set ``ks`` (its buffers are shared by every
    caller of that set; calls are sequential)."""
    p = _SCANS.get(ks)
    if p is None:
        p = _SCANS[ks] = PrefixSum(be, ks)
    return p


def exclusive_offsets(be, ks, cnt, n, off):
    """off[k] = cnt[0] + ... + cnt[k-1] for k < n; returns the total sum(cnt[:n]) as a Python int
    (one device-to-host copy: callers that size the next launch by it need it on the host).

    Parameters
    ----------
    be : Backend
    ks : KernelSet of ``be`` (any precision: the kernels are integer only)
    cnt : backend integer array, at least ``n`` entries
    n : int, number of counts
    off : backend int64 array, at least ``n`` entries (entries from ``n`` on are not written)
    """
    if int(n) <= 0:
        return 0
    total = prefix_sum(be, ks).offsets(cnt, n, off)
    return int(be.to_host(total)[0])
