"""Host round trips and device allocations per step on the CUDA backend (issue 18).

Every device-to-host copy and every device allocation is counted at the lowest level the
backend reaches (``numba.cuda.to_device`` / ``device_array`` / ``device_array_like``, the
device array's ``copy_to_host`` and element reads), so a copy that bypasses
:class:`particlesim.backend.Backend` is counted too. Checks and output are kept out of the
measured steps (``check_every`` beyond them, no writer): they read results on purpose.

Plain DEM (``cube`` with the 27-cell loop every step: ``[collisions] skin = 0``), boids, the
Vicsek model and a Reeves fountain need no copy and no allocation: a Reeves step keeps its live
count on the device (births at the device count, deaths by deferred compaction, launches over a
host bound of the count). With ``[[division]]`` rules one copy a step is left: the children's
count, which sizes the capacity, with the id-overflow flag and the live count in the same copy.
"""
import threading

import numpy as np
import pytest

from devices import cuda_available
import particlesim as ps
from particlesim.backend import get_backend
from particlesim.scene import scene_from_text

pytestmark = pytest.mark.skipif(not cuda_available(), reason="no CUDA GPU and NUMBA_ENABLE_CUDASIM is not set")


class DeviceTraffic:
    """Counts device-to-host copies and device allocations while ``active``."""

    def __init__(self, monkeypatch, be):
        self.copies, self.allocs, self.active = [], [], False
        cuda = be.target.cuda
        for name in ("to_device", "device_array", "device_array_like"):
            monkeypatch.setattr(cuda, name, self._counted(getattr(cuda, name), self.allocs, name))
        cls = type(be.empty(1, np.int32))
        monkeypatch.setattr(cls, "copy_to_host", self._counted(cls.copy_to_host, self.copies, "copy_to_host"))
        get = cls.__getitem__

        def getitem(arr, idx):
            out = get(arr, idx)
            # a scalar read on the host is a copy to the host; the simulator runs kernel
            # threads as Python threads, whose reads are the kernel's own
            if (self.active and not hasattr(out, "copy_to_host")
                    and threading.current_thread() is threading.main_thread()):
                self.copies.append("element read")
            return out
        monkeypatch.setattr(cls, "__getitem__", getitem)

    def _counted(self, fn, log, name):
        def wrapper(*a, **k):
            if self.active:
                log.append(name)
            return fn(*a, **k)
        return wrapper


def _scene(name, replace=(), overrides=()):
    with open(f"{ps.__path__[0]}/scenes/{name}.toml") as f:
        text = f.read()
    for old, new in replace:
        assert old in text, old
        text = text.replace(old, new)
    return scene_from_text(text, f"{name}.toml", ["scene.check_every=1000000", *overrides])


def _traffic(monkeypatch, sc, warm=2, steps=2):
    be = get_backend("cuda")
    sim = ps.make_simulation(sc, backend="cuda")
    sim.step(warm)                  # first launches, the energy reference, buffers sized
    t = DeviceTraffic(monkeypatch, be)
    t.active = True
    sim.step(steps)
    t.active = False
    return t, sim


@pytest.mark.parametrize("name,overrides", [
    ("cube", ["particles.count=64", "collisions.skin=0"]),
    ("flock", ["particles.count=64"]),
    ("vicsek", ["particles.count=64"]),
])
def test_plain_steps_on_cuda_need_no_copy_and_no_allocation(monkeypatch, name, overrides):
    t, sim = _traffic(monkeypatch, _scene(name, overrides=overrides), warm=1)
    assert sim.n == 64
    assert t.copies == [] and t.allocs == []


def test_reeves_steps_on_cuda_copy_and_allocate_nothing(monkeypatch):
    sc = _scene("fountain", [("rate_mean = 400.0", "rate_mean = 8.0"),
                             ("rate_variance = 100.0", "rate_variance = 2.0")])
    t, sim = _traffic(monkeypatch, sc, steps=3)
    assert t.allocs == [] and t.copies == []
    # the count was left on the device; reading it (one copy) gives the particles a CPU run has
    assert not sim.state.n_known
    ref = ps.make_simulation(sc, backend="cpu")
    ref.step(2 + 3)
    assert sim.state.n == ref.state.n > 0
    got, want = sim.state.to_host(["id", "pos"]), ref.state.to_host(["id", "pos"])
    np.testing.assert_array_equal(got["id"], want["id"])
    np.testing.assert_allclose(got["pos"], want["pos"], rtol=1e-5, atol=1e-6)


def test_reeves_division_on_cuda_allocates_nothing_and_reads_two_counts(monkeypatch):
    """fireworks: shells every step, each splitting into a few sparks when it dies."""
    sc = _scene("fireworks", [("rate_mean = 0.03 ", "rate_mean = 1.0 "), ("count_mean = 300.0", "count_mean = 6.0"),
                              ("count_variance = 100.0", "count_variance = 2.0")])
    t, sim = _traffic(monkeypatch, sc, warm=3, steps=2)
    assert sim.n > 0
    assert t.allocs == []
    # per step: (children, id overflow, live count) in one copy; compaction leaves its count on the device
    assert t.copies == ["copy_to_host"] * 2
