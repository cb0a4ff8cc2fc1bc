"""Counter-based random numbers, usable in kernels on both targets *and* on NumPy arrays.

A draw is a pure function of ``(seed, id, purpose, step, lane)``: no generator state, so
the same particle gets the same numbers on CPU or GPU, with any thread count or rank
count. The mixer is a 32-bit integer hash (a "lowbias32" variant, multipliers
0x21f0aaad and 0x735a2d97) applied in int64 arithmetic with masking after every
multiply; both multipliers are below 2**31, so no product overflows int64 and the same
source gives the same bits in numba (CPU and CUDA), the CUDA simulator and NumPy.

``purpose`` separates independent streams (emission position, velocity, colour ...);
``lane`` picks one of several draws for the same counters.
"""
from ..backend.registry import device, kernel

MASK32 = 0xFFFFFFFF


@device
def hash32(x):
    x = x & MASK32
    x = x ^ (x >> 16)
    x = (x * 0x21F0AAAD) & MASK32
    x = x ^ (x >> 15)
    x = (x * 0x735A2D97) & MASK32
    x = x ^ (x >> 15)
    return x


@device
def rand_bits(seed, ident, purpose, step, lane):
    """32 random bits for the counters (each counter is taken modulo 2**32)."""
    h = hash32(seed ^ 0x5BD1E995)
    h = hash32(h ^ (ident & MASK32))
    h = hash32(h ^ ((ident >> 32) & MASK32) ^ (purpose << 8) ^ lane)
    h = hash32(h ^ (step & MASK32))
    return h


@device
def rand_uniform(seed, ident, purpose, step, lane):
    """Uniform in [0, 1) with 24 random bits: exact (and < 1) in float32 and float64."""
    return real(rand_bits(seed, ident, purpose, step, lane) >> 8) * real(5.9604644775390625e-08)  # noqa: F821


@device
def rand_normal(seed, ident, purpose, step, lane):
    """Standard normal by Box-Muller from lanes ``2*lane`` and ``2*lane + 1``."""
    u1 = rand_uniform(seed, ident, purpose, step, 2 * lane)
    u2 = rand_uniform(seed, ident, purpose, step, 2 * lane + 1)
    r = math.sqrt(real(-2.0) * math.log(real(1.0) - u1))  # noqa: F821
    return r * math.cos(real(6.283185307179586) * u2)  # noqa: F821


@kernel
def k_rand_uniform(i, seed, ids, purpose, step, lane, out):
    """out[i] = rand_uniform(seed, ids[i], purpose, step, lane)."""
    out[i] = rand_uniform(seed, ids[i], purpose, step, lane)


@kernel
def k_rand_normal(i, seed, ids, purpose, step, lane, out):
    out[i] = rand_normal(seed, ids[i], purpose, step, lane)
