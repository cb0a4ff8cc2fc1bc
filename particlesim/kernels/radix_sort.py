"""Stable parallel LSD radix sort of (key, value) pairs.

Each pass sorts by one digit of ``bits`` bits. The input is split into ``ntiles`` tiles;
one thread owns one tile, so per-tile histograms and the scatter need no atomics and the
scatter keeps input order within a digit: every pass is stable, hence so is the sort, and
the result equals ``numpy.argsort(keys, kind="stable")``. Histograms are stored digit-major
``hist[t * radix + d]`` is tile-major: each thread's counters are contiguous (no false
sharing between CPU threads); the scan walks it digit-major, which gives every tile its
offsets: all smaller digits of every tile, then this digit in earlier tiles.
"""
from ..backend.registry import kernel


@kernel
def k_radix_hist(i, keys, n, tile, shift, mask, ntiles, hist):
    for d in range(mask + 1):
        hist[i * (mask + 1) + d] = 0
    b = i * tile
    e = min(b + tile, n)
    for k in range(b, e):
        d = (keys[k] >> shift) & mask
        hist[i * (mask + 1) + d] += 1


@kernel
def k_radix_scan_rows(i, hist, ntiles, radix, totals):
    """Exclusive scan of digit i's counts over the tiles; the digit's total goes to totals[i]."""
    s = 0
    for t in range(ntiles):
        c = hist[t * radix + i]
        hist[t * radix + i] = s
        s += c
    totals[i] = s


@kernel
def k_radix_scatter(i, keys, vals, n, tile, shift, mask, ntiles, hist, totals, keys_out, vals_out):
    b = i * tile
    e = min(b + tile, n)
    for k in range(b, e):
        key = keys[k]
        d = (key >> shift) & mask
        slot = totals[d] + hist[i * (mask + 1) + d]
        hist[i * (mask + 1) + d] += 1
        keys_out[slot] = key
        vals_out[slot] = vals[k]
