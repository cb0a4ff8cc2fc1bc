"""Cellular growth under mpirun: forces and divisions across slab faces give the serial cells
(the same counts and ids at every check, positions to 1e-9 in float64), for any rank count;
with the nutrient rule the exchange across slab faces reads the ghosts' nutrient and gives the
serial amounts (to 1e-9)."""
import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(__file__)))

from particlesim.mpi.driver import MPISimulation  # noqa: E402
from particlesim.scene import validate  # noqa: E402
from particlesim.simulation import Simulation  # noqa: E402
from scenes import collective_assert, compare_to_serial  # noqa: E402


def cellular_scene(kind):
    extra = {}
    if kind == "nutrient":
        # fed from +x (the light source): the rim on that side divides first, the nutrient
        # spreading inward across the slab faces (the slabs cut x)
        cell = {"init": "disc", "init_radius": 3.5, "jitter": 0.05, "normal_jitter": 0.02, "cooldown": 0.3,
                "division_rate": 3.0, "max_cells": 170, "planarity_weight": 0.5}
        box, dt = [12.0, 12.0, 6.0], 0.1
        extra = {"nutrient": {"enabled": True, "initial": 0.2, "source": "light", "light_direction": [1.0, 0.0, 0.0],
                              "source_rate": 1.0, "diffusion": 0.4, "consumption": 0.05, "threshold": 0.25}}
    elif kind == "sheet":
        cell = {"init": "disc", "init_radius": 3.5, "jitter": 0.05, "normal_jitter": 0.02, "cooldown": 0.5,
                "division_rate": 2.0, "max_cells": 170, "planarity_weight": 0.5}
        box, dt = [12.0, 12.0, 6.0], 0.1
    else:
        cell = {"init": "ring", "init_count": 24, "dims": 2, "jitter": 0.05, "cooldown": 0.3,
                "division_rate": 3.0, "max_cells": 150, "planarity_weight": 0.0}
        box, dt = [16.0, 16.0, 1.0], 0.05
    raw = {"scene": {"model": "cellular", "dt": dt, "precision": "float64", "seed": 11, "check_every": 20},
           "box": {"lo": [-b for b in box], "hi": box},
           "cellular": cell,
           "mpi": {"balance_every": 20}, **extra}
    return validate(raw, f"<mpi cellular {kind}>")


@pytest.mark.parametrize("kind", ["sheet", "line", "nutrient"])
def test_cellular_equals_serial(comm, kind):
    sc = cellular_scene(kind)
    ser = Simulation(sc)
    par = MPISimulation(sc)
    ok, msg = True, ""
    counts = []
    # the nutrient scene reaches its maximum count sooner
    for k in range(7 if kind == "nutrient" else 10):
        ser.step(15)
        par.step(15)
        n_par = par.n
        counts.append((ser.n, n_par))
        if ser.n != n_par and ok:
            ok, msg = False, f"step {ser.step_count}: {n_par} cells under MPI, {ser.n} serially"
        scales = {"pos": 1.0, "cell_nut": 1.0} if kind == "nutrient" else {"pos": 1.0}
        good, m = compare_to_serial(par, ser, ser.step_count, tuple(scales), scales, 1e-9)
        if not good and ok:
            ok, msg = False, m
    collective_assert(comm, ok, msg)
    grew = 1.5 if kind == "nutrient" else 2.0
    collective_assert(comm, counts[-1][0] > grew * counts[0][0] or counts[-1][0] == sc["cellular"]["max_cells"],
                      f"the scene barely grew: {counts}")
    # the cells spread over the slabs: every rank owned some, and divided some
    owned = comm.allgather(par.sim.state.n)
    collective_assert(comm, comm.size == 1 or min(owned) > 0, f"cells per rank {owned}")
    collective_assert(comm, par.sim.next_id == ser.next_id, f"next id {par.sim.next_id} vs {ser.next_id}")
