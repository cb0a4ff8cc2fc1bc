"""Host driver for the shared radix-sort kernels (:mod:`particlesim.kernels.radix_sort`)."""
import math

import numba
import numpy as np

from .scan import PrefixSum

#: CUDA: keys per thread (tile) and bits per pass; 2^5 counters per 32-key tile make a
#: histogram as long as the keys, and 1M keys run 32,768 threads per launch
CUDA_TILE = 32
CUDA_BITS = 5


class RadixSorter:
    """Sorts ``(key, value)`` int32 pairs by key, stably, with reusable buffers.

    Parameters
    ----------
    backend : Backend
    ks : KernelSet
    capacity : int, the largest ``n`` this sorter will be asked to sort.

    The CPU sorts in a few large tiles per core with 11-bit digits (a tile's 2^11 counters stay
    in L1, and fewer passes mean fewer scatters); CUDA in 32-key tiles with 5-bit digits and a
    digit-major histogram scanned by the multi-block scan (:mod:`particlesim.scan`), so every
    launch has ``n / 32`` threads and nothing runs on one thread but the top of the scan.
    """

    def __init__(self, backend, ks, capacity):
        self.be, self.ks = backend, ks
        self.cpu = backend.name == "cpu"
        self.max_bits = 11 if self.cpu else CUDA_BITS
        self.scan = None if self.cpu else PrefixSum(backend, ks)
        self.capacity = 0
        self.reserve(capacity)

    def _tile(self, n):
        if self.cpu:
            # a few tiles per thread balances the prange; tiles stay large and sequential
            ntiles = max(1, min(4 * numba.get_num_threads(), n // 256))
            return max(1, -(-n // ntiles))
        return CUDA_TILE

    def reserve(self, capacity):
        capacity = max(int(capacity), 1)
        if capacity <= self.capacity:
            return
        self.capacity = capacity
        self.keys2 = self.be.empty(capacity, np.int32)
        self.vals2 = self.be.empty(capacity, np.int32)
        ntiles = -(-capacity // self._tile(capacity)) + 1
        radix = 1 << self.max_bits
        if self.cpu:
            self.hist = self.be.empty(256 * max(ntiles, 64), np.int32)
            self.totals = self.be.empty(radix + 1, np.int32)
        else:
            # one more entry for the scan's total
            self.hist = self.be.empty(radix * ntiles + 1, np.int32)
            self.totals = self.be.zeros(radix + 1, np.int32)    # digit-major offsets need no totals
            self.scan.reserve(radix * ntiles)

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
        radix = mask + 1
        tile = self._tile(n)
        ntiles = -(-n // tile)
        if radix * ntiles + 1 > self.hist.shape[0]:
            self.hist = self.be.empty(radix * ntiles + 1, np.int32)
        # tile-major on the CPU, digit-major on CUDA (kernels/radix_sort.py)
        if self.cpu:
            hist_k, scatter_k = "k_radix_hist", "k_radix_scatter"
        else:
            hist_k, scatter_k = "k_radix_hist_dm", "k_radix_scatter_dm"
        src_k, src_v, dst_k, dst_v = keys, vals, self.keys2, self.vals2
        ks = self.ks
        for p in range(passes):
            shift = p * bits
            ks.launch(hist_k, ntiles, src_k, n, tile, shift, mask, ntiles, self.hist)
            if self.cpu:
                ks.launch("k_radix_scan_rows", radix, self.hist, ntiles, radix, self.totals)
                ks.launch("k_scan_exclusive", 1, self.totals, radix)  # totals[radix] gets the sum
            else:
                self.scan.scan_in_place(self.hist, radix * ntiles)
            ks.launch(scatter_k, ntiles, src_k, src_v, n, tile, shift, mask, ntiles,
                      self.hist, self.totals, dst_k, dst_v)
            src_k, src_v, dst_k, dst_v = dst_k, dst_v, src_k, src_v
        return src_k, src_v
