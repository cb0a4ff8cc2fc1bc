"""Deterministic device reductions over the live particles: tile partials, reduced level by level.

The first level is a model's per-tile kernel (``k_tile_kinetic``, ``k_tile_max_speed2``, ...,
:mod:`particlesim.kernels.reduce`): one thread per tile writes one partial. On the CPU there
are 64 tiles (one per few cores' worth of work: long sequential tiles) and the host adds the
64 partials, as it always has. On CUDA a tile is :data:`CUDA_TILE` particles, so the first level
runs ``n / 32`` threads (1M particles: 32,768 instead of 64), and each further level reduces
32 partials per thread on the device (``k_tile_sum_partials`` in float64, ``k_tile_max_partials``,
``k_tile_min_index``) until at most :data:`HOST_MAX` are left for the host. The tiling is a
function of ``n`` and the backend alone, so every run gives the same bits.

Partial buffers are kept between calls (grown, never shrunk): a check step allocates nothing
once the largest ``n`` has been seen.
"""
import numpy as np

#: particles per tile of a CUDA first level, partials per thread of a later level
CUDA_TILE = 32
#: at most this many partials go to the host
HOST_MAX = 64

#: level-2+ kernel of each kind of reduction
_NEXT = {"sum": "k_tile_sum_partials", "sum3": "k_tile_sum_partials3", "max": "k_tile_max_partials",
         "min_index": "k_tile_min_index"}


class TileReduction:
    """Tile layout and partial buffers of the reductions of one engine (one backend).

    Parameters
    ----------
    be : Backend
    ks : KernelSet of ``be``
    """

    def __init__(self, be, ks):
        self.be, self.ks = be, ks
        self._buffers = {}

    def tiles(self, n):
        """(tile, nt) of a first level over ``n`` particles (nt >= 1)."""
        n = max(int(n), 1)
        tile = CUDA_TILE if self.be.name == "cuda" else max(1, -(-n // HOST_MAX))
        return tile, -(-n // tile)

    def _buffer(self, key, rows, m, dtype):
        a = self._buffers.get(key)
        # the simulator's array shapes take no negative index
        if a is None or a.shape[a.ndim - 1] < m:
            shape = (rows, max(m, 64)) if rows > 1 else (max(m, 64),)
            a = self._buffers[key] = self.be.empty(shape, dtype)
        return a

    def partials(self, kind, nt, dtype):
        """A first-level partial buffer for ``nt`` tiles: ``(nt,)``, or ``(3, nt)`` for 'sum3'."""
        return self._buffer((kind, 0, np.dtype(dtype).str), 3 if kind == "sum3" else 1, nt, dtype)

    def finish(self, kind, part, nt):
        """The host array of the last level's partials (at most :data:`HOST_MAX`, ``(3, m)`` for
        'sum3') after reducing ``part[..., :nt]`` on the device; the caller adds (or maxes) them."""
        level = 1
        while nt > HOST_MAX:
            m = -(-nt // CUDA_TILE)
            dtype = np.int64 if kind == "min_index" else (part.dtype if kind == "max" else np.float64)
            out = self._buffer((kind, level, np.dtype(dtype).str), 3 if kind == "sum3" else 1, m, dtype)
            self.ks.launch(_NEXT[kind], m, part, nt, CUDA_TILE, out)
            part, nt, level = out, m, level + 1
        return self.be.to_host(part)[..., :nt]
