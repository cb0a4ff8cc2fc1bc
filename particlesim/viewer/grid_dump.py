"""The ``d`` key: how full the uniform grid's cells are (the particles sample's dumpGrid).

From the model's :class:`~particlesim.grid.UniformGrid` as its last build left it: the sort
build's ``cell_start`` (cell h holds entries ``cell_start[h] .. cell_start[h + 1] - 1``) or
the atomic build's ``counts``. Only real cells are counted: the Morton hash numbers
``n_hash`` codes, more than the ``prod(dims)`` cells, and the codes past the lattice are
never filled. Under MPI (a rank's grid holds its slab and ghosts) and for a model without a
grid, :func:`histogram_from_positions` bins the gathered positions on the same lattice.
"""
import numpy as np


def _spread3(v):
    """Vectorised Morton spread: bit b of ``v`` to bit 3 b (v < 1024)."""
    v = np.asarray(v, np.int64)
    out = np.zeros_like(v)
    for b in range(10):
        out |= ((v >> b) & 1) << (3 * b)
    return out


def real_cells(grid):
    """The hash codes of the grid's ``prod(dims)`` cells (int64, ascending)."""
    dims = [int(d) for d in grid.dims]
    if grid.hash_kind == "linear":
        return np.arange(int(np.prod(dims)), dtype=np.int64)
    ix, iy, iz = np.meshgrid(*(np.arange(d) for d in dims), indexing="ij")
    codes = _spread3(ix) | (_spread3(iy) << 1) | (_spread3(iz) << 2)
    return np.sort(codes.ravel())


def cell_counts(grid):
    """Particles in each real cell as the grid's last build left them (int64 (cells,)), or
    None before any build."""
    if grid.builds == 0:
        return None
    if grid.build_kind == "atomic" and grid.counts is not None:
        counts = np.asarray(grid.be.to_host(grid.counts), np.int64)
    else:
        start = np.asarray(grid.be.to_host(grid.cell_start), np.int64)
        counts = np.diff(start[:grid.n_hash + 1])
    return counts[real_cells(grid)]


def histogram_from_positions(pos, lo, cell, dims):
    """Particles per cell of the lattice ``lo``, ``cell`` (cell size (3,)), ``dims`` from host
    positions ((n, 3)); positions outside go to the nearest edge cell, as the grid puts them."""
    pos = np.asarray(pos, np.float64).reshape(-1, 3)
    dims = np.asarray(dims, np.int64)
    ok = np.all(np.isfinite(pos), axis=1)
    c = np.floor((pos[ok] - np.asarray(lo, np.float64)) / np.asarray(cell, np.float64)).astype(np.int64)
    c = np.clip(c, 0, dims - 1)
    flat = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]
    return np.bincount(flat, minlength=int(np.prod(dims))).astype(np.int64)


def summarize(counts, source):
    """The dump as a dict: ``cells``, ``particles``, ``empty`` cells, ``max_per_cell``, mean over
    the occupied cells, and ``histogram`` (``histogram[k]``: cells holding k particles)."""
    counts = np.asarray(counts, np.int64)
    hist = np.bincount(counts) if len(counts) else np.zeros(1, np.int64)
    occupied = counts[counts > 0]
    return {"source": source, "cells": int(len(counts)), "particles": int(counts.sum()),
            "empty": int(np.sum(counts == 0)), "max_per_cell": int(counts.max()) if len(counts) else 0,
            "mean_occupied": float(occupied.mean()) if len(occupied) else 0.0,
            "histogram": [int(h) for h in hist]}


def dump_grid(sim, pos=None):
    """The grid dump of ``sim`` (:func:`summarize`). From the grid's own table when the model
    has a grid and the run is serial; from ``pos`` (the gathered host positions, (n, 3)) on
    the grid's lattice otherwise. Raises ValueError when neither is available."""
    grid = getattr(sim, "grid", None)
    serial = getattr(sim, "size", 1) == 1
    if grid is not None and serial:
        counts = cell_counts(grid)
        if counts is not None:
            return summarize(counts, f"{grid.build_kind} build, {grid.hash_kind} hash, "
                                     f"{' x '.join(str(int(d)) for d in grid.dims)} cells")
    if pos is None:
        raise ValueError("no grid to dump: the model keeps no uniform grid and no positions were given")
    g0 = getattr(sim, "_g0", None)     # MPISimulation: the whole box's lattice (a rank's grid is its slab's)
    if g0:
        lo, dims = np.asarray(g0["lo"], float), np.asarray(g0["dims"], np.int64)
        cell = (np.asarray(g0["hi"], float) - lo) / dims
        what = "binned positions on the grid's lattice"
    elif grid is not None:
        lo, cell, dims = grid.lo, grid.cell, grid.dims
        what = "binned positions on the grid's lattice"
    else:
        # a model without a grid: a 32^3 lattice over the box, for a picture of the density
        box = sim.scene["box"]
        lo, hi = np.asarray(box["lo"], float), np.asarray(box["hi"], float)
        dims = np.full(3, 32)
        cell = (hi - lo) / dims
        what = "binned positions, 32^3 cells over the box (the model keeps no grid)"
    return summarize(histogram_from_positions(pos, lo, cell, dims),
                     f"{what}, {' x '.join(str(int(d)) for d in dims)} cells")


def format_dump(d, width=40):
    """The dump as text lines for the console: totals, then the histogram as bars."""
    lines = [f"grid dump: {d['cells']} cells ({d['source']}), {d['particles']} particles, "
             f"{d['empty']} empty, max {d['max_per_cell']} per cell, "
             f"{d['mean_occupied']:.2f} per occupied cell"]
    hist = d["histogram"]
    top = max(hist) if hist else 1
    for k, h in enumerate(hist):
        if h:
            lines.append(f"  {k:4d} per cell: {h:9d} {'#' * max(1, round(width * h / top))}")
    return lines
