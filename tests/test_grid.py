"""Grid neighbour sets equal an O(N^2) search, on both backends, both builds and both hashes."""
import warnings
import zlib

import numpy as np
import pytest

from particlesim.backend import get_backend
from particlesim.grid import GridOverflow, UniformGrid

from reference import brute_neighbours

LO = np.zeros(3)
HI = np.array([2.0, 1.5, 1.7])   # not a multiple of the cutoff: cells are stretched
CUT = 0.3


def neighbour_sets(backend, build, hash_kind, pos, periodic, max_per_cell=8, lo=LO, hi=HI, cut=CUT,
                   x_split=1):
    be = get_backend(backend)

    def ks(grid_bindings):
        return be.kernel_set("float64", {**grid_bindings, "pair_init": "nblist_init",
                                         "pair_term": "nblist_term"})

    n = len(pos)
    g = UniformGrid(be, ks, lo, hi, cut, periodic, build, hash_kind, np.float64, n, max_per_cell, x_split)
    dpos = be.asarray(pos.T)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GridOverflow)
        grid, order, data = g.build(n, {"pos": dpos})
    lst = be.zeros((n, n), np.int32)
    cnt = be.zeros(n, np.int32)
    g.ks.launch("k_neighbour_list", n, g.gp, g.gi, grid, (data[0], lst), g.gp, cnt)
    cnt, lst = be.to_host(cnt), be.to_host(lst)
    if g.build_kind == "sort":
        owner = be.to_host(order)[:n]
    else:
        owner = np.arange(n)
    sets = [None] * n
    for k in range(n):
        sets[owner[k]] = set(owner[lst[k, :cnt[k]]].tolist())
    return sets, g


def make_positions(kind, n, rng, periodic):
    if kind == "random":
        p = rng.uniform(LO, HI, (n, 3))
    elif kind == "clustered":
        centres = rng.uniform(LO + 0.3, HI - 0.3, (3, 3))
        p = centres[rng.integers(0, 3, n)] + rng.normal(0, 0.08, (n, 3))
        p = np.clip(p, LO, HI - 1e-9)
    elif kind == "edges":
        # crowd both the lower and the upper faces: periodic pairs across the wrap
        p = rng.uniform(LO, HI, (n, 3))
        side = rng.integers(0, 2, n)
        p[:, 0] = np.where(side == 0, rng.uniform(0, 0.12, n), HI[0] - rng.uniform(1e-9, 0.12, n))
    elif kind == "outside":
        # half the particles outside the grid, each with a partner within the cutoff
        p = rng.uniform(LO - 0.7, HI + 0.7, (n, 3))
        p[1::2] = p[0::2][: len(p[1::2])] + rng.uniform(-0.15, 0.15, (len(p[1::2]), 3))
    for a in range(3):
        if periodic[a]:
            p[:, a] = LO[a] + np.mod(p[:, a] - LO[a], HI[a] - LO[a])
    return p


CASES = [("random", (False, False, False)), ("clustered", (False, False, False)),
         ("edges", (True, True, True)), ("edges", (True, False, True)),
         ("outside", (False, False, False)), ("random", (True, True, True))]


@pytest.mark.parametrize("x_split", [1, 3])
@pytest.mark.parametrize("kind,periodic", CASES)
@pytest.mark.parametrize("build,hash_kind", [("sort", "linear"), ("sort", "morton"), ("atomic", "linear")])
def test_neighbours_equal_brute_force(backend, small_n, kind, periodic, build, hash_kind, x_split):
    """Also with thin x cells (x_split = 3 cells per cutoff along x)."""
    rng = np.random.default_rng(zlib.crc32(repr((kind, periodic)).encode()))
    pos = make_positions(kind, small_n, rng, periodic)
    got, g = neighbour_sets(backend, build, hash_kind, pos, periodic, x_split=x_split)
    assert g.dims[0] == x_split * int(np.floor((HI[0] - LO[0]) / CUT))
    ref = brute_neighbours(pos, CUT, LO, HI, periodic)
    assert sum(map(len, ref)) > 0
    for i in range(len(pos)):
        assert got[i] == ref[i], f"particle {i}: missing {ref[i] - got[i]}, extra {got[i] - ref[i]}"


def test_atomic_overflow_regrows_and_matches_sort(backend, small_n):
    """A cell holding more particles than its slots: nothing dropped, same sets as the sort build."""
    rng = np.random.default_rng(5)
    pos = make_positions("clustered", small_n, rng, (False,) * 3)
    pos[: small_n // 4] = pos[0] + rng.uniform(-0.01, 0.01, (small_n // 4, 3))  # one crowded cell
    atomic, g = neighbour_sets(backend, "atomic", "linear", pos, (False,) * 3, max_per_cell=2)
    assert g.regrows + g.fallbacks >= 1
    sort, _ = neighbour_sets(backend, "sort", "linear", pos, (False,) * 3)
    assert atomic == sort
    assert atomic == brute_neighbours(pos, CUT, LO, HI, (False,) * 3)


@pytest.mark.parametrize("x_split", [1, 2])
def test_small_periodic_grids(backend, x_split):
    """Periodic axes with 2 and 3 cells: every neighbour found once, none twice (also with
    thin x cells, where the x run covers the whole row)."""
    rng = np.random.default_rng(9)
    lo, hi = np.zeros(3), np.array([0.6, 0.9, 1.3])   # 2, 3 and 4 cells of >= 0.3
    pos = rng.uniform(lo, hi, (40, 3))
    got, g = neighbour_sets(backend, "sort", "linear", pos, (True,) * 3, lo=lo, hi=hi, x_split=x_split)
    assert list(g.dims) == [2 * x_split, 3, 4]
    assert got == brute_neighbours(pos, CUT, lo, hi, (True,) * 3)


@pytest.mark.parametrize("x_split,periodic", [(1, False), (4, False), (4, True)])
def test_far_outside_and_nan_never_read_out_of_bounds(backend, x_split, periodic):
    pos = np.array([[1e30, 0.5, 0.5], [-1e30, 0.5, 0.5], [np.nan, 0.5, 0.5],
                    [0.5, 0.5, 0.5], [0.55, 0.5, 0.5]])
    got, _ = neighbour_sets(backend, "sort", "linear", pos, (periodic,) * 3, x_split=x_split)
    assert got[3] == {4} and got[4] == {3}
    assert got[0] == set() and got[1] == set()
