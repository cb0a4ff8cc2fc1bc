"""DEM insertion without overlap: random sequential starts, FCC sites at 60 % packing, the
overlap warning of a start, and the ``[[pour]]`` emitter (tests/mpi/test_mpi_insertion.py:
the pour under MPI). References are brute-force O(N^2) distances."""
import math
import warnings

import numpy as np
import pytest

import particlesim as ps
from particlesim.models.dem import insertion as I
from particlesim.models.particles import initial_particles
from particlesim.scene import SceneError


def pair_distances(pos, box_len=None):
    """All pair distances i < j (O(N^2)); minimum image along the axes of ``box_len`` that
    are not None."""
    d = pos[:, None, :] - pos[None, :, :]
    if box_len is not None:
        for a, L in enumerate(box_len):
            if L is not None:
                d[..., a] -= L * np.rint(d[..., a] / L)
    r = np.sqrt(np.einsum("ijk,ijk->ij", d, d))
    return r[np.triu_indices(len(pos), 1)]


def dem(particles, box=None, pour=None, collisions=True, seed=3):
    raw = {"scene": {"model": "dem", "dt": 1e-3, "precision": "float64", "seed": seed,
                     "integrator": "symplectic-euler", "gravity": [0.0, -9.81, 0.0]},
           "box": box or {"lo": [0.0, 0.0, 0.0], "hi": [0.2, 0.2, 0.2], "boundary": "reflect"},
           "particles": particles}
    if collisions:
        raw["collisions"] = {"stiffness": 1e5, "restitution": 0.5}
    if pour:
        raw["pour"] = pour
    return ps.scene.validate(raw)


def test_fcc_start_at_60_percent_packing_has_no_overlap():
    r = 0.01
    side = 10 * math.sqrt(2) * r + 2 * r + 1e-9  # eleven FCC planes of centres per axis
    box = {"lo": [0.0, 0.0, 0.0], "hi": [side] * 3, "boundary": "reflect"}
    n = int(math.ceil(0.60 * side ** 3 / (4 / 3 * math.pi * r ** 3)))
    sc = dem({"count": n, "radius": r, "mass": 1.0, "init": "fcc"}, box)
    pos = initial_particles(sc, spheres=True)[0]
    frac, dims = I.region_fraction(n, r, np.full(3, r), np.full(3, side - r))
    assert len(pos) == n and dims == 3 and frac >= 0.60
    assert np.all(pos >= r - 1e-12) and np.all(pos <= side - r + 1e-12)
    assert pair_distances(pos).min() >= 2 * r * (1 - 1e-9)
    # the grid-hashed report agrees with the brute-force one
    pairs, worst = I.overlap_report(pos, r, box["lo"], box["hi"], [False] * 3)
    assert pairs == 0 and worst < 1e-12  # neighbours touch
    # a random subset of the sites, the same for the same seed
    again = initial_particles(dem({"count": n, "radius": r, "mass": 1.0, "init": "fcc"}, box), spheres=True)[0]
    assert np.array_equal(pos, again)


def test_fcc_refuses_a_count_above_its_sites():
    box = {"lo": [0.0, 0.0, 0.0], "hi": [0.1, 0.1, 0.1], "boundary": "reflect"}
    with pytest.raises(SceneError) as e:
        dem({"count": 400, "radius": 0.01, "mass": 1.0, "init": "fcc"}, box)
    msg = str(e.value)
    assert "[particles] count" in msg and "FCC sites" in msg and "\n" not in msg


def test_random_start_has_no_overlap_and_keeps_free_places():
    r = 0.01
    n = int(0.22 * 0.2 ** 3 / (4 / 3 * math.pi * r ** 3))  # 22 % of the box: many first tries collide
    sc = dem({"count": n, "radius": r, "mass": 1.0, "init": "random"})
    pos = initial_particles(sc, spheres=True)[0]
    plain = initial_particles(sc, spheres=False)[0]
    assert pair_distances(pos).min() >= 2 * r
    assert np.all(pos >= r) and np.all(pos <= 0.2 - r)
    assert pair_distances(plain).min() < 2 * r  # the plain random start overlaps
    # sphere 0 and every sphere whose plain place missed the spheres before it keep that place
    kept = np.all(pos == plain, axis=1)
    assert kept[0] and kept.mean() > 0.5
    # a dilute start is the plain random start
    dilute = dem({"count": 20, "radius": r, "mass": 1.0, "init": "random"})
    assert np.array_equal(initial_particles(dilute, spheres=True)[0], initial_particles(dilute)[0])


def test_random_start_periodic_axes_use_the_minimum_image():
    r = 0.02
    box = {"lo": [0.0, 0.0, 0.0], "hi": [0.2, 0.2, 0.2], "boundary": ["periodic", "reflect", "periodic"]}
    n = 60
    sc = dem({"count": n, "radius": r, "mass": 1.0, "init": "random", "region_lo": [0.0, r, 0.0],
              "region_hi": [0.2, 0.2 - r, 0.2]}, box)
    pos = initial_particles(sc, spheres=True)[0]
    assert pair_distances(pos, (0.2, None, 0.2)).min() >= 2 * r


def test_random_start_too_dense_is_one_line_naming_the_key_and_the_limit():
    r = 0.01
    n = int(0.40 * 0.2 ** 3 / (4 / 3 * math.pi * r ** 3))
    with pytest.raises(SceneError) as e:
        dem({"count": n, "radius": r, "mass": 1.0, "init": "random"})
    msg = str(e.value)
    assert "[particles] count" in msg and "\n" not in msg
    assert "25 %" in msg and "38.4 %" in msg and "fcc" in msg


def test_overlap_report_counts_pairs_like_brute_force():
    rs = np.random.default_rng(4)
    r = 0.01
    pos = rs.uniform(0.0, 0.15, (600, 3))
    pos[:, 0] = pos[:, 0] * 0.2 / 0.15  # the x axis is periodic and spans its whole period
    lengths = (0.2, None, None)
    d = pair_distances(pos, lengths)
    want = int(np.count_nonzero(d < 2 * r * (1 - I.OVERLAP_TOLERANCE)))
    pairs, worst = I.overlap_report(pos, r, [0.0, 0.0, 0.0], [0.2, 0.15, 0.15], [True, False, False])
    assert want > 10 and pairs == want
    assert worst == pytest.approx(1 - d.min() / (2 * r), rel=1e-12)


def test_overlapping_start_warns_with_the_count_and_worst_overlap():
    r = 0.01
    # three overlapping pairs (centres 0.5, 0.8 and 0.95 diameters apart) among spread spheres
    pos = [[0.05, 0.05, 0.05], [0.06, 0.05, 0.05], [0.1, 0.1, 0.1], [0.1, 0.116, 0.1],
           [0.15, 0.15, 0.15], [0.15, 0.15, 0.169], [0.05, 0.15, 0.05], [0.15, 0.05, 0.15]]
    sc = dem({"radius": r, "mass": 1.0, "init": "explicit", "positions": pos})
    with pytest.warns(I.OverlapWarning) as rec:
        ps.Simulation(sc, substeps="auto")
    msg = str(rec[0].message)
    assert "3 pairs of spheres overlap" in msg and "deepest 0.5 diameters" in msg
    assert "init = 'explicit'" in msg
    # an FCC start does not warn
    with warnings.catch_warnings():
        warnings.simplefilter("error", I.OverlapWarning)
        ps.Simulation(dem({"count": 50, "radius": r, "mass": 1.0, "init": "fcc"}), substeps="auto")


def test_pour_births_never_overlap_existing_spheres():
    r = 0.01
    box = {"lo": np.zeros(3), "hi": np.full(3, 0.2), "boundary": ["reflect"] * 3}
    entry = {"region_lo": np.array([0.02, 0.1, 0.02]), "region_hi": np.array([0.18, 0.18, 0.18]), "count": 400,
             "rate": 30000.0, "start": 0.0, "every": 1, "attempts": 20, "velocity": np.zeros(3)}
    pour = I.Pour([entry], r, box, seed=9, next_id=1000)
    rs = np.random.default_rng(1)
    old = rs.uniform(0.02, 0.18, (150, 3))  # existing spheres (overlapping each other: not the pour's)

    def existing(lo, hi):
        return old[np.all((old >= lo) & (old <= hi), axis=1)]

    pos, vel, ids = pour.births(0, 1e-3, existing)  # 30 due by the end of step 0
    assert len(pos) == 30 and np.array_equal(ids, 1000 + np.arange(len(pos)))
    assert np.all(pos >= entry["region_lo"]) and np.all(pos <= entry["region_hi"])
    d_new_old = np.sqrt(((pos[:, None, :] - old[None, :, :]) ** 2).sum(-1))
    assert d_new_old.min() >= 2 * r and pair_distances(pos).min() >= 2 * r
    # the next insertion step carries on from the births so far (ids and birth numbers)
    more = pour.births(1, 1e-3, lambda lo, hi: np.concatenate([existing(lo, hi), pos]))
    assert more[2][0] == 1000 + len(pos) and pour.born[0] == len(pos) + len(more[0])
    both = np.concatenate([pos, more[0]])
    assert pair_distances(both).min() >= 2 * r


def test_pour_scene_fills_with_unique_ids_and_no_overlap():
    r = 0.01
    pour = [{"region_lo": [0.02, 0.14, 0.02], "region_hi": [0.18, 0.18, 0.18], "count": 120, "rate": 4000.0,
             "velocity": [0.0, -2.0, 0.0]}]
    # ten spheres on the floor, out of the stream's way
    sc = dem({"count": 10, "radius": r, "mass": 1.0, "init": "fcc", "region_hi": [0.19, 0.03, 0.19]}, pour=pour)
    sim = ps.Simulation(sc, substeps="auto")
    births = []
    for _ in range(20):
        before = sim.pour.next_id
        sim.step(2)
        h = sim.host_state(("pos", "id"))
        births.append(sim.pour.next_id - before)
        # every sphere's nearest contact is a small fraction of a diameter deep (no birth
        # placed on top of another; contacts of falling spheres overlap a little)
        assert pair_distances(h["pos"]).min() > 2 * r * 0.9
    assert sim.n == 130 and np.array_equal(np.sort(h["id"]), np.arange(130))
    assert max(births) <= 120 and sum(births) == 120 and births[0] > 0


@pytest.mark.parametrize("entry, key", [({"region_lo": [0.02, 0.1, 0.02], "region_hi": [0.18, 0.18, 0.18]}, "count"),
                                        ({"region_lo": [0.02, 0.1, 0.02], "region_hi": [0.18, 0.25, 0.18],
                                          "count": 5}, "region_hi"),
                                        ({"region_lo": [0.02, 0.1, 0.02], "region_hi": [0.18, 0.05, 0.18],
                                          "count": 5}, "region_hi")])
def test_bad_pour_is_one_line_naming_entry_and_key(entry, key):
    with pytest.raises(SceneError) as e:
        dem({"radius": 0.01, "mass": 1.0}, pour=[entry])
    msg = str(e.value)
    assert f"[pour #0] {key}" in msg and "\n" not in msg
