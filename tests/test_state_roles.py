"""ParticleState with attributes of any row count and of every role: growth, compaction and
``permute`` move 2- and 4-component attributes exactly (each row, not only rows 0-2), scratch
attributes stay where they are, and the role lists are right. One body per backend."""
import numpy as np
import pytest

from particlesim.backend import get_backend
from particlesim.state import ATTRIBUTES, ParticleState, register_attribute

register_attribute("test_pair2", 2, "real")
register_attribute("test_quad4", 4, "real")
register_attribute("test_tag4i", 4, np.int32)
register_attribute("test_pred2", 2, "real", role="ghost")
register_attribute("test_work4", 4, "real", role="scratch")
register_attribute("test_work1", 1, np.int64, role="scratch")

NAMES = ("pos", "vel", "test_work4", "id", "test_pair2", "test_quad4", "test_tag4i",
         "test_pred2", "radius", "test_work1")
MOVED = tuple(a for a in NAMES if a not in ("test_work4", "test_work1"))


def _host(n, seed):
    """Host data for n particles: (n, k) for vectors, (n,) for scalars, every value distinct."""
    rs = np.random.default_rng(seed)
    out = {}
    for name in NAMES:
        comps, kind, _ = ATTRIBUTES[name]
        shape = (n, comps) if comps > 1 else (n,)
        if kind == "real":
            out[name] = rs.normal(size=shape)
        else:
            out[name] = rs.integers(-10**6, 10**6, size=shape).astype(kind)
    out["id"] = np.arange(n, dtype=np.int64) + 100
    return out


def _state(backend, n, capacity=None, seed=0):
    st = ParticleState(get_backend(backend), np.float64, capacity or n, NAMES)
    h = _host(n, seed)
    st.set(n, **h)
    return st, h


def _check(st, want, names):
    got = st.to_host(names)
    for name in names:
        assert got[name].dtype == np.asarray(want[name]).dtype or ATTRIBUTES[name][1] == "real", name
        assert got[name].shape == np.asarray(want[name]).shape, name
        assert np.array_equal(got[name], want[name]), name


def test_roles_lists():
    st = ParticleState(get_backend("cpu"), np.float64, 4, NAMES)
    assert st.persistent_names == ("pos", "vel", "id", "test_pair2", "test_quad4", "test_tag4i", "radius")
    assert st.travelling_names == ("pos", "vel", "id", "test_pair2", "test_quad4", "test_tag4i",
                                   "test_pred2", "radius")
    assert st.scratch_names == ("test_work4", "test_work1")
    assert st.role("test_pred2") == "ghost" and st.role("test_work4") == "scratch" and st.role("pos") == "persistent"
    for name in ("pos", "vel", "force", "radius", "inv_mass", "id"):
        assert ATTRIBUTES[name][2] == "persistent", name


def test_register_attribute_rules():
    register_attribute("test_quad4", 4, "real")                     # identical: fine
    register_attribute("test_quad4", 4, "real", role="persistent")  # the default, spelled out
    with pytest.raises(ValueError):
        register_attribute("test_quad4", 4, "real", role="scratch")
    with pytest.raises(ValueError):
        register_attribute("test_quad4", 3, "real")
    with pytest.raises(ValueError):
        register_attribute("test_bad_role", 2, "real", role="temporary")
    assert "test_bad_role" not in ATTRIBUTES


def test_grow_keeps_every_row(backend, small_n):
    n = small_n // 4 + 3
    st, h = _state(backend, n)
    st.grow(3 * n + 5)
    assert st.capacity == 3 * n + 5 and st.n == n
    _check(st, h, NAMES)                       # growth keeps scratch too
    a = st.be.to_host(st["test_quad4"])
    assert a.shape == (4, 3 * n + 5)


def test_append_beyond_capacity(backend, small_n):
    n = small_n // 4 + 3
    st, h = _state(backend, n)
    more = _host(2 * n + 1, seed=7)
    given = {k: more[k] for k in ("pos", "id", "test_pair2", "test_quad4", "test_tag4i", "test_work4")}
    st.append(**given)                         # n + 2n + 1 > capacity n: grows, then puts
    assert st.n == 3 * n + 1 and st.capacity >= st.n
    want = {}
    for name in NAMES:
        tail = given.get(name)
        if tail is None:
            tail = np.zeros_like(more[name])  # attributes not given are zero
        want[name] = np.concatenate([h[name], tail])
    _check(st, want, NAMES)
    # and once more, within the capacity now
    st.grow(st.n + 10)
    extra = _host(4, seed=8)
    st.append(test_quad4=extra["test_quad4"], test_pair2=extra["test_pair2"], id=extra["id"])
    got = st.to_host(("test_quad4", "test_pair2"))
    assert np.array_equal(got["test_quad4"][-4:], extra["test_quad4"])
    assert np.array_equal(got["test_pair2"][-4:], extra["test_pair2"])
    assert np.array_equal(got["test_quad4"][:3 * n + 1], want["test_quad4"])


def test_compact_moves_every_row_and_not_scratch(backend, small_n):
    n = small_n // 2 + 1
    st, h = _state(backend, n)
    flags = (np.arange(n) % 3 != 1).astype(np.int32)
    flags[0] = 0
    flags[-1] = 1
    scratch_before = {k: st.be.to_host(st[k]).copy() for k in st.scratch_names}
    kept = st.compact(st.be.asarray(flags, np.int32))
    keep = np.flatnonzero(flags)
    assert kept == st.n == len(keep)
    _check(st, {k: h[k][keep] for k in MOVED}, MOVED)
    for k, a in scratch_before.items():      # not permuted: the very same array, untouched
        assert np.array_equal(st.be.to_host(st[k]), a), k
    # a second compaction reuses the spare arrays of the first
    flags2 = (np.arange(kept) % 2 == 0).astype(np.int32)
    kept2 = st.compact(st.be.asarray(flags2, np.int32))
    keep2 = keep[np.flatnonzero(flags2)]
    assert kept2 == len(keep2)
    _check(st, {k: h[k][keep2] for k in MOVED}, MOVED)
    # nothing removed: early return, nothing moves
    arrays = dict(st.arrays)
    assert st.compact(st.be.asarray(np.ones(kept2, np.int32), np.int32)) == kept2
    assert all(st.arrays[k] is arrays[k] for k in NAMES)


@pytest.mark.parametrize("host_index", [True, False])
def test_permute(backend, small_n, host_index):
    n = small_n // 2 + 1
    st, h = _state(backend, n)
    rs = np.random.default_rng(3)
    order = rs.permutation(n)[: n - 2]
    order = np.concatenate([order, order[:1]]).astype(np.int64)  # a repeat: a copy of one particle
    m = len(order)
    idx = np.concatenate([order, [0, 0, 0]])                      # longer than m: the rest is unused
    scratch_before = {k: st.be.to_host(st[k]).copy() for k in st.scratch_names}
    st.permute(idx if host_index else st.be.asarray(idx, np.int64), m)
    assert st.n == m
    _check(st, {k: h[k][order] for k in MOVED}, MOVED)
    for k, a in scratch_before.items():
        assert np.array_equal(st.be.to_host(st[k]), a), k
    # permute back with the inverse of a true permutation
    perm = rs.permutation(m).astype(np.int64)
    before = st.to_host(MOVED)
    st.permute(perm, m)
    st.permute(np.argsort(perm).astype(np.int64), m)
    _check(st, before, MOVED)


def test_float32_rows(backend):
    st = ParticleState(get_backend(backend), np.float32, 5, ("pos", "test_pair2", "test_quad4", "id"))
    rs = np.random.default_rng(1)
    h = {"pos": rs.random((9, 3)).astype(np.float32), "test_pair2": rs.random((9, 2)).astype(np.float32),
         "test_quad4": rs.random((9, 4)).astype(np.float32), "id": np.arange(9, dtype=np.int64)}
    st.append(**h)
    st.compact(st.be.asarray((np.arange(9) % 2).astype(np.int32), np.int32))
    got = st.to_host()
    for k, v in h.items():
        assert got[k].dtype == v.dtype and np.array_equal(got[k], v[1::2]), k
