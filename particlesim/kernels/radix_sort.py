"""Stable parallel LSD radix sort of (key, value) pairs.

Each pass sorts by one digit of ``bits`` bits. The input is split into ``ntiles`` tiles of
consecutive keys; one thread owns one tile, so per-tile histograms and the scatter need no
atomics and the scatter keeps input order within a digit: every pass is stable, hence so is
the sort, and the result equals ``numpy.argsort(keys, kind="stable")``.

The counter of digit ``d`` of tile ``t`` is ``hist[h0 + d * hs]``; two layouts share the tile
bodies (:func:`radix_tile_count`, :func:`radix_tile_scatter`), and the host picks one
(:class:`particlesim.radix.RadixSorter`):

* tile-major (``h0 = t * radix, hs = 1``: ``k_radix_hist`` / ``k_radix_scatter``, the CPU): each
  thread's counters are contiguous (no false sharing between cores); ``k_radix_scan_rows`` scans
  each digit's row over the few tiles and ``totals`` holds each digit's first slot.
* digit-major (``h0 = t, hs = ntiles``: ``k_radix_hist_dm`` / ``k_radix_scatter_dm``, CUDA):
  neighbouring threads' counters of one digit are neighbours (coalesced), and one exclusive scan
  of the whole histogram in this order (the multi-block scan of :mod:`particlesim.scan`) gives
  every tile its offsets directly: all smaller digits of every tile, then this digit in earlier
  tiles; ``totals`` is zero.

The tile-major kernels pass the literal stride 1, so once the helpers are inlined the CPU's
loops are the same machine code as a body written for that layout alone.
"""
from ..backend.registry import device, kernel


@device
def radix_tile_count(keys, b, e, shift, mask, hist, h0, hs):
    """hist[h0 + d * hs] = #{k in [b, e) : digit(keys[k]) = d} for every digit d."""
    for d in range(mask + 1):
        hist[h0 + d * hs] = 0
    for k in range(b, e):
        d = (keys[k] >> shift) & mask
        hist[h0 + d * hs] += 1


@device
def radix_tile_scatter(keys, vals, b, e, shift, mask, hist, h0, hs, totals, keys_out, vals_out):
    """Keys [b, e), in order, to slot totals[d] + hist[h0 + d * hs] (then the next one)."""
    for k in range(b, e):
        key = keys[k]
        d = (key >> shift) & mask
        h = h0 + d * hs
        slot = totals[d] + hist[h]
        hist[h] += 1
        keys_out[slot] = key
        vals_out[slot] = vals[k]


@kernel
def k_radix_hist(i, keys, n, tile, shift, mask, ntiles, hist):
    """Tile i's digit counts, tile-major."""
    b = i * tile
    radix_tile_count(keys, b, min(b + tile, n), shift, mask, hist, i * (mask + 1), 1)  # noqa: F821


@kernel
def k_radix_hist_dm(i, keys, n, tile, shift, mask, ntiles, hist):
    """Tile i's digit counts, digit-major."""
    b = i * tile
    radix_tile_count(keys, b, min(b + tile, n), shift, mask, hist, i, ntiles)  # noqa: F821


@kernel
def k_radix_scan_rows(i, hist, ntiles, radix, totals):
    """Exclusive scan of digit i's counts over the tiles of a tile-major histogram; the digit's
    total goes to totals[i]."""
    s = 0
    for t in range(ntiles):
        c = hist[t * radix + i]
        hist[t * radix + i] = s
        s += c
    totals[i] = s


@kernel
def k_radix_scatter(i, keys, vals, n, tile, shift, mask, ntiles, hist, totals, keys_out, vals_out):
    """Tile i's keys to their slots, tile-major offsets plus each digit's total."""
    b = i * tile
    radix_tile_scatter(keys, vals, b, min(b + tile, n), shift, mask, hist, i * (mask + 1), 1,  # noqa: F821
                       totals, keys_out, vals_out)


@kernel
def k_radix_scatter_dm(i, keys, vals, n, tile, shift, mask, ntiles, hist, totals, keys_out, vals_out):
    """Tile i's keys to their slots, digit-major offsets (``totals`` is zero)."""
    b = i * tile
    radix_tile_scatter(keys, vals, b, min(b + tile, n), shift, mask, hist, i, ntiles,  # noqa: F821
                       totals, keys_out, vals_out)
