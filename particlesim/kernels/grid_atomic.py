"""The atomic-built uniform grid: per-cell counters and a fixed number of slots per cell.

Each particle takes a slot with ``atomic_add`` (which returns the old count). A particle
that finds its cell full is *not* dropped silently: it raises the overflow mark to the
count it saw, and the host regrows the table (or falls back to the sort build) and builds
again. Slots are then sorted within each cell, so the neighbour order - and so every
floating-point sum over neighbours - does not depend on the order in which threads won
the atomics: results are reproducible and identical to the sort build.

Grid view: ``grid = (counts, slots, max_per_cell)``; neighbour data are the state arrays.
"""
from ..backend.registry import device, kernel


@kernel
def k_clear_counts(i, counts):
    counts[i] = 0


@kernel
def k_atomic_insert(i, pos, gp, gi, counts, slots, max_per_cell, overflow):
    h = particle_cell(pos, i, gp, gi)  # noqa: F821
    s = atomic_add(counts, h, 1)  # noqa: F821
    if s < max_per_cell:
        slots[h * max_per_cell + s] = i
    else:
        atomic_max(overflow, 0, s + 1)  # noqa: F821


@kernel
def k_sort_slots(i, counts, slots, max_per_cell):
    """Insertion sort of cell i's slots (cells hold a handful of particles)."""
    c = min(counts[i], max_per_cell)
    base = i * max_per_cell
    for a in range(1, c):
        v = slots[base + a]
        b = a - 1
        while b >= 0 and slots[base + b] > v:
            slots[base + b + 1] = slots[base + b]
            b -= 1
        slots[base + b + 1] = v


@device
def atomic_begin(grid, h):
    return 0


@device
def atomic_end(grid, h):
    # min(): never read past a cell's slots, even before an overflow was handled
    return min(grid[0][h], grid[2])


@device
def atomic_item(grid, h, s):
    return grid[1][h * grid[2] + s]


@device
def atomic_owner(order, k):
    return k

