"""Every registered kernel compiles for real NVIDIA GPUs (sm_90 and sm_80), no GPU needed.

The rest of the suite runs the CUDA backend on numba's simulator, which executes kernels as
Python: it cannot see what NVVM rejects. ``particlesim.backend.ptx_check`` records the
argument types of every launch of the built-in scenes (and their option variants) on the
simulator, adds explicit specs for kernels no scene reaches, and compiles each kernel to PTX
and native code. The simulator flag is read when numba is imported, so the check runs in a
subprocess with ``NUMBA_ENABLE_CUDASIM=0`` (it starts its own simulator subprocess for the
recording).
"""
import importlib.util
import json
import os
import subprocess
import sys

import pytest


def _toolchain_missing():
    for mod in ("numba.cuda", "cuda.bindings.nvjitlink"):
        try:
            if importlib.util.find_spec(mod) is None:
                return f"{mod} is not installed"
        except ModuleNotFoundError:
            return f"{mod} is not installed"
    return None


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    missing = _toolchain_missing()
    if missing:
        pytest.skip(f"no CUDA compiler toolchain ({missing}; pip install numba-cuda[cu13])")
    out = tmp_path_factory.mktemp("ptx") / "report.json"
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="0")
    p = subprocess.run([sys.executable, "-m", "particlesim.backend.ptx_check", "--json", str(out)],
                       env=env, capture_output=True, text=True, timeout=1800)
    if not out.exists():
        pytest.fail(f"ptx_check wrote no report (exit {p.returncode}):\n{p.stderr[-6000:]}")
    rep = json.loads(out.read_text())
    rep["_stderr"] = p.stderr
    rep["_returncode"] = p.returncode
    return rep


def test_every_registered_kernel_is_reached(report):
    from particlesim.backend import registry
    from particlesim import kernels, models  # noqa: F401

    assert report["unreached"] == [], (
        "kernels no scene launches and without an explicit spec in ptx_check.EXPLICIT: "
        + ", ".join(report["unreached"]))
    # the CPU-only kernels (call sites gated to the CPU backend) are named, with the reason, in the report
    # the package's kernels (a test module may have registered its own in this process)
    names = {k for k, f in {**registry.KERNELS, **registry.TILE_KERNELS}.items()
             if f.__module__.startswith("particlesim.")} - set(report["cpu_only"])
    compiled = {(r["kernel"], r["precision"]) for r in report["results"] if r["error"] is None}
    for name in sorted(names):
        for precision in ("float32", "float64"):
            assert (name, precision) in compiled, f"{name} ({precision}) was not compiled"


def test_every_kernel_compiles_and_assembles(report):
    lines = [f"{f['kernel']} ({f['precision']}, args {f['args']}, from {', '.join(f['sources'][:3])}): {f['error']}"
             for f in report["failed"]]
    assert not lines, "kernels that do not compile for the GPU:\n" + "\n".join(lines)
    assert not report["scene_problems"], "scenes that failed while recording:\n" + "\n".join(report["scene_problems"])
    assert report["ok"] and report["_returncode"] == 0, report["_stderr"][-4000:]
    for r in report["results"]:
        for arch in report["arches"]:
            # ptxas reported on the entry function: a register count proves native code was made
            assert r[arch]["registers"] and r[arch]["registers"] > 0, (r["kernel"], arch, r[arch])
