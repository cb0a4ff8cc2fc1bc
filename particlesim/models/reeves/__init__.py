"""Reeves (1983) particle systems (:class:`ReevesSimulation`), with the emitter and life-cycle
kernels beside it (:mod:`.emitters`, :mod:`.lifecycle`) and its scene sections (:mod:`.schema`)."""
from . import emitters, lifecycle  # noqa: F401  (register the algorithms)
from .model import ReevesSimulation, emission_count, shape_area, user_attribute  # noqa: F401
