"""Stable stream compaction: keep the particles whose flag is nonzero, in their order.

Per tile: count the kept ones; an exclusive scan of the counts gives each tile's first
output slot; each tile then writes the source index of every kept particle. The state
moves its attributes with the grid's gather kernels (``k_gather_vec`` / ``k_gather_scalar``),
so deaths, migration and division all reuse one path. Deterministic: no atomics.
"""
from ..backend.registry import kernel


@kernel
def k_tile_count_flags(i, flags, n, tile, counts):
    c = 0
    b = i * tile
    e = min(b + tile, n)
    for k in range(b, e):
        if flags[k] != 0:
            c += 1
    counts[i] = c


@kernel
def k_scan_exclusive(i, arr, m):
    """One thread: arr[0:m] <- exclusive prefix sum; arr[m] <- total (arr has m + 1 entries)."""
    s = 0
    for d in range(m):
        c = arr[d]
        arr[d] = s
        s += c
    arr[m] = s


@kernel
def k_tile_compact_index(i, flags, n, tile, offsets, src_index):
    o = offsets[i]
    b = i * tile
    e = min(b + tile, n)
    for k in range(b, e):
        if flags[k] != 0:
            src_index[o] = k
            o += 1


@kernel
def k_put_vec(i, src, dst, offset):
    """dst[:, offset + i] = src[:, i]: moves a block of particles between arrays of any capacity."""
    dst[0, offset + i] = src[0, i]
    dst[1, offset + i] = src[1, i]
    dst[2, offset + i] = src[2, i]


@kernel
def k_put_scalar(i, src, dst, offset):
    dst[offset + i] = src[i]
