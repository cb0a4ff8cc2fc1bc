"""The shared algorithm set, written once as per-element Python functions.

Each model's own kernels live beside it (``particlesim/models/<model>/kernels.py``) and
register themselves the same way when the model package is imported.

Importing this package registers every algorithm with :mod:`particlesim.backend.registry`;
:class:`particlesim.backend.compiler.KernelSet` compiles them for the CPU or for CUDA.
Array conventions: vectors are ``(3, capacity)`` arrays (structure of arrays: each
component contiguous), scalars per particle are ``(capacity,)``; ``n`` is the live count.
"""
from . import hashing, radix_sort, grid_sort, grid_atomic, neighbours, integrate, reduce, compact, random  # noqa: F401
from . import render  # noqa: F401,E402  (rendering: particlesim.render)
from . import slabs  # noqa: F401,E402  (MPI slab decomposition: particlesim.mpi)
from . import sph  # noqa: F401,E402  (SPH smoothing kernels: particlesim.models.sph)
