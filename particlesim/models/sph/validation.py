"""The SPH model against experiment and theory: the dam-break surge front (Martin & Moyce 1952)
and the pressure of a settled tank (Adami et al. 2012). Used by the tests and by docs/sph.md.
"""
import math
import time

import numpy as np

#: Martin & Moyce 1952, a = 2.25 in, as digitised in PySPH's examples (../shared/reference/anchors.md)
MARTIN_MOYCE_T = np.array([0.832, 1.219, 1.997, 2.547, 3.345, 4.034, 4.418, 5.091, 5.685, 6.306, 6.822, 7.439,
                           8.031, 8.633, 9.237])
MARTIN_MOYCE_Z = np.array([1.217, 1.474, 2.292, 2.995, 4.134, 4.944, 5.881, 6.980, 7.945, 8.966, 9.986, 10.963,
                           11.977, 13.005, 13.970])
#: the gate of the experiment took time to open: one published comparison adds this to the simulated T
GATE_SHIFT = 0.175


def dam_break_front(sim, t_end=3.05, window=(0.8, 3.0)):
    """Run a dam break (one ``[[fluid]]`` block against the box's x = lo wall) until
    ``T = t sqrt(2 g / a) >= t_end`` and compare the front ``Z = (x_front - lo) / a`` with
    Martin & Moyce at their T in ``window``. Returns the series, the errors per point (relative,
    signed) without and with the gate shift, their maxima and the wall time."""
    sc = sim.scene
    block = sc["fluid"][0]
    a = float(block["hi"][0] - block["lo"][0])
    x0 = float(sc["box"]["lo"][0])
    g = float(np.linalg.norm(sc["scene"]["gravity"]))
    s = math.sqrt(2 * g / a)
    ts, zs = [0.0], [float(block["hi"][0] - x0) / a]
    t0 = time.perf_counter()
    while ts[-1] < t_end:
        sim.step(1)
        ts.append(sim.time * s)
        zs.append((sim.observables()["front_x"] - x0) / a)
    wall = time.perf_counter() - t0
    pick = (MARTIN_MOYCE_T >= window[0]) & (MARTIN_MOYCE_T <= window[1])
    T, Z = MARTIN_MOYCE_T[pick], MARTIN_MOYCE_Z[pick]
    z = np.interp(T, ts, zs)
    z_shift = np.interp(T - GATE_SHIFT, ts, zs)
    err, err_s = (z - Z) / Z, (z_shift - Z) / Z
    return {"T": ts, "Z": zs, "T_exp": T.tolist(), "Z_exp": Z.tolist(), "error": err.tolist(),
            "error_shifted": err_s.tolist(), "max_error": float(np.max(np.abs(err))),
            "max_error_shifted": float(np.max(np.abs(err_s))), "wall_s": wall, "fluid": sim.fluid_count(),
            "particles_across": a / float(sc["sph"]["spacing"]), "steps": sim.step_count,
            "substeps_last": sim.last_substeps}


def hydrostatic_error(sim):
    """The pressure of the fluid against depth in rows of one spacing, against rho0 |g| (H - y),
    H the free surface (the top row plus half a spacing). Returns (the largest row error over
    rho0 |g| H, the rows as (y, p, p_ref))."""
    h = sim.fluid_host(("pos", "sph_p"))
    up = sim.up
    y = h["pos"] @ up
    p = h["sph_p"].astype(np.float64)
    dx = sim.dx
    g = float(np.linalg.norm(sim.gravity))
    H = float(y.max()) + 0.5 * dx
    lo = float(y.min()) - 0.5 * dx
    rows = np.floor((y - lo) / dx).astype(int)
    prof = []
    for r in np.unique(rows):
        m = rows == r
        yy = float(y[m].mean())
        prof.append((yy, float(p[m].mean()), sim.rho0 * g * (H - yy)))
    prof = np.array(prof)
    err = float(np.max(np.abs(prof[:, 1] - prof[:, 2])) / (sim.rho0 * g * (H - lo)))
    return err, prof
