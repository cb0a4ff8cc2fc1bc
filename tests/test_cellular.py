"""Cellular growth (Klemmt): the rules on hand-made configurations, the k-nearest query,
division of boundary cells only, ids, flatness, spacing after relaxation, and the same cell
counts on CPU and CUDA and for 1 and 2 threads; the nutrient rule (Lomas): a conservative
exchange, the sources, division gated by the threshold with the nutrient split in halves.

Sizes are small for the test budget: at most a few hundred cells (the CUDA simulator: 12
cells, 12 steps)."""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

import particlesim as ps
from particlesim.models.cellular import CellularModel
from particlesim.scene import SceneError, validate

D = 1.0


def scene(cellular, box=5.0, dt=0.1, seed=3, name="<cellular test>", nutrient=None):
    raw = {"scene": {"model": "cellular", "dt": dt, "precision": "float64", "seed": seed},
           "box": {"lo": [-box, -box, -box], "hi": [box, box, box]},
           "cellular": {"distance": D, **cellular}}
    if nutrient is not None:
        raw["nutrient"] = nutrient
    return validate(raw, name)


def nutrient(**kw):
    """A ``[nutrient]`` section: the rule on, every term off unless given."""
    return {"enabled": True, "source_rate": 0.0, "diffusion": 0.0, "consumption": 0.0, "threshold": 1e9, **kw}


def explicit(positions, **kw):
    base = {"init": "explicit", "positions": [list(map(float, p)) for p in positions], "cooldown": 0.0}
    base.update(kw)
    return base


def rules(sim):
    """One neighbour pass: (rule velocity (n, 3), neighbour count (n,)) in state (= id) order."""
    sim.neighbour_pass()
    h = sim.state.to_host(("vel", "cell_nbr", "id"))
    assert np.array_equal(h["id"], np.arange(len(h["id"])))
    return h["vel"], h["cell_nbr"]


@pytest.mark.parametrize("r, weight_key, sign", [(0.6, "repel_weight", -1), (1.3, "attract_weight", 1),
                                                  (1.6, None, 0)])
def test_repel_attract_sign_and_magnitude(backend, r, weight_key, sign):
    """Two cells r apart: repelled below d, attracted out to the attract radius (1.5 d), each at
    its own weight, w |r - d| / d along the line; nothing beyond."""
    sc = scene(explicit([[0, 0, 0], [r, 0, 0]], repel_weight=2.0, attract_weight=0.5, planarity_weight=0.0,
                        neighbour_radius=1.7))
    v, nbr = rules(CellularModel(sc, backend=backend))
    w = {"repel_weight": 2.0, "attract_weight": 0.5, None: 0.0}[weight_key]
    expect = sign * w * abs(r - D) / D
    np.testing.assert_allclose(v[0], [expect, 0, 0], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(v[1], [-expect, 0, 0], rtol=1e-12, atol=1e-15)
    assert nbr.tolist() == [1, 1]


TRIANGLE = [[0.9, 0.0, 0.0], [-0.45, 0.78, 0.0], [-0.45, -0.78, 0.0]]


@pytest.mark.parametrize("tilt", [0.0, 0.4])
def test_planarity_points_to_the_plane_and_vanishes_on_it(backend, tilt):
    """A cell above the plane of its 3 nearest neighbours is pulled straight toward it,
    w_plan h / d (h its height over the plane); on the plane the pull is zero."""
    c, s = math.cos(tilt), math.sin(tilt)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])   # tilts the plane about y
    nrm = rot @ np.array([0.0, 0.0, 1.0])
    base = np.array(TRIANGLE) @ rot.T
    for h in (0.3, -0.2, 0.0):
        pos = np.vstack([base, h * nrm])
        sc = scene(explicit(pos, repel_weight=0.0, attract_weight=0.0, planarity_weight=1.5))
        v, _ = rules(CellularModel(sc, backend=backend))
        np.testing.assert_allclose(v[3], -1.5 * h / D * nrm, rtol=1e-10, atol=1e-14)
        if h:
            assert np.dot(v[3], nrm) * h < 0   # toward the plane


def test_nearest_three():
    """The k-nearest query (k = 3): the 3 nearest ids, ties by the smaller id, -1 when short."""
    pos = [[0, 0, 0], [1.2, 0, 0], [0, 0.5, 0], [0, 0, -0.9], [0.8, 0, 0], [-0.8, 0, 0], [3, 3, 3]]
    sim = CellularModel(scene(explicit(pos, planarity_weight=0.0)))
    near = sim.nearest3()
    assert near[0].tolist() == [2, 4, 5]        # 4 and 5 tie at 0.8: both kept, 3 (0.9) is out
    assert near[6].tolist() == [-1, -1, -1]


def hexagon(center, d=D):
    c = np.asarray(center, float)
    return [c] + [c + d * np.array([math.cos(a), math.sin(a), 0.0]) for a in np.arange(6) * math.pi / 3]


def test_only_boundary_cells_divide(backend):
    """Only cells with 2 or 3 neighbours divide: the 6 rim cells of a hexagon (3 each), not its
    centre (6); the middle of a line of 3, not its ends (1); not a lone pair, not a lone cell.
    Daughters sit d/2 outward, with ids handed out in the parents' id order."""
    pos = (hexagon([0, 0, 0]) + [np.array([3.0, 3.0, 0.0]), np.array([4.0, 3.0, 0.0])]
           + [np.array([-3.0, 3.0, 0.0]), np.array([-3.0, -3.0, 0.0])]
           + [np.array([x, -3.0, 0.0]) for x in (2.0, 3.0, 4.0)])
    n0 = len(pos)
    sc = scene(explicit(pos, division_rate=1e6, planarity_weight=0.0, neighbour_radius=1.2, max_cells=100))
    sim = CellularModel(sc, backend=backend)
    sim.step(1)
    h = sim.state.to_host(("pos", "id", "cell_gen"))
    parents = np.nonzero(h["cell_gen"][:n0] == 1)[0]
    assert parents.tolist() == [1, 2, 3, 4, 5, 6, 12]
    assert sim.n == n0 + len(parents)
    assert h["id"].tolist() == list(range(sim.n))
    for k, p in enumerate(parents):
        off = h["pos"][n0 + k] - h["pos"][p]
        assert math.isclose(np.linalg.norm(off), D / 2, rel_tol=1e-9)
        if p <= 6:  # radially outward from the hexagon
            out = h["pos"][p] - h["pos"][0]
            assert np.dot(off, out) / (np.linalg.norm(off) * np.linalg.norm(out)) > 0.99


def test_maximum_count_keeps_the_first_parents():
    pos = hexagon([0, 0, 0])
    sc = scene(explicit(pos, division_rate=1e6, planarity_weight=0.0, neighbour_radius=1.2, max_cells=10))
    sim = CellularModel(sc)
    sim.step(1)
    gen = sim.state.to_host(("cell_gen",))["cell_gen"]
    assert sim.n == 10 and sim.next_id == 10
    assert np.nonzero(gen[:7])[0].tolist() == [1, 2, 3]
    sim.step(3)
    assert sim.n == 10


def sheet(n_radius=2.5, dt=0.02, **kw):
    base = {"init": "disc", "init_radius": n_radius, "jitter": 0.05, "cooldown": 0.5, "division_rate": 2.0,
            "max_cells": 400}
    base.update(kw)
    return scene(base, box=20.0, dt=dt)


def test_flat_sheet_stays_flat():
    """A disc of 37 cells, flat to 5e-6 d, grows (x 2) under strong planarity and stays flat:
    out-of-plane RMS under 1e-3 d at every check; without planarity the same growth buckles
    it (RMS over 10 times larger at the end)."""
    rms = {}
    for w in (5.0, 0.0):
        sim = CellularModel(sheet(3.0, normal_jitter=5e-6, planarity_weight=w))
        n0 = sim.n
        for _ in range(6):
            sim.step(100)
            z = sim.state.to_host(("pos",))["pos"][:, 2]
            rms[w] = np.sqrt(np.mean((z - z.mean()) ** 2))
            if w:
                assert rms[w] < 1e-3 * D
        assert sim.n > 2 * n0
    assert rms[0.0] > 10 * rms[5.0]


def min_distance(p):
    d2 = np.sum((p[:, None, :] - p[None, :, :]) ** 2, axis=2)
    np.fill_diagonal(d2, np.inf)
    return math.sqrt(d2.min())


def test_spacing_after_relaxation():
    """Grown to the maximum count, then relaxed (no more divisions): no two cells closer than
    0.85 d, though daughters are born d/2 from their parents (repulsion 8 times the attraction;
    at 2 times, the planarity pull presses the folds of the sheet to about 0.45 d)."""
    sim = CellularModel(sheet(3.0, dt=0.1, normal_jitter=0.01, planarity_weight=0.5, max_cells=120,
                              repel_weight=4.0, attract_weight=0.5))
    while sim.n < 120:
        sim.step(50)
        assert sim.step_count < 2000
    sim.step(300)
    assert min_distance(sim.state.to_host(("pos",))["pos"]) > 0.85 * D


def line(count=12, nut=None, **kw):
    base = {"init": "ring", "init_count": count, "dims": 2, "jitter": 0.05, "cooldown": 0.3,
            "division_rate": 3.0, "max_cells": 10000, "planarity_weight": 0.0}
    base.update(kw)
    return scene(base, box=30.0, dt=0.05, nutrient=nut)


def history(sim, steps):
    counts = []
    for _ in range(steps):
        sim.step(1)
        counts.append(sim.n)
    return counts


@pytest.mark.parametrize("fed", [False, True])
def test_counts_cpu_equal_cuda(fed):
    """The same counts and ids on CPU and the CUDA simulator; with the nutrient rule (a light
    from +y, exchange, consumption, a threshold) the same amounts too."""
    from devices import cuda_available
    if not cuda_available():
        pytest.skip("no CUDA GPU and NUMBA_ENABLE_CUDASIM is not set")
    nut = nutrient(initial=0.05, source="light", light_direction=[0.0, 1.0, 0.0], source_rate=2.0, diffusion=0.5,
                   consumption=0.1, threshold=0.06) if fed else None
    sims = [CellularModel(line(12, nut, cooldown=0.1), backend=b) for b in ("cpu", "cuda")]
    # the simulator runs each launch as Python: 6 steps with the nutrient, enough to divide
    counts = [history(s, 6 if fed else 12) for s in sims]
    assert counts[0] == counts[1] and counts[0][-1] > 12
    ids = [s.state.to_host(("id",))["id"] for s in sims]
    assert np.array_equal(ids[0], ids[1])
    if fed:
        c = [s.state.to_host(("cell_nut",))["cell_nut"] for s in sims]
        np.testing.assert_allclose(c[0], c[1], rtol=1e-12, atol=1e-14)


THREADS_SCRIPT = """
import json, numpy as np, numba
import particlesim as ps
from particlesim.models.cellular import CellularModel
sc = ps.load_scene(%r)
sim = CellularModel(sc)
counts = []
for _ in range(8):
    sim.step(5)
    counts.append(sim.n)
h = sim.state.to_host(("pos", "id"))
print(json.dumps({"threads": numba.get_num_threads(), "counts": counts, "ids": h["id"].tolist(),
                  "pos": h["pos"].tolist()}))
"""


def test_counts_one_and_two_threads(tmp_path):
    """The same cells (counts over time, ids, positions bit for bit) with 1 and 2 numba threads."""
    path = tmp_path / "line.toml"
    path.write_text(line(16, cooldown=0.1, division_rate=10.0).text)
    out = []
    for t in (1, 2):
        env = dict(os.environ, NUMBA_NUM_THREADS=str(t))
        env.pop("NUMBA_ENABLE_CUDASIM", None)
        r = subprocess.run([sys.executable, "-c", THREADS_SCRIPT % str(path)], env=env, capture_output=True,
                           text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        out.append(json.loads(r.stdout.strip().splitlines()[-1]))
    assert [o["threads"] for o in out] == [1, 2]
    assert out[0]["counts"] == out[1]["counts"] and out[0]["counts"][-1] > 2 * 16
    assert out[0]["ids"] == out[1]["ids"]
    assert out[0]["pos"] == out[1]["pos"]


def test_ids_unique_after_many_generations():
    """A closed line keeps dividing for 100 generations of its deepest lineage: the ids are
    the counter's 0 .. n-1, each once."""
    sim = CellularModel(line(8, cooldown=0.05, division_rate=20.0, repel_weight=2.0, max_cells=100000))
    while sim.state.to_host(("cell_gen",))["cell_gen"].max() < 100:
        sim.step(20)
        assert sim.step_count < 4000
    ids = sim.state.to_host(("id",))["id"]
    assert np.array_equal(np.sort(ids), np.arange(sim.n)) and sim.next_id == sim.n


def test_scene_errors_name_the_key():
    with pytest.raises(SceneError, match=r"<bad>: \[cellular\] attract_radius: must exceed distance"):
        scene({"attract_radius": 0.9}, name="<bad>")
    with pytest.raises(SceneError, match=r"\[cellular\] max_neighbours: must be >= min_neighbours"):
        scene({"min_neighbours": 4, "max_neighbours": 3})
    with pytest.raises(SceneError, match=r"\[cellular\] dims: must be 2 or 3"):
        scene({"dims": 4})
    with pytest.raises(SceneError, match=r"\[cellular\] positions: is required"):
        scene({"init": "explicit"})
    with pytest.raises(SceneError, match=r"\[cellular\] init_radius: cell .* lies outside the box"):
        scene({"init_radius": 8.0})


def test_nutrient_scene_errors_name_the_key():
    with pytest.raises(SceneError, match=r"\[nutrient\] diffusion: diffusion \* dt must be at most 0.05"):
        scene({}, dt=0.1, nutrient=nutrient(diffusion=1.0))
    with pytest.raises(SceneError, match=r"\[nutrient\] consumption: consumption \* dt must be at most 1"):
        scene({}, dt=0.1, nutrient=nutrient(consumption=20.0))
    with pytest.raises(SceneError, match=r"\[nutrient\] light_direction: must not be zero"):
        scene({}, nutrient=nutrient(source="light", light_direction=[0.0, 0.0, 0.0]))
    with pytest.raises(SceneError, match=r"\[nutrient\] source: "):
        scene({}, nutrient=nutrient(source="sun"))


@pytest.mark.parametrize("name", ["cellular_sheet", "cellular_line", "cellular_nutrient"])
def test_builtin_scenes_load(name):
    sc = ps.load_scene(name)
    assert sc["scene"]["model"] == "cellular"


@pytest.mark.parametrize("fed", [False, True])
def test_checkpoint_resume_continues_bitwise(tmp_path, fed):
    """A resumed run keeps the id counter and every cell (with the nutrient rule, its amounts):
    the same cells as the unbroken run."""
    from particlesim.engine import Engine
    nut = nutrient(initial=0.1, source_rate=1.0, diffusion=0.5, threshold=0.1) if fed else None
    a = CellularModel(line(16, nut, cooldown=0.1, division_rate=10.0))
    a.step(20)
    a.save_checkpoint(str(tmp_path / "ck.h5"))
    b = Engine.from_checkpoint(str(tmp_path / "ck.h5"))
    assert b.next_id == a.next_id
    a.step(30)
    b.step(30)
    names = ("pos", "id", "cell_gen", "cell_born") + (("cell_nut",) if fed else ())
    ha, hb = a.state.to_host(names), b.state.to_host(names)
    assert a.n == b.n > 48
    for k in names:
        assert np.array_equal(ha[k], hb[k]), k


# -- the nutrient rule (Lomas) ---------------------------------------------------------------------

def hexagon_and_line():
    """A hexagon (centre 0, rim 1..6, 1 d apart) and a line of 3 cells (7..9) apart from it."""
    return hexagon([0, 0, 0]) + [np.array([x, -3.0, 0.0]) for x in (2.0, 3.0, 4.0)]


def within(pos, r):
    p = np.asarray(pos, float)
    d2 = np.sum((p[:, None, :] - p[None, :, :]) ** 2, axis=2)
    np.fill_diagonal(d2, np.inf)
    return d2 < r * r


def test_nutrient_off_adds_nothing():
    """Without ``[nutrient]`` the run stores no nutrient, writes none and reports none."""
    sim = CellularModel(scene(explicit(hexagon([0, 0, 0]), planarity_weight=0.0)))
    assert "cell_nut" not in sim.state.names and "cell_lap" not in sim.state.names
    assert "cell_nut" not in sim.frame_names and "total_nutrient" not in sim.observables()


def test_nutrient_exchange_is_conservative():
    """The pass's exchange sum of each cell is sum_j (c_j - c_k) over its neighbours within the
    neighbour radius (by hand); what one cell gains the other loses, so over 10 steps of
    exchange alone the total stays at its start (to 1e-12) while the amounts even out. (On
    CUDA: test_counts_cpu_equal_cuda[True], the same amounts as the CPU's.)"""
    pos = hexagon_and_line()
    c0 = np.array([3.0, 0.0, 1.0, 0.0, 2.0, 0.5, 0.0, 4.0, 0.0, 1.0])
    sc = scene(explicit(pos, planarity_weight=0.0, neighbour_radius=1.2, division_rate=0.0),
               nutrient=nutrient(diffusion=0.4))
    sim = CellularModel(sc)
    sim.state.set(sim.n, cell_nut=c0)
    sim.neighbour_pass()
    lap = sim.state.to_host(("cell_lap",))["cell_lap"]
    nb = within(pos, 1.2)
    np.testing.assert_allclose(lap, [np.sum(c0[nb[k]] - c0[k]) for k in range(len(pos))], rtol=0, atol=1e-12)
    sim.step(10)
    c = sim.state.to_host(("cell_nut",))["cell_nut"]
    assert abs(c.sum() - c0.sum()) < 1e-12 * c0.sum()
    assert np.ptp(c[:7]) < 0.5 * np.ptp(c0[:7]) and np.ptp(c[7:]) < 0.5 * np.ptp(c0[7:])
    assert c.min() >= 0


def test_nutrient_sources_and_consumption():
    """One step changes the total by dt (sources - consumption c) exactly as stated (the
    exchange adds nothing): a constant rate for every cell; with the light source from +x only
    the cells whose open side (offset from their neighbours' centroid) faces +x are fed,
    ``rate clamp(u . x / (d / 2), 0, 1)``: the rim cells 1, 2 and 6 of the hexagon and the +x
    end of the line (9), not the hexagon's centre nor the line's middle (offset 0), nor the -x
    side."""
    pos = hexagon_and_line()
    c0 = np.linspace(0.2, 2.0, len(pos))
    dt = 0.1
    sim = CellularModel(scene(explicit(pos, planarity_weight=0.0, neighbour_radius=1.2, division_rate=0.0), dt=dt,
                              nutrient=nutrient(source_rate=0.5, diffusion=0.3, consumption=0.2)))
    sim.state.set(sim.n, cell_nut=c0)
    sim.step(1)
    expect = c0.sum() + dt * (0.5 * len(pos) - 0.2 * c0.sum())
    assert math.isclose(sim.total_nutrient(), expect, rel_tol=1e-13)
    lit = CellularModel(scene(explicit(pos, planarity_weight=0.0, neighbour_radius=1.2, division_rate=0.0), dt=dt,
                              nutrient=nutrient(source="light", light_direction=[2.0, 0.0, 0.0], source_rate=0.5)))
    lit.state.set(lit.n, cell_nut=c0)
    lit.step(1)
    h = lit.state.to_host(("cell_nut", "cell_out"))
    gain = h["cell_nut"] - c0
    np.testing.assert_allclose(gain, dt * 0.5 * np.clip(h["cell_out"][:, 0] / (0.5 * D), 0, 1), rtol=1e-12,
                               atol=1e-15)
    assert np.nonzero(gain > 1e-3)[0].tolist() == [1, 2, 6, 9]


def test_division_needs_the_threshold_and_splits_the_nutrient(backend):
    """Of the hexagon's ready rim cells only those with at least the threshold divide; parent
    and daughter each keep half of the parent's nutrient, so division leaves the total as it
    was. Frames carry the amounts as ``nutrient`` and colour by them."""
    c0 = np.array([3.0, 1.5, 0.5, 1.5, 0.5, 1.0, 0.5])
    sc = scene(explicit(hexagon([0, 0, 0]), division_rate=1e6, planarity_weight=0.0, neighbour_radius=1.2,
                        max_cells=100), nutrient=nutrient(threshold=1.0))
    sim = CellularModel(sc, backend=backend)
    sim.state.set(sim.n, cell_nut=c0)
    sim.step(1)
    h = sim.state.to_host(("cell_nut", "cell_gen", "id"))
    assert np.nonzero(h["cell_gen"][:7])[0].tolist() == [1, 3, 5]
    assert sim.n == 10 and h["id"].tolist() == list(range(10))
    np.testing.assert_array_equal(h["cell_nut"], [3.0, 0.75, 0.5, 0.75, 0.5, 0.5, 0.5, 0.75, 0.75, 0.5])
    assert sim.total_nutrient() == c0.sum()
    fr = sim.frame_extra(sim.host_state(sim.frame_names))
    assert np.array_equal(fr["nutrient"], h["cell_nut"]) and fr["color"].shape == (10, 3)
    assert np.argmax(fr["color"][:, 0]) == 0        # the most nutrient: the red end of the ramp
