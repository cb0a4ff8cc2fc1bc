"""Small float64 scenes for the MPI tests (built in memory, so tests need no files)."""
import numpy as np

from particlesim.scene import validate


def collective_assert(comm, ok, msg):
    """Every rank asserts the root's verdict (so no rank runs ahead into a collective)."""
    ok, msg = comm.bcast((bool(ok), msg) if comm.rank == 0 else None, root=0)
    assert ok, msg


def compare_to_serial(par, ser, step, names, scales, rtol):
    """Root: ``(ok, message)`` comparing the gathered MPI state with the serial one (ids unique
    and equal, each attribute of ``scales`` to ``rtol`` relative with an absolute floor
    ``rtol * scales[name]``); other ranks take part in the gather and get ``(True, "")``."""
    names = tuple(dict.fromkeys(tuple(names) + ("id",)))
    h = par.gather(names)
    if par.comm.rank != 0:
        return True, ""
    s = ser.host_state(names)
    ids = h["id"]
    if len(ids) != len(np.unique(ids)):
        return False, f"step {step}: duplicated ids"
    if not np.array_equal(ids, s["id"]):
        return False, (f"step {step}: ids differ (lost {np.setdiff1d(s['id'], ids)[:5]}, "
                       f"extra {np.setdiff1d(ids, s['id'])[:5]})")
    for key, scale in scales.items():
        if not np.allclose(h[key], s[key], rtol=rtol, atol=rtol * scale):
            return False, f"step {step}: {key} differs by {np.abs(h[key] - s[key]).max():g} (> {rtol} relative)"
    return True, ""


def _velocities(n, seed, scale):
    rs = np.random.default_rng(seed)
    return (rs.uniform(-1, 1, (n, 3)) * scale).tolist()


def mixing_scene(n=300, boundary=("reflect", "periodic", "periodic"), mpi=None, seed=5, speed=0.0015, skin=0.0):
    """Spheres at random places with random velocities in a 0.4-box: over 200 steps they cross
    the slab faces and the periodic boundaries many times and collide. ``skin``: the contact
    pass's Verlet list (0: none)."""
    raw = {
        "scene": {"name": "mpi-mixing", "dt": 0.04, "steps": 200, "precision": "float64",
                  "integrator": "velocity-verlet", "seed": seed, "check_every": 10},
        "box": {"lo": [-0.2, -0.2, -0.2], "hi": [0.2, 0.2, 0.2], "boundary": list(boundary),
                "wall_restitution": 0.8},
        "particles": {"count": n, "radius": 0.0125, "mass": 1.0, "init": "random",
                      "velocities": _velocities(n, seed, speed / 0.04)},
        "collisions": {"stiffness": 1.0, "damping": 0.02, "shear": 0.1, "attraction": 0.0, "skin": skin},
        "output": {"every": 50},
    }
    if mpi:
        raw["mpi"] = dict(mpi)
    return validate(raw, "<mpi test scene>")


def cluster_scene(n=200, v=0.05):
    """A compact cluster drifting along z through a periodic box (no load balancing): it crosses
    every slab face and the periodic boundary, and leaves slabs empty behind it."""
    raw = {
        "scene": {"name": "mpi-cluster", "dt": 0.04, "steps": 200, "precision": "float64",
                  "integrator": "velocity-verlet", "seed": 3, "check_every": 10},
        "box": {"lo": [-0.2, -0.2, -0.2], "hi": [0.2, 0.2, 0.2], "boundary": "periodic"},
        "particles": {"count": n, "radius": 0.0125, "mass": 1.0, "init": "random", "overlap": "allow",
                      "region_lo": [-0.05, -0.05, -0.05], "region_hi": [0.05, 0.05, 0.05],
                      "velocity": [0.0, 0.0, v]},
        "collisions": {"stiffness": 1.0, "damping": 0.02, "shear": 0.1},
        "mpi": {"balance": False},
    }
    return validate(raw, "<mpi cluster scene>")


def slab0_scene(n=400):
    """Every particle starts in the first quarter of a long box (slab 0 of 4 equal slabs)."""
    raw = {
        "scene": {"name": "mpi-slab0", "dt": 0.04, "steps": 10, "precision": "float64",
                  "integrator": "velocity-verlet", "seed": 9, "check_every": 10},
        "box": {"lo": [0.0, 0.0, 0.0], "hi": [0.2, 0.2, 4.0], "boundary": "reflect"},
        "particles": {"count": n, "radius": 0.004, "mass": 1.0, "init": "random",
                      "region_lo": [0.004, 0.004, 0.004], "region_hi": [0.196, 0.196, 0.996]},
        "collisions": {"stiffness": 1.0, "damping": 0.02},
        "mpi": {"balance_threshold": 1.05},
    }
    return validate(raw, "<mpi slab0 scene>")
