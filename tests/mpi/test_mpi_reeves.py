"""Reeves particle systems under MPI: the particles born, dividing and dying are the serial ones.

Every rank runs the serial model too (tiny scenes) and compares after every step: the
gathered state sorted by id has exactly the serial ids (none lost, none duplicated, none
extra) and the serial attributes, and every rank owns only particles of its slab after the
step's migration. Run under ``mpirun -n 1, 2, 3``.
"""
import numpy as np

from particlesim.mpi.driver import MPISimulation
from particlesim.scene import scene_from_text
from particlesim.simulation import make_simulation
from scenes import collective_assert

RTOL = 1e-12

HEAD = """
[scene]
model = "reeves"
dt = 0.01
seed = 11
precision = "float64"
gravity = [0.0, -9.81, 0.0]
[box]
lo = [-4.0, 0.0, -4.0]
hi = [4.0, 6.0, 4.0]
boundary = "open"
"""

# a wide spray: births all over the slab axis (z), moving across slab faces, bouncing, fading;
# a user attribute and a keyframed rate exercise every emission kernel
FOUNTAIN = HEAD + """
[attributes]
use = ["color", "alpha", "size", "shape"]
user = ["temperature"]
capacity = 512
[[emitters]]
name = "jet"
shape = "box"
center = [0.0, 0.3, 0.0]
extent = [2.0, 0.2, 6.0]
rate_mean = 90.0
rate_variance = 30.0
direction = [0.0, 1.0, 0.0]
cone_angle = 50.0
speed_mean = 6.0
speed_spread = 1.0
speed_dist = "normal"
lifetime_mean = 0.35
lifetime_spread = 0.15
color_mean = [0.5, 0.7, 1.0]
color_spread = 0.1
alpha_mean = 0.8
alpha_spread = 0.1
size_mean = 0.03
size_spread = 0.01
particle_shape = "streak"
alpha_ramp = [[0.0, 0.8], [0.6, 0.6], [1.0, 0.0]]
user_mean = { temperature = 300.0 }
user_spread = { temperature = 20.0 }
user_rate = { temperature = -50.0 }
keyframes = [{ time = 0.0, rate_mean = 60.0 }, { time = 0.3, rate_mean = 110.0 }]
[[emitters]]
name = "drip"
shape = "sphere"
center = [0.0, 4.0, 2.5]
radius = 0.5
rate_mean = 3.0
rate_variance = 3.0
speed_mean = 1.0
lifetime_mean = 0.2
[[forces]]
type = "drag"
coefficient = 0.3
[[forces]]
type = "vortex"
center = [0.0, 0.0, 0.0]
axis = [0.0, 1.0, 0.0]
strength = 2.0
[death]
lifetime = true
ground = "bounce"
restitution = 0.4
friction = 0.1
region_lo = [-4.0, -1.0, -4.0]
region_hi = [4.0, 20.0, 4.0]
"""

# division in two generations: shells burst into sparks at death, sparks split into embers
# when their alpha falls through 0.5 (the ramp rises again: a particle divides only once)
FIREWORKS = HEAD + """
[attributes]
use = ["color", "alpha", "size", "shape"]
user = ["heat"]
capacity = 256
[[emitters]]
name = "shells"
shape = "line"
center = [0.0, 0.5, -3.5]
end = [0.0, 0.5, 3.5]
rate_mean = 1.5
rate_variance = 1.5
direction = [0.0, 1.0, 0.0]
cone_angle = 30.0
speed_mean = 8.0
speed_spread = 1.0
lifetime_mean = 0.12
lifetime_spread = 0.05
color_mean = [0.9, 0.6, 0.3]
color_spread = 0.1
user_mean = { heat = 1.0 }
[[emitters]]
name = "sparks"
shape = "sphere"
surface = true
radius = 0.1
direction = "normal"
speed_mean = 6.0
speed_spread = 1.0
speed_dist = "normal"
lifetime_mean = 0.3
lifetime_spread = 0.05
color_spread = [0.2, 0.2, 0.2]
inherit_color = true
inherit_velocity = 1.0
alpha_mean = 1.0
alpha_ramp = [[0.0, 1.0], [0.3, 0.2], [0.6, 0.9], [1.0, 0.0]]
user_spread = { heat = 0.1 }
inherit_user = true
[[emitters]]
name = "embers"
shape = "point"
speed_mean = 1.0
lifetime_mean = 0.15
inherit_velocity = 0.5
alpha_mean = 1.0
[[division]]
parent = "shells"
children = "sparks"
event = "death"
count_mean = 20.0
count_variance = 8.0
[[division]]
parent = "sparks"
children = "embers"
event = "alpha"
threshold = 0.5
count_mean = 2.0
count_variance = 1.0
[[forces]]
type = "drag"
coefficient = 0.5
[death]
ground = "die"
"""

NAMES = ("pos", "vel", "id", "age", "lifetime", "group", "color", "alpha", "size", "shape")


def _compare(comm, text, steps, users):
    sc = scene_from_text(text, "<mpi reeves>")
    names = NAMES + tuple(f"user_{u}" for u in users)
    ser = make_simulation(sc)
    par = MPISimulation(sc)
    ok, msg = True, ""
    seen, prev = set(), set()
    most = 0
    totals = {"births": 0, "deaths": 0, "children": 0}
    for k in range(steps):
        ser.step(1)
        par.step(1)
        # every rank owns only particles of its slab after the step (newborns migrated)
        st = par.sim.state
        n = st.n
        if n:
            z = st.to_host(("pos",))["pos"][:n, par.dec.axis]
            mine = bool(np.all(par.dec.owner_of(z) == par.rank))
        else:
            mine = True
        mine = comm.allreduce(int(mine)) == comm.size
        last = {key: comm.allreduce(v) for key, v in par.sim.last.items()}
        h = par.gather(names)
        if comm.rank == 0 and ok:
            s = ser.host_state(names)
            order = np.argsort(s["id"], kind="stable")
            s = {key: v[order] for key, v in s.items()}
            most = max(most, len(s["id"]))
            if not mine:
                ok, msg = False, f"step {k + 1}: a rank holds a particle outside its slab"
            elif last != ser.last:
                ok, msg = False, f"step {k + 1}: summed event counts {last} != serial {ser.last}"
            elif len(np.unique(h["id"])) != len(h["id"]):
                ok, msg = False, f"step {k + 1}: duplicate ids across ranks"
            elif not np.array_equal(h["id"], s["id"]):
                lost = sorted(set(s["id"].tolist()) - set(h["id"].tolist()))[:5]
                extra = sorted(set(h["id"].tolist()) - set(s["id"].tolist()))[:5]
                ok, msg = False, f"step {k + 1}: ids differ (lost {lost}, extra {extra})"
            else:
                cur = set(h["id"].tolist())
                if (cur - prev) & seen:
                    ok, msg = False, f"step {k + 1}: an id was reused"
                seen |= cur
                prev = cur
                for key in names:
                    a, b = h[key], s[key]
                    if a.dtype.kind == "f":
                        good = np.allclose(a, b, rtol=RTOL, atol=RTOL * max(1.0, float(np.abs(b).max(initial=0))))
                    else:
                        good = np.array_equal(a, b)
                    if not good:
                        ok, msg = False, f"step {k + 1}: {key} differs"
                        break
            for key in totals:
                totals[key] += ser.last[key]
    ok, msg = comm.bcast((ok, msg), root=0)
    collective_assert(comm, ok, msg)
    totals = comm.bcast(totals, root=0)
    obs = par.observables()
    if comm.rank == 0:
        want = ser.observables()
        good = all(np.isclose(obs[key], want[key], rtol=1e-12) for key in want)
        ok, msg = good, f"observables {obs} != serial {want}"
    collective_assert(comm, ok, msg)
    return totals, comm.bcast(most, root=0)


def test_fountain_births_deaths_equal_serial(comm):
    totals, most = _compare(comm, FOUNTAIN, 50, ("temperature",))
    collective_assert(comm, most > 1000 and totals["births"] > 3000 and totals["deaths"] > 1000,
                      f"the scene is too quiet: {totals}, at most {most} live")


def test_fireworks_division_equals_serial(comm):
    totals, most = _compare(comm, FIREWORKS, 60, ("heat",))
    collective_assert(comm, totals["children"] > 100 and most > 100, f"too few children: {totals}, {most}")


def test_child_ids_derive_from_the_parent(comm):
    """A spark's id holds its shell's id in the low bits; an ember's holds its spark's."""
    from particlesim.models.reeves import emitters as E
    sc = scene_from_text(FIREWORKS, "<mpi reeves>")
    par = MPISimulation(sc)
    par.step(40)
    h = par.gather(("id", "group"))
    ok, msg = True, ""
    if comm.rank == 0:
        ids, grp = h["id"], h["group"]
        cb = par.sim.child_bits
        low = (1 << E.RV_ID_EMIT_BITS) - 1
        mask = (1 << cb) - 1
        c1 = (ids >> E.RV_ID_EMIT_BITS) & mask
        c2 = (ids >> (E.RV_ID_EMIT_BITS + cb)) & mask
        shells, sparks, embers = grp == 0, grp == 1, grp == 2
        ok = (np.all(c1[shells] == 0) and np.all(c1[sparks] > 0) and np.all(c2[sparks] == 0)
              and np.all(c2[embers] > 0) and np.all(ids[shells] <= low) and embers.any())
        msg = "child ids do not follow the parent-derived scheme"
    collective_assert(comm, ok, msg)
