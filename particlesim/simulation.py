"""The run: ``Simulation(scene)`` builds the model the scene names (see :mod:`particlesim.engine`).

>>> import particlesim as ps
>>> sim = ps.Simulation(ps.load_scene("cube"), backend="cpu")
>>> sim.run(100)
>>> state = sim.host_state()       # dict of NumPy arrays, positions as (n, 3)

This module keeps the names the package has always exported; the engine lives in
:mod:`particlesim.engine`, the models in :mod:`particlesim.models`.
"""
from .engine import (Engine, EnergyBlowUp, EnergyWarning, SimulationError, TimeStepWarning,  # noqa: F401
                     make_simulation)
from .model_registry import MODELS, register_model  # noqa: F401
from .models.particles import initial_particles  # noqa: F401

#: ``Simulation(scene, backend=..., precision=...)``: the scene's model on a backend
Simulation = Engine
