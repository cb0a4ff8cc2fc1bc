"""Counter-based random numbers: a value is a pure function of (seed, id, purpose, step).

No generator state is carried, so the same particle gets the same numbers whatever
backend, thread count or MPI rank draws them. The mixer is SplitMix64's finaliser
applied to a combination of the counters.
"""
import numpy as np

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_G = np.uint64(0x9E3779B97F4A7C15)

#: purpose codes: independent streams for independent uses
JITTER = 1
VELOCITY = 2
POSITION = 3


def _mix(z):
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def hash64(seed, ids, purpose, step=0):
    """uint64 hash of the counters; ``ids`` may be an array."""
    with np.errstate(over="ignore"):
        ids = np.asarray(ids, dtype=np.uint64)
        z = _mix(np.uint64(seed) * _G + np.uint64(purpose))
        z = _mix(z ^ (np.uint64(step) * _G))
        return _mix(z ^ ((ids + np.uint64(1)) * _G))


def uniform(seed, ids, purpose, step=0, lane=0):
    """Uniform doubles in [0, 1) (53 random bits); ``lane`` picks one of several draws per particle."""
    h = hash64(seed, np.asarray(ids, np.uint64) * np.uint64(8) + np.uint64(lane), purpose, step)
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)
