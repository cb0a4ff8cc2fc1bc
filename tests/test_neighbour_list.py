"""The Verlet list (particlesim/neighbour_list.py): stored candidates equal an O(N^2) search
within cutoff + skin, regrowth past a full row, the validity test, reuse between builds,
and boids with the list against the plain 27-cell loop (and CPU against CUDA).

One test body for both backends (the ``backend`` fixture); on numba's CUDA simulator the
particle counts are small (``small_n``, and fewer boids).
"""
import warnings
import zlib

import numpy as np
import pytest

import particlesim as ps
from particlesim.backend import get_backend
from particlesim.grid import GridOverflow, UniformGrid
from particlesim.models.boids import BoidsSimulation
from particlesim.neighbour_list import VerletList

from devices import cuda_available, simulated
from reference import brute_neighbours

LO = np.zeros(3)
HI = np.array([2.0, 1.5, 1.7])   # not a multiple of the list's reach: cells are stretched
CUT = 0.25
SKIN = 0.08
REACH = CUT + SKIN
NONE = (False, False, False)
ALL = (True, True, True)


# -- helpers ----------------------------------------------------------------------------------

def make_list(backend, n, periodic, build="sort", hash_kind="linear", capacity=32, lo=LO, hi=HI):
    """A grid of cutoff CUT + SKIN and a Verlet list on it (kernel sets are shared per process)."""
    be = get_backend(backend)

    def ks(b):
        return be.kernel_set("float64", b)

    # max_per_cell = n: the atomic build never overflows (so it is the atomic build that is tested)
    g = UniformGrid(be, ks, lo, hi, REACH, periodic, build, hash_kind, np.float64, n, max(n, 8))
    vl = VerletList(be, "float64", CUT, SKIN, capacity=capacity)
    return be, g, vl


def make_positions(kind, n, rng, periodic, lo=LO, hi=HI):
    if kind == "random":
        p = rng.uniform(lo, hi, (n, 3))
    elif kind == "clustered":
        centres = rng.uniform(lo + 0.3, hi - 0.3, (3, 3))
        p = centres[rng.integers(0, 3, n)] + rng.normal(0, 0.07, (n, 3))
        p = np.clip(p, lo, hi - 1e-9)
    elif kind == "edges":
        # crowd the lower and upper faces of every axis: many pairs across the periodic wrap
        p = rng.uniform(lo, hi, (n, 3))
        for a in range(3):
            side = rng.integers(0, 2, n)
            near = rng.uniform(0, 0.6 * REACH, n)
            edge = np.where(side == 0, lo[a] + near, hi[a] - 1e-9 - near)
            p[:, a] = np.where(rng.random(n) < 0.7, edge, p[:, a])
    elif kind == "outside":
        # half the particles outside the grid (they go to edge cells), each with a partner
        p = rng.uniform(lo - 0.7, hi + 0.7, (n, 3))
        p[1::2] = p[0::2][: len(p[1::2])] + rng.uniform(-0.18, 0.18, (len(p[1::2]), 3))
    else:
        raise ValueError(kind)
    for a in range(3):
        if periodic[a]:
            p[:, a] = lo[a] + np.mod(p[:, a] - lo[a], hi[a] - lo[a])
    return p


def device_pos(be, pos, capacity=None):
    """(n, 3) host positions -> a (3, capacity) backend array (state order)."""
    cap = capacity or len(pos)
    a = np.zeros((3, cap))
    a[:, :len(pos)] = pos.T
    return be.asarray(a)


def owners(be, g, order, n):
    """Entry -> state index: the build's permutation (sort) or the identity (atomic)."""
    if g.build_kind == "sort":
        return be.to_host(order)[:n].astype(np.int64)
    return np.arange(n)


def stored_sets(be, vl, g, lists, order, n):
    """Candidate sets per state index, read from the form the pass reads (``lists``, the dense
    ``(nbr, cnt)``); no entry twice, never the particle itself."""
    own = owners(be, g, order, n)
    assert sorted(own.tolist()) == list(range(n)), "order is not a permutation of the particles"
    cnt = be.to_host(lists[1])[:n].astype(np.int64)
    np.testing.assert_array_equal(cnt, be.to_host(vl.cnt)[:n])
    dense = be.to_host(vl.nbr)
    if vl.layout == "rows":
        assert dense.shape[0] >= n and dense.shape[1] == vl.capacity + 1   # + the spare slot
        dense_rows = [dense[k, :cnt[k]] for k in range(n)]
    else:
        assert dense.shape[1] >= n and dense.shape[0] == vl.capacity + 1
        dense_rows = [dense[:cnt[k], k] for k in range(n)]
    assert np.all(cnt <= vl.capacity)
    # the dense table itself (rows on the CPU, columns on CUDA)
    assert len(lists) == 2
    assert be.to_host(lists[0]).shape == dense.shape
    rows = dense_rows
    sets = [None] * n
    for k in range(n):
        row = rows[k]
        assert np.all((row >= 0) & (row < n)), f"entry {k}: candidate out of range {row}"
        assert len(set(row.tolist())) == len(row), f"entry {k}: a candidate stored twice"
        assert k not in row, f"entry {k} lists itself"
        sets[own[k]] = set(own[row].tolist())
    return sets


def assert_sets_equal(got, ref):
    assert sum(map(len, ref)) > 0
    for i in range(len(ref)):
        assert got[i] == ref[i], f"particle {i}: missing {ref[i] - got[i]}, extra {got[i] - ref[i]}"


def update(vl, g, n, arrays, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GridOverflow)
        return vl.update(g, n, arrays, **kw)


# -- 1. the stored candidates are the brute-force pairs within cutoff + skin -------------------

CASES = [("random", NONE), ("clustered", NONE), ("outside", NONE), ("edges", ALL),
         ("edges", (True, False, True))]
BUILDS = [("sort", "linear"), ("sort", "morton"), ("atomic", "linear")]


@pytest.mark.parametrize("kind,periodic", CASES)
@pytest.mark.parametrize("build,hash_kind", BUILDS)
def test_list_equals_brute_force(backend, small_n, kind, periodic, build, hash_kind):
    rng = np.random.default_rng(zlib.crc32(repr((kind, periodic, build)).encode()))
    n = small_n
    pos = make_positions(kind, n, rng, periodic)
    be, g, vl = make_list(backend, n, periodic, build, hash_kind)
    dpos = device_pos(be, pos)
    lists, order, data = update(vl, g, n, {"pos": dpos})
    assert g.build_kind == build
    ref = brute_neighbours(pos, REACH, LO, HI, periodic)
    assert_sets_equal(stored_sets(be, vl, g, lists, order, n), ref)
    # data: the positions in the build's order
    own = owners(be, g, order, n)
    np.testing.assert_array_equal(be.to_host(data[0])[:, :n], pos.T[:, own])
    st = vl.stats()
    counts = np.array([len(s) for s in ref])
    assert st["builds"] == 1 and st["passes"] == 1 and st["skin"] == SKIN
    assert st["max_candidates"] == counts.max()
    assert st["mean_candidates"] == pytest.approx(counts.mean())
    assert st["capacity"] >= counts.max()
    if kind == "edges" and periodic[0]:
        # the case is meant to have pairs that exist only through the wrap
        direct = brute_neighbours(pos, REACH, LO, HI, NONE)
        assert any(r != d for r, d in zip(ref, direct))


# -- 2. a full row: regrow, nothing dropped ----------------------------------------------------

@pytest.mark.parametrize("build", ["sort", "atomic"])
def test_overflow_regrows_and_drops_nothing(backend, small_n, build):
    rng = np.random.default_rng(11)
    n = small_n
    pos = make_positions("random", n, rng, NONE)
    pos[: n // 8] = pos[0] + rng.uniform(-0.02, 0.02, (n // 8, 3))   # one crowded spot
    be, g, vl = make_list(backend, n, NONE, build, capacity=1)
    lists, order, _ = update(vl, g, n, {"pos": device_pos(be, pos)})
    ref = brute_neighbours(pos, REACH, LO, HI, NONE)
    need = max(map(len, ref))
    assert need > 1
    st = vl.stats()
    assert st["regrows"] >= 1
    assert st["capacity"] >= need
    assert st["max_candidates"] == need
    assert st["builds"] == 1   # the regrowth is part of one build
    assert_sets_equal(stored_sets(be, vl, g, lists, order, n), ref)

    # more neighbours than the regrown table holds: it regrows again, still exact
    cap = vl.capacity
    pos2 = pos.copy()
    pos2[: n // 2] = pos[0] + rng.uniform(-0.02, 0.02, (n // 2, 3))
    lists, order, _ = update(vl, g, n, {"pos": device_pos(be, pos2)}, reuse=False)
    ref2 = brute_neighbours(pos2, REACH, LO, HI, NONE)
    assert max(map(len, ref2)) > cap
    assert vl.stats()["regrows"] > st["regrows"] and vl.capacity >= max(map(len, ref2))
    assert_sets_equal(stored_sets(be, vl, g, lists, order, n), ref2)


@pytest.mark.parametrize("build", ["sort", "atomic"])
def test_exactly_full_rows_keep_their_last_candidate(backend, small_n, build):
    """Capacity equal to the largest count: the fullest rows end exactly at the table's edge,
    and the candidates the build tests after that (out of reach) must not overwrite the last
    kept one (they go to the spare slot)."""
    rng = np.random.default_rng(12)
    n = small_n
    pos = make_positions("clustered", n, rng, NONE)
    ref = brute_neighbours(pos, REACH, LO, HI, NONE)
    need = max(map(len, ref))
    be, g, vl = make_list(backend, n, NONE, build, capacity=need)
    lists, order, _ = update(vl, g, n, {"pos": device_pos(be, pos)})
    assert vl.stats()["regrows"] == 0 and vl.capacity == need
    assert sum(len(r) == need for r in ref) >= 1
    assert_sets_equal(stored_sets(be, vl, g, lists, order, n), ref)


# -- 3. validity ---------------------------------------------------------------------------------

def test_validity(backend, small_n):
    n = small_n
    periodic = (True, True, False)
    rng = np.random.default_rng(3)
    pos = make_positions("random", n, rng, periodic)
    L = HI - LO
    be, g, vl = make_list(backend, n, periodic, capacity=16)
    cap = n + 4  # state arrays have spare capacity: a grown count fits
    valid = lambda p, m=n, grid=g: vl.valid(m, device_pos(be, p, cap), grid)  # noqa: E731

    assert not valid(pos)   # never built
    update(vl, g, n, {"pos": device_pos(be, pos, cap)})
    assert vl.stats()["builds"] == 1
    assert valid(pos)
    assert not valid(pos, n + 1)   # the count grew

    u = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    for i in (0, n // 2, n - 1):
        p = pos.copy()
        p[i] += 0.4 * SKIN * u
        assert valid(p), f"particle {i} moved 0.4 skin"
        p = pos.copy()
        p[i] += 0.6 * SKIN * u
        assert not valid(p), f"particle {i} moved 0.6 skin"
    # every particle a little (0.45 skin), in different directions
    d = rng.normal(size=(n, 3))
    d *= 0.45 * SKIN / np.linalg.norm(d, axis=1, keepdims=True)
    assert valid(pos + d)

    # a wrap across a periodic boundary is not a move ...
    i = 1
    p = pos.copy()
    p[i, 0] += L[0] if p[i, 0] < LO[0] + 0.5 * L[0] else -L[0]
    p[i, 1] -= L[1]
    assert valid(p), "a coordinate shifted by the periodic box length"
    # ... and neither is a small step across the periodic face, wrapped back into the box
    p = pos.copy()
    p[i, 0] = LO[0] + 0.1 * SKIN
    pb = pos.copy()
    pb[i, 0] = HI[0] - 0.2 * SKIN   # the same particle 0.3 skin away through the wrap
    update(vl, g, n, {"pos": device_pos(be, p, cap)}, reuse=False)
    assert valid(p) and valid(pb)
    pb[i, 0] = HI[0] - 0.5 * SKIN   # 0.6 skin through the wrap: a move
    assert not valid(pb)
    # along the non-periodic z axis a shift by the box length is a real move
    pz = p.copy()
    pz[i, 2] += L[2]
    assert not valid(pz)

    # the grid rebuilt from outside (someone else's pass re-sorted it)
    assert valid(p)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GridOverflow)
        g.build(n, {"pos": device_pos(be, p, cap)})
    assert not valid(p)
    builds = vl.stats()["builds"]
    update(vl, g, n, {"pos": device_pos(be, p, cap)})   # reuse=None: the stale list is rebuilt
    assert vl.stats()["builds"] == builds + 1
    assert valid(p)

    # another grid object (same layout) is not the list's grid
    _, g2, _ = make_list(backend, n, periodic)
    assert not valid(p, grid=g2)
    lists, order, _ = update(vl, g2, n, {"pos": device_pos(be, p, cap)})
    assert vl.stats()["builds"] == builds + 2
    assert valid(p, grid=g2) and not valid(p, grid=g)
    assert_sets_equal(stored_sets(be, vl, g2, lists, order, n), brute_neighbours(p, REACH, LO, HI, periodic))

    vl.invalidate()
    assert not valid(p, grid=g2)


# -- 4. reuse between builds ---------------------------------------------------------------------

@pytest.mark.parametrize("build", ["sort", "atomic"])
def test_reuse_gathers_without_rebuilding(backend, small_n, build):
    n = small_n
    rng = np.random.default_rng(21)
    pos = make_positions("random", n, rng, ALL)
    vel = rng.normal(size=(n, 3))
    be, g, vl = make_list(backend, n, ALL, build)
    dpos, dvel = device_pos(be, pos), device_pos(be, vel)
    lists0, order0, _ = update(vl, g, n, {"pos": dpos, "vel": dvel})
    sets0 = stored_sets(be, vl, g, lists0, order0, n)
    own0 = owners(be, g, order0, n).copy()
    grid_builds = g.builds

    # a small move of every particle (< skin / 2), and new velocities
    d = rng.normal(size=(n, 3))
    d *= rng.uniform(0, 0.45 * SKIN, (n, 1)) / np.linalg.norm(d, axis=1, keepdims=True)
    moved, vel2 = pos + d, rng.normal(size=(n, 3))
    dmoved, dvel2 = device_pos(be, moved), device_pos(be, vel2)
    lists, order, data = update(vl, g, n, {"pos": dmoved, "vel": dvel2})
    st = vl.stats()
    assert st["builds"] == 1 and st["passes"] == 2
    assert g.builds == grid_builds   # no grid build either
    own = owners(be, g, order, n)
    np.testing.assert_array_equal(own, own0)   # the build's order
    np.testing.assert_array_equal(be.to_host(data[0])[:, :n], moved.T[:, own])
    np.testing.assert_array_equal(be.to_host(data[1])[:, :n], vel2.T[:, own])
    assert stored_sets(be, vl, g, lists, order, n) == sets0
    # every pair now within the cutoff is among the stored candidates (the skin's promise)
    for i, s in enumerate(brute_neighbours(moved, CUT, LO, HI, ALL)):
        assert s <= sets0[i]

    # reuse=True: a decision taken outside, kept even after a large move
    far = moved.copy()
    far[0] += 0.6 * SKIN
    _, _, data = update(vl, g, n, {"pos": device_pos(be, far), "vel": dvel2}, reuse=True)
    assert vl.stats()["builds"] == 1
    np.testing.assert_array_equal(be.to_host(data[0])[:, :n], far.T[:, own])
    # reuse=None after that move: rebuilt, exact for the new positions
    lists, order, data = update(vl, g, n, {"pos": device_pos(be, far), "vel": dvel2})
    assert vl.stats()["builds"] == 2
    assert_sets_equal(stored_sets(be, vl, g, lists, order, n), brute_neighbours(far, REACH, LO, HI, ALL))
    # reuse=False: rebuilt even though nothing moved
    update(vl, g, n, {"pos": device_pos(be, far), "vel": dvel2}, reuse=False)
    assert vl.stats()["builds"] == 3 and vl.stats()["passes"] == 5


# -- 5. boids: the list against the 27-cell loop, and CPU against CUDA -------------------------------

STEPS = 30


def flock(n, skin, side, height):
    """A Reynolds flock (the ``flock`` scene's rules, one sphere obstacle) at ``n`` boids in
    float64: box ``side`` x ``side`` x ``height``, periodic in x and y, walled in z."""
    h, z = 0.5 * side, 0.5 * height
    ov = [f"particles.count={n}", f"box.lo=[{-h}, {-h}, {-z}]", f"box.hi=[{h}, {h}, {z}]",
          "boids.spheres=[[0.0, 0.0, 0.0, 1.0]]", "scene.precision='float64'", f"boids.skin={skin}"]
    return ps.load_scene("flock", ov)


def flock_size(backend):
    # cpu: 300 boids at the flock scene's density (0.15 per unit volume); the CUDA simulator
    # runs every thread in Python: 40 boids in a smaller box
    if backend == "cuda" and simulated():
        return 40, 8.0, 6.0
    return 300, 14.0, 10.0


def run_flock(backend, n, skin, side, height, steps=STEPS):
    sim = BoidsSimulation(flock(n, skin, side, height), backend=backend)
    sim.step(steps)
    return sim, sim.state.to_host(("pos", "vel", "force"))


def assert_close(a, b, rtol=1e-8, what=""):
    for k in ("pos", "vel"):
        scale = np.abs(b[k]).max()
        np.testing.assert_allclose(a[k], b[k], rtol=rtol, atol=rtol * scale, err_msg=f"{what} {k}")


_FLOCKS = {}


def flock_run(backend, skin):
    """Runs shared by the tests below (each is STEPS steps of the same scene)."""
    key = (backend, skin)
    if key not in _FLOCKS:
        n, side, height = flock_size(backend)
        _FLOCKS[key] = run_flock(backend, n, skin, side, height)
    return _FLOCKS[key]


def test_boids_list_equals_grid_loop(backend):
    n, side, height = flock_size(backend)
    cutoff = 2.5  # the flock scene's largest rule radius
    plain, h0 = flock_run(backend, 0.0)
    listed, h1 = flock_run(backend, 0.3 * cutoff)
    assert plain.nlist is None and plain.grid.cutoff == pytest.approx(cutoff)
    assert listed.nlist is not None and listed.grid.cutoff == pytest.approx(1.3 * cutoff)
    st = listed.nlist.stats()
    assert st["passes"] == STEPS
    assert 2 <= st["builds"] < STEPS, st   # rebuilt during the run, but not at every step
    assert st["max_candidates"] > 0
    # the flock moved (so the comparison is not of a frozen state)
    h_init = BoidsSimulation(flock(n, 0.0, side, height), backend=backend).state.to_host(("pos",))
    assert np.abs(h0["pos"] - h_init["pos"]).max() > 0.5 * 0.3 * cutoff
    assert_close(h1, h0, what="list vs 27-cell loop")


def test_boids_default_skin_uses_list():
    """No [boids] skin: a list with 0.2 x the largest rule radius (2.5); skin = 0: none."""
    sc = ps.load_scene("flock", ["particles.count=20", "box.lo=[-4.0, -4.0, -3.0]", "box.hi=[4.0, 4.0, 3.0]",
                                 "boids.spheres=[[0.0, 0.0, 0.0, 1.0]]"])
    sim = BoidsSimulation(sc, backend="cpu")
    assert sim.nlist is not None and sim.nlist.skin == pytest.approx(0.2 * 2.5)
    assert sim.grid.cutoff == pytest.approx(1.2 * 2.5)
    assert BoidsSimulation(flock(20, 0.0, 8.0, 6.0), backend="cpu").nlist is None


def test_list_rejects_a_short_grid_and_no_skin(backend):
    be = get_backend(backend)
    with pytest.raises(ValueError, match="skin"):
        VerletList(be, "float64", CUT, 0.0)
    pos = make_positions("random", 20, np.random.default_rng(1), NONE)
    g = UniformGrid(be, lambda b: be.kernel_set("float64", b), LO, HI, CUT, NONE, "sort", "linear",
                    np.float64, 20)
    vl = VerletList(be, "float64", CUT, SKIN)
    with pytest.raises(ValueError, match="cutoff"):   # the grid's cells are narrower than cutoff + skin
        vl.update(g, 20, {"pos": device_pos(be, pos)})
    assert vl.stats()["builds"] == 0


@pytest.mark.skipif(not cuda_available(), reason="no CUDA GPU and NUMBA_ENABLE_CUDASIM is not set")
def test_boids_list_cpu_equals_cuda():
    skin = 0.3 * 2.5
    n, side, height = flock_size("cuda")
    out = {}
    for be in ("cpu", "cuda"):
        # the CUDA run is the one test_boids_list_equals_grid_loop made, where it ran first
        sim, h = flock_run("cuda", skin) if be == "cuda" else run_flock("cpu", n, skin, side, height)
        assert sim.nlist is not None and 2 <= sim.nlist.stats()["builds"] < STEPS
        out[be] = (h, sim.nlist.stats()["builds"])
    assert out["cpu"][1] == out["cuda"][1]
    assert_close(out["cuda"][0], out["cpu"][0], what="cuda vs cpu")


def test_boids_list_pass_equals_grid_pass_every_step():
    """On the same state at every step of a 160-step flock, the steering from the Verlet list
    equals the steering from a fresh 27-cell pass (cutoff-wide cells, no skin): no pair is
    ever missed between builds or at a build. (Trajectories cannot be compared this long:
    the rules' hard radii turn round-off into O(1e-3) differences after ~130 steps.)"""
    from particlesim.grid import UniformGrid
    from particlesim.scene import load_scene
    from particlesim.simulation import make_simulation
    ov = ["particles.count=300", "scene.precision='float64'", "box.lo=[-8.0, -8.0, -4.0]",
          "box.hi=[8.0, 8.0, 4.0]", "boids.spheres=[[0.0, 0.0, 0.0, 2.0], [5.0, -5.0, 1.0, 1.5]]"]
    sim = make_simulation(load_scene("flock", ov))
    assert sim.nlist is not None and sim.grid.x_split == 2
    box = sim.scene["box"]
    plain = UniformGrid(sim.be, sim.kernel_set, box["lo"], box["hi"], sim.cutoff, [True, True, False],
                        "sort", "linear", sim.dtype, sim.state.n)
    worst = 0.0
    for _ in range(160):
        st = sim.state
        sim.compute_forces()
        f_list = st["force"][:, :st.n].copy()
        table, order, data = plain.build(st.n, sim._grid_arrays())
        plain.ks.launch("k_boids_steer", st.n, plain.gp, plain.gi, table, order, data, sim.mp, sim.bp, sim.bi,
                        sim.spheres, sim.planes, sim.path, st["waypoint"], st["inv_mass"], st["radius"],
                        st["force"])
        worst = max(worst, float(np.abs(f_list - st["force"][:, :st.n]).max()))
        sim.step(1)
    assert worst < 1e-10, f"list and grid steering differ by {worst}"
    assert 5 <= sim.nlist.builds < 160


def test_scene_errors_name_the_key():
    """A skin the model cannot take is one SceneError naming [boids] skin."""
    from particlesim.models.boids import BoidsSimulation
    from particlesim.scene import SceneError, load_scene
    with pytest.raises(SceneError, match=r"boids.*skin.*Vicsek"):
        BoidsSimulation(load_scene("vicsek", ["boids.skin=0.2"]))
    # flock: a 40 m periodic box, radius 2.5: a reach of 20.5 is more than half the box
    with pytest.raises(SceneError, match=r"boids.*skin.*half of every periodic box length"):
        BoidsSimulation(load_scene("flock", ["boids.skin=18.0"]))


@pytest.mark.parametrize("build", ["sort", "atomic"])
def test_dem_contacts_through_the_list_equal_the_grid_loop(build):
    """The cube scene (float64) with a contact Verlet list follows the plain 27-cell run to
    round-off, and keeps its list for many steps (the spheres move little per step)."""
    from particlesim.scene import load_scene
    from particlesim.simulation import Simulation
    ov = ["particles.count=512", "scene.precision='float64'", f"collisions.grid='{build}'"]
    plain = Simulation(load_scene("cube", ov + ["collisions.skin=0"]))
    listed = Simulation(load_scene("cube", ov + ["collisions.skin=0.004"]))
    assert plain.nlist is None and listed.nlist is not None
    plain.step(300)
    listed.step(300)
    a, b = plain.host_state(("pos", "vel")), listed.host_state(("pos", "vel"))
    np.testing.assert_allclose(b["pos"], a["pos"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(b["vel"], a["vel"], rtol=0, atol=1e-12 * max(1.0, np.abs(a["vel"]).max()))
    assert 1 <= listed.nlist.builds < 100
    listed.compute_forces()   # the state the last step ended on: the spheres are in contact
    assert np.count_nonzero(np.abs(listed.state["force"][:, :listed.state.n]).sum(axis=0)) > 400


@pytest.mark.parametrize("model", ["boids", "dem"])
def test_resume_is_bitwise_with_a_verlet_list(tmp_path, model):
    """A run resumed from a checkpoint equals, bit for bit, both the run that wrote it and a run
    that wrote none: the checkpoint holds the positions of the list's last build, and the resumed
    run rebuilds that same list (same grid order, same sums) before its first step."""
    from particlesim.scene import load_scene
    from particlesim.simulation import Simulation, make_simulation
    if model == "boids":
        ov = ["particles.count=300", "scene.precision='float64'", "box.lo=[-8.0, -8.0, -4.0]",
              "box.hi=[8.0, 8.0, 4.0]", "boids.spheres=[[0.0, 0.0, 0.0, 2.0]]"]
        sc, k, m = load_scene("flock", ov), 23, 37
    else:
        sc, k, m = load_scene("cube", ["particles.count=512", "scene.precision='float64'",
                                       "collisions.skin=0.004"]), 61, 90
    # checkpoint two steps after a build, while the list still has a long life ahead: a resumed
    # run that built a new list there would sum in another order
    plain = make_simulation(sc)
    built = []
    for step in range(1, k + m + 1):
        b = plain.nlist.builds
        plain.step(1)
        if plain.nlist.builds > b:
            built.append(step)
    k = next(s for s in built if s >= 10) + 2
    assert all(not (k < s <= k + 3) for s in built)
    plain = make_simulation(sc)
    plain.step(k + m)
    writer = make_simulation(sc)
    writer.step(k)
    ck = tmp_path / "run.ckpt.h5"
    writer.save_checkpoint(str(ck))
    writer.step(m)
    resumed = Simulation.from_checkpoint(str(ck))
    assert resumed.nlist is not None
    resumed.step(m)
    want = plain.host_state(("pos", "vel"))
    for other in (writer, resumed):
        got = other.host_state(("pos", "vel"))
        assert np.array_equal(got["pos"], want["pos"]) and np.array_equal(got["vel"], want["vel"])
    assert 1 <= plain.nlist.builds < k + m


HALF_BOXES = {"periodic": "periodic", "walls": "reflect", "mixed": ["reflect", "periodic", "reflect"]}


@pytest.mark.parametrize("box", sorted(HALF_BOXES))
def test_dem_half_list_holds_each_pair_once(box):
    """The half list's pairs against an O(N^2) reference at the build: every pair of entries
    within cutoff + skin exactly once. Walls: built from the cells ahead (``forward_sum``); a
    periodic axis: the 27-cell scan and its cyclic rule."""
    from particlesim.models.dem import DEMModel
    from particlesim.scene import validate
    raw = {"scene": {"dt": 2e-3, "precision": "float64", "seed": 5, "max_dt_fraction": 1.0},
           "box": {"lo": [0, 0, 0], "hi": [1, 0.8, 0.9], "boundary": HALF_BOXES[box]},
           "particles": {"count": 1500, "init": "random", "radius": 0.025, "mass": 1.0},
           "collisions": {"stiffness": 500.0, "damping": 0.5, "skin": 0.015}}
    sim = DEMModel(validate(raw, "<pairs>"))
    nl = sim.nlist
    lists, order, data = nl.update(sim.grid, sim.n, sim._grid_arrays(), None, False)
    assert nl.is_half and nl._forward(sim.grid) == (box == "walls")
    pos = sim.be.to_host(data[0])[:, :sim.n].T
    nbr, cnt = sim.be.to_host(lists[0]), sim.be.to_host(lists[1])[:sim.n]
    got = [(k, int(j)) for k in range(sim.n) for j in nbr[k, :cnt[k]]]
    assert len(got) == len(set(frozenset(p) for p in got))      # no pair twice
    d = pos[:, None, :] - pos[None, :, :]
    ext = np.array([1.0, 0.8, 0.9])
    periodic = np.array([b == "periodic" for b in sim.scene["box"]["boundary"]])
    d[..., periodic] -= ext[periodic] * np.round(d[..., periodic] / ext[periodic])
    r = np.sqrt((d * d).sum(-1))
    reach = nl.cutoff + nl.skin
    want = {frozenset((int(a), int(b))) for a, b in zip(*np.nonzero(np.triu(r < reach, 1)))}
    assert want and set(frozenset(p) for p in got) == want
    if box == "walls":
        assert all(j > k for k, j in got)                      # each pair from its earlier entry


@pytest.mark.parametrize("box", sorted(HALF_BOXES))
def test_dem_half_list_equals_full_list(box):
    """The half Verlet list (each contact once, Newton's third law, the coloured pass) against the
    full list, float64, on a gas (periodic: pairs across every wrap; walls: the list built from the
    cells ahead) with shear and attraction: the forces, contact energy and largest overlap at each
    checked step, and the trajectory, to 1e-12."""
    from particlesim.models.dem import DEMModel
    from particlesim.scene import validate
    raw = {"scene": {"dt": 2e-3, "precision": "float64", "integrator": "velocity-verlet", "seed": 4,
                     "max_dt_fraction": 1.0},
           "box": {"lo": [0, 0, 0], "hi": [1, 1, 1], "boundary": HALF_BOXES[box]},
           "particles": {"count": 900, "init": "random", "radius": 0.03, "mass": 1.0},
           "collisions": {"stiffness": 500.0, "damping": 0.5, "shear": 0.3, "attraction": 0.1, "skin": 0.01}}
    half, full = DEMModel(validate(raw, "<gas>")), DEMModel(validate(raw, "<gas>"))
    full.nlist.half = False
    v = np.random.default_rng(0).normal(0, 1, (half.n, 3))
    for sim in (half, full):   # in motion: the spheres collide within the first steps
        sim.state.set(sim.n, **{**sim.state.to_host(["pos", "radius", "inv_mass", "id"]),
                                "vel": v, "force": np.zeros((sim.n, 3))})
        sim.nlist.invalidate()
        sim.compute_forces()
        sim.step(10)
    for _ in range(4):
        assert half.nlist.is_half and not full.nlist.is_half
        fh, ff = half.host_state(("force",))["force"], full.host_state(("force",))["force"]
        assert np.abs(ff).max() > 0
        np.testing.assert_allclose(fh, ff, rtol=0, atol=1e-12 * np.abs(ff).max())
        eh, ef = half.contact_energy(), full.contact_energy()
        assert ef > 0 and abs(eh - ef) <= 1e-12 * ef
        assert half.max_overlap() == pytest.approx(full.max_overlap(), rel=1e-12, abs=0)
        half.step(10)
        full.step(10)
    assert half.nlist.blocks >= 2 and half.nlist.builds >= 2   # the coloured pass, rebuilt lists
    assert half.nlist.stats()["mean_candidates"] == pytest.approx(full.nlist.stats()["mean_candidates"] / 2,
                                                                  rel=0.05)
    a, b = half.host_state(("pos", "vel")), full.host_state(("pos", "vel"))
    np.testing.assert_allclose(a["pos"], b["pos"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(a["vel"], b["vel"], rtol=0, atol=1e-12 * np.abs(b["vel"]).max())


def test_dem_auto_skin_choice():
    """``[collisions] skin = "auto"`` (the default): a half list of AUTO_SKIN_FRACTION x the contact distance on
    the CPU; none when the start's fastest sphere would rebuild it every step or two, with
    ``[[pour]]`` births, or explicitly off (0)."""
    from particlesim.models.dem.model import AUTO_SKIN_FRACTION
    from particlesim.scene import load_scene
    from particlesim.simulation import Simulation
    ov = ["particles.count=64"]
    sim = Simulation(load_scene("cube", ov))
    r = sim._radius
    assert sim.nlist is not None and sim.nlist.skin == pytest.approx(AUTO_SKIN_FRACTION * 2 * r)
    assert sim.nlist.half and sim.skin_choice.startswith("auto: ")
    # a start whose fastest sphere moves half the skin per step: no list
    fast = 0.5 * AUTO_SKIN_FRACTION * 2 * r / 0.04
    vel = [[fast, 0.0, 0.0]] + [[0.0, 0.0, 0.0]] * 63
    sim = Simulation(load_scene("cube", ov + [f"particles.velocities={vel}"]))
    assert sim.nlist is None and "fastest sphere" in sim.skin_choice
    assert Simulation(load_scene("cube", ov + ["collisions.skin=0"])).nlist is None
    assert Simulation(load_scene("pour_spheres")).nlist is None
