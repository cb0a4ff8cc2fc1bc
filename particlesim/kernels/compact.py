"""Stable stream compaction: keep the particles whose flag is nonzero, in their order.

Per tile: count the kept ones; an exclusive scan of the counts gives each tile's first
output slot; each tile then writes the source index of every kept particle. The state
moves its attributes with the gather kernels (``k_gather_vec`` for 3-row vectors,
:func:`k_gather_rows` for any other row count, ``k_gather_scalar``), so deaths, migration and
division all reuse one path (:meth:`particlesim.state.ParticleState.permute`). Deterministic:
no atomics.

:func:`k_tile_sum` / :func:`k_tile_offsets` (with ``k_scan_exclusive`` at the top level) are the
levels of the multi-block scan over integer counts (births per parent, particles per message,
radix histograms): see :mod:`particlesim.scan`.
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
def k_tile_count_flags_live(i, flags, count, tile, counts):
    """``k_tile_count_flags`` over the live count on the device (``count[0]``): the launch is
    sized by a bound the host knows, so it needs no copy of the count."""
    k_tile_count_flags(i, flags, count[0], tile, counts)  # noqa: F821


@kernel
def k_tile_compact_index_live(i, flags, count, tile, offsets, src_index):
    """``k_tile_compact_index`` over the live count on the device (``count[0]``)."""
    k_tile_compact_index(i, flags, count[0], tile, offsets, src_index)  # noqa: F821


@kernel
def k_index_tail(i, offsets, nt, src_index):
    """src_index[i] = 0 past the kept count (``offsets[nt]``): a gather launched over a bound
    then reads a valid slot everywhere (what lands past the count is dead)."""
    if i >= offsets[nt]:
        src_index[i] = 0


@kernel
def k_set_count(i, count, v):
    """count[0] = v: the host's live count to the device without a copy."""
    count[0] = v


@kernel
def k_add_count(i, count, v):
    """count[0] += v (births written at the device count)."""
    count[0] += v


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


@kernel
def k_put_scalar_at_count(i, src, dst, count, offset):
    """dst[count[0] + offset + i] = src[i]: ``k_put_scalar`` at the live count on the device."""
    k_put_scalar(i, src, dst, count[0] + offset)  # noqa: F821


@kernel
def k_put_rows(i, src, dst, offset):
    """dst[:, offset + i] = src[:, i] for a ``(k, capacity)`` attribute of any row count k
    (``k_put_vec`` is the unrolled k = 3 case)."""
    for c in range(src.shape[0]):
        dst[c, offset + i] = src[c, i]


@kernel
def k_gather_rows(i, order, src, dst):
    """dst[:, i] = src[:, order[i]] for a ``(k, capacity)`` attribute of any row count k
    (``k_gather_vec`` is the unrolled k = 3 case)."""
    j = order[i]
    for c in range(src.shape[0]):
        dst[c, i] = src[c, j]


@kernel
def k_tile_sum(i, cnt, n, tile, sums):
    """sums[i] = sum of the integer counts cnt[k] over tile i of [0, n) (tile = ``tile`` elements)."""
    s = 0
    b = i * tile
    e = min(b + tile, n)
    for k in range(b, e):
        s += cnt[k]
    sums[i] = s


@kernel
def k_tile_offsets(i, cnt, n, tile, sums, off):
    """off[k] = exclusive prefix sum of cnt at k, for k in tile i of [0, n); ``sums`` holds the
    exclusively scanned tile sums (``k_tile_sum``, then a scan of the sums); ``off`` is not
    ``cnt`` (see ``k_tile_offsets_in_place``)."""
    s = sums[i]
    b = i * tile
    e = min(b + tile, n)
    for k in range(b, e):
        off[k] = s
        s += cnt[k]


@kernel
def k_tile_offsets_in_place(i, arr, n, tile, sums):
    """arr[k] <- exclusive prefix sum of arr at k, for k in tile i of [0, n) (``k_tile_offsets``
    with ``off`` = ``cnt``: its own kernel, because the CPU compiler may assume two array
    arguments do not alias and move a load past the store)."""
    s = sums[i]
    b = i * tile
    e = min(b + tile, n)
    for k in range(b, e):
        c = arr[k]
        arr[k] = s
        s += c


@kernel
def k_copy_int(i, src, s0, dst, d0):
    """dst[d0 + i] = src[s0 + i]: moves a scan's total from one level's buffer to the next
    without a round trip through the host."""
    dst[d0 + i] = src[s0 + i]
