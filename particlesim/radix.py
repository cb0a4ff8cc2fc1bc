"""Host driver for the shared radix-sort kernels (:mod:`particlesim.kernels.radix_sort`)."""
import math

import numba
import numpy as np


class RadixSorter:
    """Sorts ``(key, value)`` int32 pairs by key, stably, with reusable buffers.

    Parameters
    ----------
    backend : Backend
    ks : KernelSet
    capacity : int, the largest ``n`` this sorter will be asked to sort.
    """

    def __init__(self, backend, ks, capacity):
        self.be, self.ks = backend, ks
        # digit width: a CPU tile's histogram of 2^11 counters stays in L1, and fewer passes
        # mean fewer scatters; a GPU has one tile per 256 elements, whose histograms must stay small
        self.max_bits = 11 if backend.name == "cpu" else 8
        self.capacity = 0
        self.reserve(capacity)

    def _tile(self, n):
        if self.be.name == "cpu":
            # a few tiles per thread balances the prange; tiles stay large and sequential
            ntiles = max(1, min(4 * numba.get_num_threads(), n // 256))
            return max(1, -(-n // ntiles))
        return 8 if self.be.simulator else 256

    def reserve(self, capacity):
        capacity = max(int(capacity), 1)
        if capacity <= self.capacity:
            return
        self.capacity = capacity
        self.keys2 = self.be.empty(capacity, np.int32)
        self.vals2 = self.be.empty(capacity, np.int32)
        ntiles = -(-capacity // self._tile(capacity)) + 1
        self.hist = self.be.empty(256 * max(ntiles, 64), np.int32)
        self.totals = self.be.empty((1 << self.max_bits) + 1, np.int32)

    def sort(self, keys, vals, n, nbits):
        """Sort the first ``n`` pairs by the low ``nbits`` bits of ``keys``.

        Returns ``(sorted_keys, sorted_vals)``: either the input arrays or the sorter's
        scratch buffers (passes ping-pong between them).
        """
        n = int(n)
        if n <= 1 or nbits <= 0:
            return keys, vals
        self.reserve(n)
        passes = math.ceil(nbits / self.max_bits)
        bits = math.ceil(nbits / passes)
        mask = (1 << bits) - 1
        tile = self._tile(n)
        ntiles = -(-n // tile)
        if (mask + 1) * ntiles > self.hist.shape[0]:
            self.hist = self.be.empty((mask + 1) * ntiles, np.int32)
        src_k, src_v, dst_k, dst_v = keys, vals, self.keys2, self.vals2
        ks = self.ks
        for p in range(passes):
            shift = p * bits
            ks.launch("k_radix_hist", ntiles, src_k, n, tile, shift, mask, ntiles, self.hist)
            ks.launch("k_radix_scan_rows", mask + 1, self.hist, ntiles, mask + 1, self.totals)
            ks.launch("k_scan_exclusive", 1, self.totals, mask + 1)  # totals[radix] gets the sum
            ks.launch("k_radix_scatter", ntiles, src_k, src_v, n, tile, shift, mask, ntiles,
                      self.hist, self.totals, dst_k, dst_v)
            src_k, src_v, dst_k, dst_v = dst_k, dst_v, src_k, src_v
        return src_k, src_v
