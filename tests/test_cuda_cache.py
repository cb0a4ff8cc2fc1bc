"""CUDA launchers load from the disk cache in a later process (a real GPU only).

The simulator has no cache, so this runs where ``gpu/check.sh`` runs the suite on a device.
Two fresh processes share one cache directory: the first compiles and saves, the second loads
every launcher it uses (numba-cuda's per-dispatcher hit and miss counts) and gives the same
particles.
"""
import json
import os
import subprocess
import sys

import pytest

from devices import cuda_available, simulated

pytestmark = pytest.mark.skipif(simulated() or not cuda_available(),
                                reason="needs a real CUDA GPU (the simulator has no disk cache)")

SCRIPT = r"""
import json, sys
import numpy as np
import particlesim as ps
from particlesim.backend import get_backend
from particlesim.scene import load_scene
sc = load_scene("cube", ["particles.count=512", "scene.check_every=1000000"])
sim = ps.make_simulation(sc, backend="cuda")
sim.step(20)
hits = misses = 0
from particlesim.backend import compiler
for lk in compiler._SHARED.values():
    st = getattr(lk, "stats", None)
    if st is not None:
        hits += sum(st.cache_hits.values())
        misses += sum(st.cache_misses.values())
pos = sim.state.to_host(["pos"])["pos"]
print(json.dumps({"hits": hits, "misses": misses, "sum": float(np.abs(pos).sum())}))
"""


def _run(cache_dir):
    env = {**os.environ, "PARTICLESIM_CACHE_DIR": str(cache_dir), "PARTICLESIM_CACHE": "1",
           "NUMBA_ENABLE_CUDASIM": "0", "PYTHONPATH": os.pathsep.join(sys.path)}
    r = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_cuda_launchers_load_from_the_disk_cache_in_a_later_process(tmp_path):
    first = _run(tmp_path)
    second = _run(tmp_path)
    assert first["misses"] > 0 and first["hits"] == 0
    assert second["hits"] >= first["misses"] and second["misses"] == 0
    assert second["sum"] == first["sum"]
