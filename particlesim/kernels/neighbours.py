"""The 27-cell neighbour loop, written once for every pair model and both grid builds.

A pair model provides ``pair_init(k, data, mp) -> acc`` and
``pair_term(acc, k, j, rx, ry, rz, r2, data, mp) -> acc``; the grid build provides
``grid_begin``, ``grid_end``, ``grid_item``. Which functions those names mean is bound per
scene (see :class:`particlesim.backend.compiler.KernelSet`), so this loop is compiled only
with the model and grid the scene uses, with no runtime switch.

``data[0]`` is always the position array ``(3, n)`` in the grid's iteration order;
``r = x_j - x_k`` (minimum image on periodic axes), and only pairs with
``r2 < cutoff**2`` reach ``pair_term``. ``grid_scan`` (the loop over one run of a cell
table) is bound too: :func:`scan_entries` offers the pairs to ``pair_term``, and
:func:`scan_store` writes them to a Verlet list without a branch per candidate.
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
def x_runs(xk, cx, gp, gi):
    """The x cells of entry ``k``'s neighbour rows: the run ``[a0, a1]`` and, where a periodic
    x wraps, ``[b0, b1]`` (empty: ``b1 < b0``). With thin x cells (``gi[6] = m > 1`` cells per
    cutoff) a run covers only the cells within a cutoff of the particle's x ``xk``."""
    gx = gi[0]
    px = gi[3]
    if gi[6] == 1:
        xlo, xhi = axis_range(cx, gx, px)
        a0 = cx + xlo
        a1 = cx + xhi - 1
    else:
        # thin x cells: the cells that [x - cutoff, x + cutoff] touches (widened by a hundredth
        # of a cell, so rounding at a cell face cannot drop a pair)
        f = (xk - gp[0]) * gp[3]
        lim = real(3 * gx)  # noqa: F821  (far outside or NaN: bounded before it becomes an int)
        if not (f > -lim):
            f = -lim
        if f > lim:
            f = lim
        w = gp[10] * gp[3] + real(0.01)  # noqa: F821
        a0 = int(math.floor(f - w))  # noqa: F821
        a1 = int(math.floor(f + w))  # noqa: F821
        if px != 0 and a1 - a0 + 1 >= gx:
            # a periodic run as long as the row: the row, once
            a0 = 0
            a1 = gx - 1
        elif px == 0 or a0 < -gx or a1 >= 2 * gx:
            # a wall (particles outside sit in the edge cells), or a particle more than a box
            # length outside a periodic box: the cells in the box
            a0 = min(max(a0, 0), gx - 1)
            a1 = min(max(a1, 0), gx - 1)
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
    return a0, a1, b0, b1


@device
def neighbour_sum(k, gp, gi, grid, data, mp):
    """Accumulate ``pair_term`` over every neighbour of entry ``k`` within the cutoff.

    Each (dy, dz) row of neighbour cells is split into at most two runs of consecutive x
    cells (two only where a periodic x wraps; :func:`x_runs`). Grids whose consecutive cells are one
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
    ylo, yhi = axis_range(cy, gy, py)
    zlo, zhi = axis_range(cz, gz, pz)
    a0, a1, b0, b1 = x_runs(xk, cx, gp, gi)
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
                        acc = grid_scan(acc, k, grid_begin(grid, h0), grid_end(grid, h1), h0,  # noqa: F821
                                        grid, xk, yk, zk, lx, ly, lz, px, py, pz, cut2, data, mp)
                else:
                    for nx in range(r0, r1 + 1):
                        h = cell_hash(nx, ny, nz, gi)  # noqa: F821
                        acc = grid_scan(acc, k, grid_begin(grid, h), grid_end(grid, h), h,  # noqa: F821
                                        grid, xk, yk, zk, lx, ly, lz, px, py, pz, cut2, data, mp)
    return acc


@device
def forward_sum(k, gp, gi, grid, data, mp):
    """``neighbour_sum`` over the cells ahead of entry ``k`` only: the entries after ``k`` in its
    own x run, the run of the row above (dy = +1), and the 9 runs of the layer above (dz = +1),
    about half of the 27 cells. Every pair is met once, from its earlier entry, so a half list
    built this way needs no test of which side keeps a pair, and scans half the candidates.

    For a sort-built grid with the linear hash (cells in x, then y, then z order, one
    contiguous range per run) and no periodic axis: there every cell ahead holds only later
    entries. Elsewhere the half list keeps the 27-cell scan and its cyclic rule."""
    pos = data[0]
    xk = pos[0, k]
    yk = pos[1, k]
    zk = pos[2, k]
    gy = gi[1]
    gz = gi[2]
    lx = gp[6]
    ly = gp[7]
    lz = gp[8]
    cut2 = gp[9]
    cx = cell_coord(xk, gp[0], gp[3], gi[0])  # noqa: F821
    cy = cell_coord(yk, gp[1], gp[4], gy)  # noqa: F821
    cz = cell_coord(zk, gp[2], gp[5], gz)  # noqa: F821
    a0, a1, b0, b1 = x_runs(xk, cx, gp, gi)
    acc = pair_init(k, data, mp)  # noqa: F821
    # the own row: the later entries of the own cell, then the cells after it
    h1 = cell_hash(a1, cy, cz, gi)  # noqa: F821
    acc = grid_scan(acc, k, k + 1, grid_end(grid, h1), h1, grid, xk, yk, zk, lx, ly, lz, 0, 0, 0,  # noqa: F821
                    cut2, data, mp)
    if cy + 1 < gy:
        h0 = cell_hash(a0, cy + 1, cz, gi)  # noqa: F821
        h1 = cell_hash(a1, cy + 1, cz, gi)  # noqa: F821
        acc = grid_scan(acc, k, grid_begin(grid, h0), grid_end(grid, h1), h0,  # noqa: F821
                        grid, xk, yk, zk, lx, ly, lz, 0, 0, 0, cut2, data, mp)
    if cz + 1 < gz:
        ylo = -1 if cy > 0 else 0
        yhi = 2 if cy < gy - 1 else 1
        for dy in range(ylo, yhi):
            h0 = cell_hash(a0, cy + dy, cz + 1, gi)  # noqa: F821
            h1 = cell_hash(a1, cy + dy, cz + 1, gi)  # noqa: F821
            acc = grid_scan(acc, k, grid_begin(grid, h0), grid_end(grid, h1), h0,  # noqa: F821
                            grid, xk, yk, zk, lx, ly, lz, 0, 0, 0, cut2, data, mp)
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


# -- the Verlet list: the candidates of the 27-cell loop, stored --------------------------------
#
# ``lists = (nbr, cnt)``: ``cnt[k]`` candidates of entry ``k`` within ``cutoff + skin`` at the
# last build, found by :func:`neighbour_sum` in its own order, then revisited each step by
# :func:`list_sum` until some particle has moved more than ``skin / 2``. The table's layout
# is a binding: rows ``nbr[k, s]`` on the CPU (one thread's candidates are contiguous),
# columns ``nbr[s, k]`` on CUDA (consecutive threads read consecutive words).

@device
def list_item_rows(lists, k, s):
    return lists[0][k, s]


@device
def list_store_rows(nbr, k, s, j):
    nbr[k, s] = j


@device
def list_capacity_rows(nbr):
    """Candidates a row holds; the table has one more column, where the build's branch-free
    store puts the candidates that do not count (so they never land on a kept one)."""
    return nbr.shape[1] - 1


@device
def list_item_cols(lists, k, s):
    return lists[0][s, k]


@device
def list_store_cols(nbr, k, s, j):
    nbr[s, k] = j


@device
def list_capacity_cols(nbr):
    return nbr.shape[0] - 1


@device
def list_init(k, data, mp):
    return 0


@device
def scan_store(acc, k, b, e, h, grid, xk, yk, zk, lx, ly, lz, px, py, pz, cut2, data, mp):
    """``grid_scan`` of the list build: store each entry of b..e-1 within the cutoff in entry
    ``k``'s row of the table ``data[1]``; ``acc`` counts them, on past the row's capacity.

    Every candidate is written, at the current count (or, once the row is full, in the spare
    slot past its end), and the count advances by 0 or 1: no branch on an unpredictable
    distance test. A candidate that does not count is overwritten by the next one.
    """
    pos = data[0]
    nbr = data[1]
    last = list_capacity(nbr)  # noqa: F821  (the spare slot)
    for s in range(b, e):
        j = grid_item(grid, h, s)  # noqa: F821
        rx = grid_min_image(pos[0, j] - xk, lx, px)  # noqa: F821
        ry = grid_min_image(pos[1, j] - yk, ly, py)  # noqa: F821
        rz = grid_min_image(pos[2, j] - zk, lz, pz)  # noqa: F821
        r2 = rx * rx + ry * ry + rz * rz
        list_store(nbr, k, min(acc, last), j)  # noqa: F821
        acc += 1 if (r2 < cut2) & (j != k) else 0
    return acc


@kernel
def k_list_build(i, gp, gi, grid, data, mp, cnt, need):
    """cnt[i] = entry i's candidates within the grid's cutoff (its table row); ``need[0]`` = the
    largest count, when it exceeds the table's capacity (the caller regrows and rebuilds)."""
    c = neighbour_sum(i, gp, gi, grid, data, mp)
    cap = list_capacity(data[1])  # noqa: F821
    if c > cap:
        atomic_max(need, 0, c)  # noqa: F821
        c = cap
    cnt[i] = c


@kernel
def k_list_ref(i, pos, ref):
    """ref[:, i] = pos[:, i]: where entry i was at the build."""
    ref[0, i] = pos[0, i]
    ref[1, i] = pos[1, i]
    ref[2, i] = pos[2, i]


@kernel
def k_list_moved(i, pos, ref, gp, gi, half2, moved):
    """moved[0] = 1 if entry i is more than ``skin / 2`` from where it was at the build
    (``half2 = (skin / 2)**2``; minimum image on periodic axes, so a wrap is not a move)."""
    dx = min_image(pos[0, i] - ref[0, i], gp[6], gi[3])
    dy = min_image(pos[1, i] - ref[1, i], gp[7], gi[4])
    dz = min_image(pos[2, i] - ref[2, i], gp[8], gi[5])
    # read before the atomic: once one entry has set the flag the others only read it
    # (every entry writing one word made the test 6x slower on 2 threads, measured at 65,536)
    if dx * dx + dy * dy + dz * dz > half2 and moved[0] == 0:
        atomic_max(moved, 0, 1)  # noqa: F821


@device
def within_cutoff(r2, cut2):
    return r2 < cut2


@device
def any_distance(r2, cut2):
    """``list_accept`` for a ``pair_term`` that applies its own radii, all within the cutoff:
    every candidate is offered, and with no branch left the loop vectorises."""
    return True


@device
def list_sum(k, gp, gi, lists, data, mp):
    """Accumulate ``pair_term`` over entry ``k``'s stored candidates that ``list_accept``
    (``within_cutoff``: the same pairs, terms and cutoff test, ``gp[9]``, as
    :func:`neighbour_sum`)."""
    cnt = lists[1]
    pos = data[0]
    xk = pos[0, k]
    yk = pos[1, k]
    zk = pos[2, k]
    px = gi[3]
    py = gi[4]
    pz = gi[5]
    lx = gp[6]
    ly = gp[7]
    lz = gp[8]
    cut2 = gp[9]
    acc = pair_init(k, data, mp)  # noqa: F821
    for s in range(cnt[k]):
        j = list_item(lists, k, s)  # noqa: F821
        rx = grid_min_image(pos[0, j] - xk, lx, px)  # noqa: F821
        ry = grid_min_image(pos[1, j] - yk, ly, py)  # noqa: F821
        rz = grid_min_image(pos[2, j] - zk, lz, pz)  # noqa: F821
        r2 = rx * rx + ry * ry + rz * rz
        if list_accept(r2, cut2):  # noqa: F821
            acc = pair_term(acc, k, j, rx, ry, rz, r2, data, mp)  # noqa: F821
    return acc

