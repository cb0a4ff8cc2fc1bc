"""Live-tunable parameters: model constants a running simulation changes between steps.

A model lists its tunables in ``tunable_parameters()`` (a list of :class:`Tunable`); the
engine's :meth:`~particlesim.engine.Engine.tunables` and
:meth:`~particlesim.engine.Engine.set_tunable` use it. A tunable's setter writes the new value
into the small device parameter arrays the kernels already read (DEM ``mp`` and ``ip``, the boids'
``bp``) or the host values the step reads (Reeves' emission rates), and re-derives what depends
on it (the contact time, the substeps, a restitution's dashpot): the next step runs as a fresh run
with that value would, and nothing is recompiled. Under MPI every rank must make the same calls.

>>> sim.tunables()["stiffness"]
{'value': 1.0, 'min': 0.01, 'max': 100.0, 'label': 'normal stiffness k_n (force/length)'}
>>> sim.set_tunable("stiffness", 2.0)
"""
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np


@dataclass
class Tunable:
    """One parameter: ``get()`` -> its value now, ``put(value)`` applies a new one (already
    checked to lie in ``[lo, hi]``); ``label`` says what it is, with its units."""

    name: str
    label: str
    lo: float
    hi: float
    get: Callable[[], float]
    put: Callable[[float], None]


def _of(sim):
    """name -> Tunable of ``sim`` (none for a model that declares no ``tunable_parameters``)."""
    declare = getattr(sim, "tunable_parameters", None)
    return {t.name: t for t in (declare() if declare is not None else [])}


def describe(sim):
    """``{name: {"value", "min", "max", "label"}}`` of the model's tunables (plain floats)."""
    return {name: {"value": float(t.get()), "min": float(t.lo), "max": float(t.hi), "label": t.label}
            for name, t in _of(sim).items()}


def set_value(sim, name, value):
    """Apply ``value`` to tunable ``name``: KeyError for an unknown name (listing the known
    ones), ValueError for a value that is not a finite number in ``[min, max]``."""
    known = _of(sim)
    if name not in known:
        listed = ", ".join(sorted(known)) or "none"
        raise KeyError(f"unknown tunable {name!r} for model {sim.model_name!r} (tunables: {listed})")
    t = known[name]
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"tunable {name!r}: expected a number, got {value!r}") from None
    if not math.isfinite(v) or not (t.lo <= v <= t.hi):
        raise ValueError(f"tunable {name!r}: {value!r} is outside [{t.lo:g}, {t.hi:g}]")
    t.put(v)


def put_entries(be, dev, dtype, entries):
    """Write ``entries`` ({index: value}) into the 1-D device array ``dev`` in place: the kernels
    keep reading the same array, so no launcher changes and nothing is recompiled."""
    host = np.array(be.to_host(dev), dtype=np.float64)
    for k, v in entries.items():
        host[k] = v
    be.copy_into(dev, np.ascontiguousarray(host, dtype))



def retune_scene(sim, section, key, value):
    """Make ``sim.scene`` say ``[section] key = value``: the scene rebuilt from its text with
    one more override, so whatever reads the scene (the energy, the time-step check) sees the
    live value and a checkpoint (scene text plus overrides) resumes with it."""
    from .scene import scene_from_text
    sc = sim.scene
    if getattr(sim, "_tunables_origin", None) is None:
        sim._tunables_origin = sc
    v = np.asarray(value, np.float64)
    text_value = "[" + ", ".join(repr(float(x)) for x in v) + "]" if v.ndim else repr(float(v))
    # a second change of the same key replaces the first
    overrides = tuple(o for o in sc.overrides if o.split("=", 1)[0].strip() != f"{section}.{key}")
    sim.scene = scene_from_text(sc.text, sc.source, overrides + (f"{section}.{key}={text_value}",))


def origin(sim):
    """The scene the run was built from, before any tunable changed it: the sliders' ranges
    come from its values, so that they stay put while the values move."""
    return getattr(sim, "_tunables_origin", None) or sim.scene
