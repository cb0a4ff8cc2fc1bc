"""The 27-cell neighbour loop, written once for every pair model and both grid builds.

A pair model provides ``pair_init(k, data, mp) -> acc`` and
``pair_term(acc, k, j, rx, ry, rz, r2, data, mp) -> acc``; the grid build provides
``grid_begin``, ``grid_end``, ``grid_item``. Which functions those names mean is bound per
scene (see :class:`particlesim.backend.compiler.KernelSet`), so this loop is compiled only
with the model and grid the scene uses, with no runtime switch.

``data[0]`` is always the position array ``(3, n)`` in the grid's iteration order;
``r = x_j - x_k`` (minimum image on periodic axes), and only pairs with
``r2 < cutoff**2`` reach ``pair_term``.
"""
from ..backend.registry import device, kernel


@device
def axis_range(c, g, periodic):
    """Neighbour cell offsets [lo, hi) along one axis.

    Periodic axes with fewer than 3 cells would visit the same cell twice through the
    wrap; they use offsets {0, 1} (2 cells) or {0} (1 cell) so each cell is seen once.
    """
    if periodic != 0:
        if g >= 3:
            return -1, 2
        if g == 2:
            return 0, 2
        return 0, 1
    lo = -1
    hi = 2
    if c == 0:
        lo = 0
    if c >= g - 1:
        hi = 1
    return lo, hi


@device
def wrap_cell(c, g):
    if c < 0:
        return c + g
    if c >= g:
        return c - g
    return c


@device
def min_image_none(d, length, periodic):
    """No periodic axis in this grid: the displacement as it is (no per-pair branches)."""
    return d


@device
def min_image(d, length, periodic):
    if periodic != 0:
        h = length * real(0.5)  # noqa: F821
        if d > h:
            d -= length
        elif d < -h:
            d += length
    return d


@device
def scan_entries(acc, k, b, e, h, grid, xk, yk, zk, lx, ly, lz, px, py, pz, cut2, data, mp):
    """Offer entries b..e-1 of the cell table (from cell ``h`` on) to ``pair_term``."""
    pos = data[0]
    for s in range(b, e):
        j = grid_item(grid, h, s)  # noqa: F821
        if j != k:
            rx = grid_min_image(pos[0, j] - xk, lx, px)  # noqa: F821
            ry = grid_min_image(pos[1, j] - yk, ly, py)  # noqa: F821
            rz = grid_min_image(pos[2, j] - zk, lz, pz)  # noqa: F821
            r2 = rx * rx + ry * ry + rz * rz
            if r2 < cut2:
                acc = pair_term(acc, k, j, rx, ry, rz, r2, data, mp)  # noqa: F821
    return acc


@device
def neighbour_sum(k, gp, gi, grid, data, mp):
    """Accumulate ``pair_term`` over every neighbour of entry ``k`` within the cutoff.

    Each (dy, dz) row of neighbour cells is split into at most two runs of consecutive x
    cells (two only where a periodic x wraps). Grids whose consecutive cells are one
    contiguous range (``grid_row_merge()``) scan a run as one range - 9 ranges instead of
    27 cells; the others visit the run's cells one by one.
    """
    pos = data[0]
    xk = pos[0, k]
    yk = pos[1, k]
    zk = pos[2, k]
    # grid parameters into locals once: the compiler cannot hoist array reads past the
    # model's writes
    gx = gi[0]
    gy = gi[1]
    gz = gi[2]
    px = gi[3]
    py = gi[4]
    pz = gi[5]
    lx = gp[6]
    ly = gp[7]
    lz = gp[8]
    cut2 = gp[9]
    cx = cell_coord(xk, gp[0], gp[3], gx)  # noqa: F821
    cy = cell_coord(yk, gp[1], gp[4], gy)  # noqa: F821
    cz = cell_coord(zk, gp[2], gp[5], gz)  # noqa: F821
    xlo, xhi = axis_range(cx, gx, px)
    ylo, yhi = axis_range(cy, gy, py)
    zlo, zhi = axis_range(cz, gz, pz)
    # x runs: [a0, a1] and, where the row wraps, [b0, b1]
    a0 = cx + xlo
    a1 = cx + xhi - 1
    b0 = 0
    b1 = -1
    if a0 < 0:
        b0 = a0 + gx
        b1 = gx - 1
        a0 = 0
    elif a1 >= gx:
        b0 = 0
        b1 = a1 - gx
        a1 = gx - 1
    acc = pair_init(k, data, mp)  # noqa: F821
    for dz in range(zlo, zhi):
        nz = wrap_cell(cz + dz, gz)
        for dy in range(ylo, yhi):
            ny = wrap_cell(cy + dy, gy)
            for run in range(2):
                r0 = a0
                r1 = a1
                if run == 1:
                    r0 = b0
                    r1 = b1
                if grid_row_merge():  # noqa: F821
                    if r1 >= r0:
                        h0 = cell_hash(r0, ny, nz, gi)  # noqa: F821
                        h1 = cell_hash(r1, ny, nz, gi)  # noqa: F821
                        acc = scan_entries(acc, k, grid_begin(grid, h0), grid_end(grid, h1), h0,  # noqa: F821
                                           grid, xk, yk, zk, lx, ly, lz, px, py, pz, cut2, data, mp)
                else:
                    for nx in range(r0, r1 + 1):
                        h = cell_hash(nx, ny, nz, gi)  # noqa: F821
                        acc = scan_entries(acc, k, grid_begin(grid, h), grid_end(grid, h), h,  # noqa: F821
                                           grid, xk, yk, zk, lx, ly, lz, px, py, pz, cut2, data, mp)
    return acc


# -- a pair "model" that lists neighbours: used by the tests against brute force ------------

@device
def nblist_init(k, data, mp):
    return 0


@device
def nblist_term(acc, k, j, rx, ry, rz, r2, data, mp):
    lst = data[1]
    if acc < lst.shape[1]:
        lst[k, acc] = j
    return acc + 1


@kernel
def k_neighbour_list(i, gp, gi, grid, data, mp, counts):
    """counts[i] = number of neighbours of entry i; their entries go to data[1][i, :]."""
    counts[i] = neighbour_sum(i, gp, gi, grid, data, mp)
