"""Cell coordinates and cell hashes (linear and Z-order/Morton).

Grid parameters, as passed to every grid kernel:

``gp`` (real array): ``[ox, oy, oz, 1/cx, 1/cy, 1/cz, Lx, Ly, Lz, cutoff**2]`` - grid origin,
inverse cell edge, the grid's extent (the box length on periodic axes), squared cutoff.
``gi`` (int64 array): ``[gx, gy, gz, periodic_x, periodic_y, periodic_z]`` - cells per axis
and periodic flags.
"""
from ..backend.registry import device, kernel


@device
def cell_coord(x, o, inv_c, g):
    """Cell index of coordinate ``x`` along one axis, clamped to ``[0, g-1]``.

    Clamping (not wrapping) keeps out-of-grid particles in edge cells: it is monotone
    and 1-Lipschitz, so two particles within one cell edge of each other still land in
    adjacent cells and the 27-cell search stays complete. NaN maps to cell 0.
    """
    f = (x - o) * inv_c
    if not (f >= 0):
        return 0
    if f >= g:
        return g - 1
    return int(f)


@device
def spread3(v):
    """Insert two zero bits between each of the low 10 bits of ``v`` (Morton encoding)."""
    v = (v | (v << 16)) & 0x030000FF
    v = (v | (v << 8)) & 0x0300F00F
    v = (v | (v << 4)) & 0x030C30C3
    v = (v | (v << 2)) & 0x09249249
    return v


@device
def linear_hash(cx, cy, cz, gi):
    return (cz * gi[1] + cy) * gi[0] + cx


@device
def morton_hash(cx, cy, cz, gi):
    return spread3(cx) | (spread3(cy) << 1) | (spread3(cz) << 2)


@device
def particle_cell(pos, i, gp, gi):
    """Hash of the cell holding particle ``i``; ``cell_hash`` is bound per scene."""
    cx = cell_coord(pos[0, i], gp[0], gp[3], gi[0])
    cy = cell_coord(pos[1, i], gp[1], gp[4], gi[1])
    cz = cell_coord(pos[2, i], gp[2], gp[5], gi[2])
    return cell_hash(cx, cy, cz, gi)  # noqa: F821 (bound per scene)


@kernel
def k_hash(i, pos, gp, gi, keys, vals):
    """keys[i] = cell hash of particle i, vals[i] = i: the (hash, index) pairs to sort."""
    keys[i] = particle_cell(pos, i, gp, gi)
    vals[i] = i
