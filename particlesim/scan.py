"""Deterministic exclusive prefix sums of per-particle integer counts, on the device.

Three launches, no atomics: one thread per tile sums its counts (``k_tile_sum``), one thread
scans the tile sums (``k_scan_exclusive``), then one thread per tile writes its elements'
offsets (``k_tile_offsets``). The tiling is a function of ``n`` alone (:func:`tile_layout`),
so the offsets are the same on every backend and thread count. Births (one slot per child)
and anything else that places a variable number of items per particle use it.
"""
import numpy as np


def tile_layout(n):
    """(tile, nt) for ``n`` elements: at most 256 tiles of at least 64 elements (the last one
    may be short); nt = 0 for n = 0."""
    n = int(n)
    tile = max(64, -(-n // 256))
    nt = -(-n // tile)
    return tile, nt


def exclusive_offsets(be, ks, cnt, n, off):
    """off[k] = cnt[0] + ... + cnt[k-1] for k < n; returns the total sum(cnt[:n]) as a Python int.

    Parameters
    ----------
    be : Backend
    ks : KernelSet of ``be`` (any precision: the kernels are integer only)
    cnt : backend integer array, at least ``n`` entries
    n : int, number of counts
    off : backend int64 array, at least ``n`` entries (entries from ``n`` on are not written)
    """
    n = int(n)
    if n <= 0:
        return 0
    tile, nt = tile_layout(n)
    sums = be.zeros(nt + 1, np.int64)
    ks.launch("k_tile_sum", nt, cnt, n, tile, sums)
    ks.launch("k_scan_exclusive", 1, sums, nt)
    ks.launch("k_tile_offsets", nt, cnt, n, tile, sums, off)
    return int(be.to_host(sums[nt:nt + 1])[0])
