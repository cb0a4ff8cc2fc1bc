"""The sort-built uniform grid: cell start/end from sorted hashes, data reordered into cell order.

``cell_start`` has ``n_hash + 1`` entries: ``cell_start[h]`` is the first sorted entry whose
hash is ``>= h``, so cell ``h`` holds entries ``cell_start[h] .. cell_start[h+1]-1`` (its end is
the next cell's start) and empty cells are empty ranges. With the linear hash, cells that
are neighbours along x are consecutive, so a row of 3 cells is one range.

Grid view for the neighbour loop: ``grid = (cell_start,)``; the neighbour data
arrays are the *sorted* copies, so entry ``s`` of a cell is particle ``s`` of the sorted
order and ``order[s]`` (the sorted values) is its index in the state arrays.
"""
from ..backend.registry import device, kernel


@kernel
def k_cell_starts(i, keys, n, n_hash, cell_start):
    """Launched for i in [0, n]: where sorted hash i differs from hash i-1, cells
    keys[i-1]+1 .. keys[i] start at i (every table entry is written exactly once)."""
    lo = 0
    if i > 0:
        lo = keys[i - 1] + 1
    hi = n_hash
    if i < n:
        hi = keys[i]
    for h in range(lo, hi + 1):
        cell_start[h] = i


@kernel
def k_gather_vec(i, order, src, dst):
    j = order[i]
    dst[0, i] = src[0, j]
    dst[1, i] = src[1, j]
    dst[2, i] = src[2, j]


@kernel
def k_gather_vec2(i, order, a, b, da, db):
    """``k_gather_vec`` of two 3-vector arrays in one launch (positions and velocities: one
    parallel region a step instead of two)."""
    j = order[i]
    da[0, i] = a[0, j]
    da[1, i] = a[1, j]
    da[2, i] = a[2, j]
    db[0, i] = b[0, j]
    db[1, i] = b[1, j]
    db[2, i] = b[2, j]


@kernel
def k_gather_scalar(i, order, src, dst):
    dst[i] = src[order[i]]


@device
def sort_begin(grid, h):
    return grid[0][h]


@device
def sort_end(grid, h):
    return grid[0][h + 1]


@device
def sort_item(grid, h, s):
    return s


@device
def sort_owner(order, k):
    return order[k]


@device
def row_merge():
    """Neighbouring cells along x are one contiguous range (sort build, linear hash)."""
    return True


@device
def no_row_merge():
    return False
