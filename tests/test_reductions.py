"""The device reductions (particlesim.reduction: the engine's kinetic energy, momentum, largest
speed and NaN check) equal NumPy's on both backends; on CUDA with more than HOST_MAX tiles, so
the partials take further levels on the device."""
import numpy as np

from particlesim.backend import get_backend
from particlesim.reduction import CUDA_TILE, HOST_MAX, TileReduction


def test_tile_reductions_match_numpy(backend):
    be = get_backend(backend)
    ks = be.kernel_set("float64")
    n = HOST_MAX * CUDA_TILE * 2 + 37            # CUDA: 130 tiles -> 5 partials -> the host
    rng = np.random.default_rng(2)
    vel = rng.normal(size=(3, n))
    inv_mass = rng.uniform(0.5, 2.0, n)
    pos = rng.uniform(size=(3, n))
    dvel, dinv, dpos = be.asarray(vel), be.asarray(inv_mass), be.asarray(pos)
    red = TileReduction(be, ks)
    tile, nt = red.tiles(n)
    assert nt == (-(-n // CUDA_TILE) if backend == "cuda" else HOST_MAX)

    out = red.partials("sum", nt, np.float64)
    ks.launch("k_tile_kinetic", nt, dvel, dinv, n, tile, out)
    ke = np.sum(red.finish("sum", out, nt))
    np.testing.assert_allclose(ke, np.sum(0.5 * np.sum(vel ** 2, axis=0) / inv_mass), rtol=1e-12)

    out = red.partials("sum3", nt, np.float64)
    ks.launch("k_tile_momentum", nt, dvel, dinv, n, tile, out)
    np.testing.assert_allclose(np.sum(red.finish("sum3", out, nt), axis=1), np.sum(vel / inv_mass, axis=1),
                               rtol=1e-10, atol=1e-12)

    out = red.partials("max", nt, np.float64)
    ks.launch("k_tile_max_speed2", nt, dvel, n, tile, out)
    assert np.max(red.finish("max", out, nt)) == np.max(np.sum(vel ** 2, axis=0))

    out = red.partials("min_index", nt, np.int64)
    ks.launch("k_tile_first_nonfinite", nt, dpos, dvel, n, tile, out)
    assert np.all(red.finish("min_index", out, nt) == -1)
    vel[1, n - 5] = np.nan
    pos[0, n - 40] = np.inf
    ks.launch("k_tile_first_nonfinite", nt, be.asarray(pos), be.asarray(vel), n, tile, out)
    bad = red.finish("min_index", out, nt)
    assert bad[bad >= 0].min() == n - 40
