"""mpi_runs/lammps_side_by_side.py without LAMMPS: the coefficient mapping, the data file and the
input script it writes (the comparison itself needs a LAMMPS venv: docs/performance.md)."""
import importlib.util
import math
import os

import numpy as np
import pytest

_PATH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "mpi_runs",
                     "lammps_side_by_side.py")
_spec = importlib.util.spec_from_file_location("lammps_side_by_side", _PATH)
lss = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(lss)


def test_gran_hooke_coefficients_are_particlesims_contact_law_per_effective_mass():
    scene = lss.cube_scene(64)
    c = lss.lammps_coefficients(scene, 1.0)
    # the cube: stiffness 1, damping 0.04 on the whole relative velocity, shear 0.2 on its
    # tangential part; gran/hooke's damping is per effective mass (1/2 for unit masses)
    assert c == {"Kn": 1.0, "Kt": 0.0, "gamma_n": pytest.approx(0.08), "gamma_t": pytest.approx(0.48),
                 "xmu": 1000.0, "dampflag": 1}


def test_data_file_holds_the_start_and_the_input_the_cube(tmp_path):
    scene = lss.cube_scene(64)
    pos, vel, radius, mass = lss.cube_start(scene)
    data, inp = tmp_path / "c.data", tmp_path / "c.in"
    lss.write_data(data, scene, pos, vel, radius, mass)
    text = data.read_text()
    assert "64 atoms" in text
    atoms = text.split("Atoms # sphere")[1].split("Velocities")[0].split()
    rows = np.array(atoms, float).reshape(64, 7)
    assert np.array_equal(rows[:, 0], np.arange(1, 65))
    np.testing.assert_array_equal(rows[:, 4:], pos)  # %.17g round-trips a double
    # LAMMPS's mass is 4/3 pi (d/2)^3 density
    assert rows[:, 2] ** 3 * math.pi / 6 * rows[:, 3] == pytest.approx(np.full(64, mass), rel=1e-14)

    lss.write_input(inp, data, scene, radius, lss.lammps_coefficients(scene, mass), 10, 0.004, False, False,
                    contacts=False)
    script = inp.read_text().splitlines()
    lo, hi = scene["box"]["lo"], scene["box"]["hi"]
    walls = next(ln for ln in script if ln.startswith("fix walls")).split()
    assert float(walls[walls.index("ylo") + 1]) == lo[1] + radius
    assert float(walls[walls.index("zhi") + 1]) == hi[2] - radius
    assert "fix integrate all nve" in script
    g = next(ln for ln in script if ln.startswith("fix fall")).split()
    assert [float(x) for x in g[4:5] + g[6:9]] == [0.0003, 0.0, -1.0, 0.0]
    assert not any("contact/atom" in ln for ln in script)


def test_exact_variant_keeps_the_lattice_and_drops_what_differs_by_design():
    base, ex = lss.cube_scene(64), lss.cube_scene(64, exact=True)
    np.testing.assert_array_equal(lss.cube_start(base)[0], lss.cube_start(ex)[0])
    assert not np.any(ex["scene"]["gravity"])
    assert ex["collisions"]["damping"] == 0 and ex["collisions"]["shear"] == 0
    assert ex["box"]["wall_restitution"] == 1.0
    np.testing.assert_allclose(ex["box"]["lo"], base["box"]["lo"] - lss.CLEARANCE)


def test_a_missing_lammps_is_named(tmp_path):
    with pytest.raises(SystemExit, match="no LAMMPS given"):
        lss.find_lammps(None)
    with pytest.raises(SystemExit, match="no lib/python.*lammps/lmp"):
        lss.find_lammps(str(tmp_path))
