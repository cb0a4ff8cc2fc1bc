"""The DEM collider sphere: restitution, the force law, motion, backends, checkpoints, composition.

Scenes without ``[collisions]`` (no grid: a short compile) unless a test needs the pair pass.
"""
import math

import numpy as np
import pytest

from particlesim import SceneError, contact
from particlesim.backend.compiler import KernelSet
from particlesim.models.dem import DEMModel as Simulation
from particlesim.scene import validate

K, M, R, RC = 1e4, 1.0, 0.05, 0.2
# several tests start a sphere inside the contact distance on purpose
pytestmark = pytest.mark.filterwarnings("ignore:.*overlap the \\[collider\\]")


def scene(positions, velocities, collider=None, e=None, collisions=None, dt_frac=1 / 50, integrator="velocity-verlet"):
    col = {"center": [0.0, 0.0, 0.0], "radius": RC, "stiffness": K, **(collider or {})}
    if e is not None:
        col["restitution"] = e
    eta = contact.damping_from_restitution(e, K, M) if e is not None else col.get("damping", 0.0)
    tc = contact.contact_time(K, M, eta)
    raw = {
        "scene": {"dt": tc * dt_frac, "precision": "float64", "integrator": integrator,
                  "max_dt_fraction": 1.0, "check_every": 1000},
        "box": {"lo": [-1, -1, -1], "hi": [1, 1, 1], "boundary": "open"},
        "particles": {"init": "explicit", "radius": R, "mass": M, "positions": positions,
                      "velocities": velocities},
        "collider": col,
    }
    if collisions:
        raw["collisions"] = collisions
    return validate(raw, "<collider>"), tc


@pytest.mark.parametrize("e", [0.5, 0.9])
def test_sphere_bounces_off_a_fixed_collider_with_the_stated_restitution(e):
    v0 = 1.0
    sc, tc = scene([[0.0, 0.0, RC + R + 0.05]], [[0.0, 0.0, -v0]], e=e)
    sim = Simulation(sc)
    sim.step(int(math.ceil((0.1 / v0 + 2 * tc) / sim.dt)))
    v = sim.host_state()["vel"][0]
    assert v[2] > 0 and abs(v[2] / v0 - e) / e < 0.02, v
    assert abs(v[0]) < 1e-12 and abs(v[1]) < 1e-12  # a head-on contact stays on the axis


def test_force_sign_and_magnitude_at_a_stated_overlap():
    overlap, vz, eta = 0.01, -0.3, 5.0
    # sphere above the collider, overlapping by `overlap`, moving down at vz; the collider at rest
    sc, _ = scene([[0.0, 0.0, RC + R - overlap]], [[0.0, 0.0, vz]], collider={"damping": eta, "shear": 2.0})
    sim = Simulation(sc)  # velocity Verlet: the constructor evaluates the force at the start
    f = sim.be.to_host(sim.state["force"])[:, 0]
    # spring pushes up (away from the collider), the dashpot opposes the approach
    assert f[2] == pytest.approx(K * overlap + eta * (-vz), rel=1e-12)
    assert f[2] > 0 and abs(f[0]) < 1e-12 and abs(f[1]) < 1e-12
    # a tangential velocity: the shear dashpot drags the sphere along the collider's (zero) velocity
    sc, _ = scene([[0.0, 0.0, RC + R - overlap]], [[0.4, 0.0, 0.0]], collider={"damping": eta, "shear": 2.0})
    f = Simulation(sc).be.to_host(Simulation(sc).state["force"])[:, 0]
    assert f[0] == pytest.approx(-(eta + 2.0) * 0.4, rel=1e-12)
    assert f[2] == pytest.approx(K * overlap, rel=1e-12)


def test_a_moving_collider_pushes_spheres():
    # the collider moves +x at 1 into a resting sphere; elastic: the sphere leaves at ~2 V
    sc, tc = scene([[RC + R + 0.02, 0.0, 0.0]], [[0.0, 0.0, 0.0]], collider={"velocity": [1.0, 0.0, 0.0]})
    sim = Simulation(sc)
    assert not sim.conserves_energy
    sim.step(int(math.ceil((0.02 + 2 * tc) / sim.dt)))
    v = sim.host_state()["vel"][0]
    assert v[0] == pytest.approx(2.0, rel=0.02)
    assert sim.collider.center[0] == pytest.approx(sim.time * 1.0, rel=1e-12)


@pytest.mark.parametrize("integrator", ["velocity-verlet", "symplectic-euler"])
def test_move_collider_travels_during_the_next_step(integrator):
    sc, _ = scene([[RC + R + 0.001, 0.0, 0.0]], [[0.0, 0.0, 0.0]], integrator=integrator)
    sim = Simulation(sc)
    c0 = sim.collider.center.copy()
    sim.move_collider(c0 + [0.01, 0.0, 0.0])
    assert sim.collider.velocity[0] == pytest.approx(0.01 / sim.dt)
    assert np.array_equal(sim.collider.center, c0)  # it moves during the step
    assert np.allclose(sim.collider.destination, c0 + [0.01, 0, 0], rtol=0, atol=1e-15)
    sim.step(1)
    assert np.allclose(sim.collider.center, c0 + [0.01, 0, 0], rtol=0, atol=1e-15)
    sim.step(1)
    assert np.all(sim.collider.velocity == 0)  # back to the steady velocity
    assert np.all(sim.be.to_host(sim.collider.cp)[3:6] == 0)  # and so in the kernel's parameters
    assert sim.host_state()["vel"][0, 0] > 0  # pushed
    assert np.allclose(sim.collider.center, c0 + [0.01, 0, 0], rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="3 finite numbers"):
        sim.move_collider([0.0, 1.0])


def test_checkpoint_carries_the_collider(tmp_path):
    sc, _ = scene([[0.0, 0.0, RC + R + 0.01]], [[0.0, 0.0, -1.0]], e=0.7)
    a = Simulation(sc)
    a.step(3)
    a.move_collider([0.0, 0.0, 0.005])
    a.save_checkpoint(tmp_path / "c.h5")
    b = Simulation.from_checkpoint(tmp_path / "c.h5")
    assert np.array_equal(b.collider.center, a.collider.center)
    assert np.array_equal(b.collider.velocity, a.collider.velocity)
    assert np.array_equal(b.collider.destination, a.collider.destination)
    a.step(10)
    b.step(10)
    assert np.array_equal(a.host_state()["pos"], b.host_state()["pos"])
    assert np.array_equal(a.collider.center, b.collider.center)


def test_collider_with_pair_contacts_and_without_collider_no_kernel(monkeypatch):
    launched = []
    launch = KernelSet.launch

    def recording(self, name, n, *args):
        launched.append(name)
        return launch(self, name, n, *args)

    monkeypatch.setattr(KernelSet, "launch", recording)
    raw = {
        "scene": {"dt": 1e-3, "precision": "float64", "check_every": 1000},
        "box": {"lo": [-1, -1, -1], "hi": [1, 1, 1], "boundary": "open"},
        "particles": {"init": "explicit", "radius": R, "mass": M, "positions": [[0.0, 0.0, 0.5]]},
    }
    sim = Simulation(validate(raw, "<no collider>"))
    sim.step(2)
    assert sim.collider is None and "k_collider_force" not in launched
    launched.clear()
    raw["collider"] = {"center": [0.0, 0.0, 0.0], "radius": RC, "stiffness": K}
    sim = Simulation(validate(raw, "<collider>"))
    sim.step(2)
    assert launched.count("k_collider_force") == 3  # the constructor's force, then one per step


@pytest.mark.filterwarnings("ignore:.*overlap at the start")
def test_collider_adds_to_the_pair_force():
    # two touching spheres, one of them on the collider: its force is the pair's plus the collider's
    top = RC + R - 0.004
    pos = [[0.0, 0.0, top], [0.0, 0.0, top + 2 * R - 0.002]]
    coll = {"stiffness": 2 * K, "damping": 0.0}
    sc, _ = scene(pos, [[0.0, 0.0, 0.0]] * 2, collider={"damping": 0.0}, collisions=coll)
    f = Simulation(sc).be.to_host(Simulation(sc).state["force"])
    assert f[2, 0] == pytest.approx(K * 0.004 - 2 * K * 0.002, rel=1e-9)
    assert f[2, 1] == pytest.approx(2 * K * 0.002, rel=1e-9)


def test_cpu_equals_the_cuda_simulator():
    from devices import cuda_available
    if not cuda_available():
        pytest.skip("no CUDA backend (real or simulated)")
    rng = np.random.default_rng(3)
    # on a shell just inside the contact distance, falling: normal and tangential contact at once
    u = rng.normal(size=(6, 3))
    u[:, 2] = np.abs(u[:, 2])
    pos = (u / np.linalg.norm(u, axis=1)[:, None] * (RC + R + rng.uniform(-0.004, -0.001, (6, 1)))).tolist()
    sc, _ = scene(pos, [[0.0, 0.0, -1.0]] * 6, e=0.6, collider={"shear": 3.0, "velocity": [0.0, 0.1, 0.0]})
    out = []
    for backend in ("cpu", "cuda"):
        sim = Simulation(sc, backend=backend)
        sim.step(12)
        h = sim.host_state()
        out.append(np.concatenate([h["pos"], h["vel"]]))
    assert np.abs(out[0][6:, 2] + 1.0).min() > 0.05  # every sphere was in contact
    assert np.abs(out[0] - out[1]).max() < 1e-12


@pytest.mark.parametrize("collider, key, problem", [
    ({"center": [0, 0, 0]}, "radius", "is required"),
    ({"radius": 0.1}, "center", "is required"),
    ({"center": [0, 0, 0], "radius": 0.1, "stiffness": 1.0, "restitution": 0.5, "damping": 1.0},
     "restitution", "not both"),
    ({"center": [0, 0, 0], "radius": 0.1}, "stiffness", "without a [collisions] section"),
    ({"center": [0, 0, 0], "radius": -0.1, "stiffness": 1.0}, "radius", ""),
])
def test_bad_collider_sections_name_the_key(collider, key, problem):
    raw = {"scene": {"dt": 1e-3}, "box": {"lo": [-1, -1, -1], "hi": [1, 1, 1]},
           "particles": {"count": 1, "radius": 0.05, "mass": 1.0}, "collider": collider}
    with pytest.raises(SceneError) as err:
        validate(raw, "bad.toml")
    msg = str(err.value)
    assert "bad.toml" in msg and "[collider]" in msg and key in msg and problem in msg, msg


def test_a_start_overlapping_the_collider_is_warned():
    from particlesim.models.dem.insertion import OverlapWarning
    sc, _ = scene([[0.0, 0.0, RC + R - 0.01], [0.0, 0.0, -0.5]], [[0.0, 0.0, 0.0]] * 2)
    with pytest.warns(OverlapWarning, match=r"<collider>: 1 spheres overlap the \[collider\] at the start"):
        Simulation(sc)


def test_collider_spring_energy_closes_the_energy_balance():
    # elastic contact, no gravity: kinetic + collider spring energy stays the start's kinetic energy
    sc, tc = scene([[0.0, 0.0, RC + R + 0.001]], [[0.0, 0.0, -1.0]], collider={"damping": 0.0})
    sim = Simulation(sc)
    e0 = sim.total_energy()
    sim.step(int(round((0.001 + 0.5 * tc) / sim.dt)))  # mid-contact
    obs = sim.observables()
    assert obs["collider_energy"] > 0.3 * e0
    assert obs["total_energy"] == pytest.approx(e0, rel=5e-3)
