"""Per-particle pieces of the MPI slab decomposition (:mod:`particlesim.mpi`).

Slab ownership is decided on the *global* cell lattice along the slab axis: particle ``i``
lies in global cell ``c = cell_coord(pos[axis, i], o, 1/w, g)`` (the same formula, clamped,
as the serial grid) and belongs to the rank ``cell_owner[c]``. ``ga = [o, 1/w]`` is a real
array holding the serial grid's origin and inverse cell width along the axis.

Route codes (``k_mpi_route``): 0 stays, ``+d`` goes ``d`` ranks to the right, ``-d`` to the
left; on a periodic axis the ring's shorter way is taken.
"""
from ..backend.registry import kernel


@kernel
def k_mpi_cells(i, pos, offset, axis, ga, g, cell_owner, cells, owners):
    """For particle k = offset + i: cells[k] = its global slab-axis cell, owners[k] = that cell's rank."""
    k = offset + i
    c = cell_coord(pos[axis, k], ga[0], ga[1], g)  # noqa: F821
    cells[k] = c
    owners[k] = cell_owner[c]


@kernel
def k_mpi_route(i, owners, offset, rank, size, ring, route):
    """route[offset + i] = signed hop count from ``rank`` to owners[offset + i]."""
    k = offset + i
    o = owners[k]
    r = 0
    if o != rank:
        if ring != 0:
            d = (o - rank + size) % size
            if 2 * d <= size:
                r = d
            else:
                r = d - size
        else:
            r = o - rank
    route[k] = r


@kernel
def k_mpi_tile_max_abs(i, vals, offset, n, tile, out):
    """out[i] = max |vals[offset + k]| over tile i of [0, n)."""
    m = 0
    b = i * tile
    e = min(b + tile, n)
    for k in range(b, e):
        v = vals[offset + k]
        if v < 0:
            v = -v
        if v > m:
            m = v
    out[i] = m


@kernel
def k_mpi_flag_sign(i, vals, offset, sign, flags):
    """flags[i] = 1 where vals[offset + i] has the sign of ``sign`` (-1, 0 or +1), else 0."""
    v = vals[offset + i]
    f = 0
    if sign > 0:
        if v > 0:
            f = 1
    elif sign < 0:
        if v < 0:
            f = 1
    elif v == 0:
        f = 1
    flags[i] = f


@kernel
def k_mpi_flag_range(i, cells, lo, hi, flags):
    """flags[i] = 1 where lo <= cells[i] < hi."""
    c = cells[i]
    flags[i] = 1 if (c >= lo and c < hi) else 0
