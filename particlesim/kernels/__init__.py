"""The algorithm set, written once as per-element Python functions.

Importing this package registers every algorithm with :mod:`particlesim.backend.registry`;
:class:`particlesim.backend.compiler.KernelSet` compiles them for the CPU or for CUDA.
Array conventions: vectors are ``(3, capacity)`` arrays (structure of arrays: each
component contiguous), scalars per particle are ``(capacity,)``; ``n`` is the live count.
"""
from . import hashing, radix_sort, grid_sort, grid_atomic, neighbours, dem, integrate, reduce, compact, random  # noqa: F401
