"""Host-side counter-based random numbers: the kernels' own functions applied to NumPy arrays.

:mod:`particlesim.kernels.random` is written so that its source runs unchanged on NumPy
int64 arrays; this module calls it that way, so host draws (initial lattice jitter,
random starts) are bit-identical to what a kernel would draw for the same counters.
"""
import types as _types

import numpy as np

from .kernels import random as _kr

#: purpose codes: independent streams for independent uses (kernels use the same numbers)
JITTER = 1
VELOCITY = 2
POSITION = 3


class _HostReal:
    """``real(x)`` for the host: float64 arrays."""

    def __call__(self, x):
        return np.asarray(x, dtype=np.float64)


_ns = dict(vars(_kr))
_ns.update(real=_HostReal())
_ns["math"] = np          # np.sqrt/log/cos act elementwise like math's
for _name in ("hash32", "rand_bits", "rand_uniform", "rand_normal"):
    _f = getattr(_kr, _name)
    _ns[_name] = _types.FunctionType(_f.__code__, _ns, _name)


def uniform(seed, ids, purpose, step=0, lane=0):
    """Uniform in [0, 1) (24 bits), as float64, for an array of ids."""
    ids = np.asarray(ids, dtype=np.int64)
    return _ns["rand_uniform"](np.int64(seed), ids, np.int64(purpose), np.int64(step), np.int64(lane))


def normal(seed, ids, purpose, step=0, lane=0):
    ids = np.asarray(ids, dtype=np.int64)
    return _ns["rand_normal"](np.int64(seed), ids, np.int64(purpose), np.int64(step), np.int64(lane))


def bits(seed, ids, purpose, step=0, lane=0):
    ids = np.asarray(ids, dtype=np.int64)
    return _ns["rand_bits"](np.int64(seed), ids, np.int64(purpose), np.int64(step), np.int64(lane))

