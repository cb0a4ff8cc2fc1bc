"""The on-disk kernel cache: a second process loads machine code instead of compiling,
and nothing that changes the code can load a stale entry."""
import json
import os
import subprocess
import sys

import numpy as np

from particlesim.backend import cache, get_backend

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

_CHILD = r"""
import json, sys
import numpy as np
from particlesim.backend import get_backend
be = get_backend("cpu")
ks = be.kernel_set(PRECISION, dict(BINDINGS))
x = np.zeros(1001, np.int64)
x[:1000] = np.arange(1000)
ks.launch("k_scan_exclusive", 1, x, 1000)
out = x
lk = ks.launcher("k_scan_exclusive")
print(json.dumps({"hits": sum(lk.stats.cache_hits.values()), "misses": sum(lk.stats.cache_misses.values()),
                  "total": int(out[-1]), "file": lk.py_func.__code__.co_filename}))
"""


def _child(tmp_path, bindings, precision="float64"):
    env = dict(os.environ, PARTICLESIM_CACHE_DIR=str(tmp_path), PYTHONPATH=ROOT)
    src = _CHILD.replace("BINDINGS", repr(bindings)).replace("PRECISION", repr(precision))
    r = subprocess.run([sys.executable, "-c", src], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_second_process_loads_from_cache(tmp_path):
    # the signature of k_scan_exclusive is found from the registry; any bound name works
    first = _child(tmp_path, {})
    second = _child(tmp_path, {})
    assert first["misses"] == 1 and first["hits"] == 0
    assert second["hits"] == 1 and second["misses"] == 0
    assert first["total"] == second["total"] == 1000 * 999 // 2
    assert first["file"] == second["file"] and first["file"].startswith(str(tmp_path))
    # a binding the kernel does not reach changes nothing it runs: the same file, loaded
    unrelated = _child(tmp_path, {"cell_hash": "morton_hash"})
    assert unrelated["file"] == first["file"] and unrelated["hits"] == 1 and unrelated["misses"] == 0
    # another float type is other machine code: another file, compiled afresh
    other = _child(tmp_path, {}, "float32")
    assert other["file"] != first["file"] and other["misses"] == 1


def test_kernel_sets_share_the_launchers_of_the_same_code():
    """One launcher per (kernel, float type, bindings it reaches) in a process: the sort and
    scan passes of every scene compile once, a kernel that reaches a binding once per target."""
    be = get_backend("cpu")
    a = be.kernel_set("float64", {"cell_hash": "linear_hash"})
    b = be.kernel_set("float64", {"cell_hash": "morton_hash"})
    assert a.launcher("k_scan_exclusive") is b.launcher("k_scan_exclusive")
    assert a.launcher("k_hash") is not b.launcher("k_hash")          # reaches cell_hash
    assert be.kernel_set("float32", {}).launcher("k_scan_exclusive") is not a.launcher("k_scan_exclusive")


def test_digest_follows_the_code_the_kernel_reaches(monkeypatch):
    from particlesim.backend import registry

    def make(src):
        ns = {}
        exec(src, ns)
        return ns

    a = make("def zz_helper(x):\n    return x\ndef zz_other(x):\n    return x\n"
             "def k_zz(i, out):\n    out[i] = zz_helper(i)\n")
    b = make("def zz_helper(x):\n    return x + 1\n")
    c = make("def zz_other(x):\n    return -x\n")
    monkeypatch.setitem(registry.KERNELS, "k_zz", a["k_zz"])
    monkeypatch.setitem(registry.DEVICE, "zz_helper", a["zz_helper"])
    monkeypatch.setitem(registry.DEVICE, "zz_other", a["zz_other"])
    d0 = cache.kernel_digest("k_zz", {}, "set")
    monkeypatch.setitem(registry.DEVICE, "zz_other", c["zz_other"])
    assert cache.kernel_digest("k_zz", {}, "set") == d0       # not reached: entry stays valid
    monkeypatch.setitem(registry.DEVICE, "zz_helper", b["zz_helper"])
    assert cache.kernel_digest("k_zz", {}, "set") != d0       # reached: a new entry
    monkeypatch.setitem(registry.DEVICE, "zz_helper", a["zz_helper"])
    assert cache.kernel_digest("k_zz", {}, "set") == d0
    # a binding that sends the call elsewhere is another entry
    assert cache.kernel_digest("k_zz", {"zz_helper": "zz_other"}, "set") != d0
    assert cache.kernel_digest("k_zz", {}, "other set") != d0


def test_cache_off_compiles_in_memory(monkeypatch, tmp_path):
    monkeypatch.setenv("PARTICLESIM_CACHE", "0")
    monkeypatch.setenv("PARTICLESIM_CACHE_DIR", str(tmp_path))
    assert cache.launcher_path("d" * 64, "k_x", "def launch_k_x(_n_):\n    pass\n") is None
    assert not any(tmp_path.iterdir())
    monkeypatch.setenv("PARTICLESIM_CACHE", "1")
    p = cache.launcher_path("d" * 64, "k_x", "def launch_k_x(_n_):\n    pass\n")
    assert p is not None and open(p).read().startswith("def launch_k_x")
    # the same content is not rewritten, so numba's source stamp stays valid
    st = os.stat(p)
    assert cache.launcher_path("d" * 64, "k_x", "def launch_k_x(_n_):\n    pass\n") == p
    assert os.stat(p).st_mtime_ns == st.st_mtime_ns
    be = get_backend("cpu")
    assert be.kernel_set("float64").digest != be.kernel_set("float32").digest
    np.testing.assert_equal(len(be.kernel_set("float64").digest), 64)
