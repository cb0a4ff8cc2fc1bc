"""``particlesim plot FILE.h5 [names]``: the observables of a trajectory against time, as a PNG.

One panel per observable (the thermo log: energies, counts, order parameters...), sharing the
time axis, so a user looks at a run instead of writing matplotlib.
"""
import os

import numpy as np

from .io import Trajectory


class PlotError(ValueError):
    """A plot that cannot be made; the message names the file and the problem."""


def plot_observables(path, out, names=None, title=None):
    """Draw the observables ``names`` (default: all) of trajectory ``path`` against time into the
    PNG ``out``; returns the names drawn."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with Trajectory(path) as t:
        have = list(t.observable_names)
        if not have:
            raise PlotError(f"{path}: the trajectory has no observables")
        names = list(names) if names else have
        unknown = [n for n in names if n not in have]
        if unknown:
            raise PlotError(f"{path}: no observable {unknown[0]!r}; the file has: {', '.join(have)}")
        series = {n: t.observable(n) for n in names}
    fig, axes = plt.subplots(len(names), 1, sharex=True, figsize=(7, 1.8 * len(names) + 0.8), squeeze=False)
    for ax, name in zip(axes[:, 0], names):
        _, time, value = series[name]
        ax.plot(time, value, lw=1.2, marker="." if len(time) < 60 else None)
        ax.set_ylabel(name.replace("_", " "), fontsize=8)
        ax.grid(alpha=0.3)
        v = np.asarray(value, float)
        if np.all(v > 0) and v.max() > 100 * v.min():
            ax.set_yscale("log")
    axes[-1, 0].set_xlabel("time")
    fig.suptitle(title or os.path.basename(str(path)), fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return names


def observables_table(path, names=None, rows=12):
    """The observables as a text table: ``rows`` samples evenly spread over the run."""
    with Trajectory(path) as t:
        names = list(names) if names else list(t.observable_names)
        if not names:
            return "observables: none"
        step, time, _ = t.observable(names[0])
        pick = np.unique(np.linspace(0, len(step) - 1, min(rows, len(step))).round().astype(int)) if len(step) else []
        cols = {n: t.observable(n)[2] for n in names}
    head = f"{'step':>8} {'time':>10} " + " ".join(f"{n[:14]:>14}" for n in names)
    lines = [head]
    for k in pick:
        lines.append(f"{int(step[k]):>8} {time[k]:>10.4g} "
                     + " ".join(f"{cols[n][k]:>14.6g}" if k < len(cols[n]) else f"{'':>14}" for n in names))
    return "\n".join(lines)
