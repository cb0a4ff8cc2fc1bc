"""Thread defaults (particlesim/__init__.py, issue 17): OpenMP sleeps instead of spinning unless the
user chose otherwise, the opt-out, the per-rank thread count, and the summary a run prints."""
import os
import subprocess
import sys

import particlesim as ps


def test_defaults_fill_only_what_the_user_left_unset():
    env = {"OMP_WAIT_POLICY": "ACTIVE"}
    done = ps.configure_threads(env)
    assert env["OMP_WAIT_POLICY"] == "ACTIVE"          # the user's choice stands
    assert env["KMP_BLOCKTIME"] == "0" and done == {"KMP_BLOCKTIME": "0"}
    env = {}
    assert ps.configure_threads(env) == ps.THREAD_DEFAULTS and env == ps.THREAD_DEFAULTS
    env = {"PARTICLESIM_THREAD_DEFAULTS": "0"}
    assert ps.configure_threads(env) == {} and env == {"PARTICLESIM_THREAD_DEFAULTS": "0"}


def test_import_sets_the_wait_policy_before_the_threading_layer_starts():
    """A fresh interpreter: importing particlesim sets OMP_WAIT_POLICY=PASSIVE (the layer, started
    by the first parallel call, reads it), and the summary names the layer and the policy."""
    code = ("import os, particlesim as ps; print(os.environ['OMP_WAIT_POLICY']); "
            "print(ps.thread_summary())")
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "PARTICLESIM_THREAD_DEFAULTS")}
    env["NUMBA_NUM_THREADS"] = "1"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    policy, summary = out.stdout.split("\n")[:2]
    assert policy == "PASSIVE"
    assert summary.startswith("1 thread (") and ("omp, OMP_WAIT_POLICY=PASSIVE" in summary
                                                or "tbb" in summary or "workqueue" in summary), summary



def test_no_change_once_the_layer_runs():
    """Once numba's layer runs, OpenMP's settings are fixed: configure_threads changes nothing."""
    import numba
    numba.get_num_threads()   # starts the layer
    saved = {k: os.environ.pop(k, None) for k in ps.THREAD_DEFAULTS}
    try:
        assert ps.configure_threads() == {}
        assert all(k not in os.environ for k in ps.THREAD_DEFAULTS)
    finally:
        os.environ.update({k: v for k, v in saved.items() if v is not None})


def test_rank_threads_keep_ranks_times_threads_within_the_cores():
    cores = ps.available_cores()
    assert cores == len(os.sched_getaffinity(0))
    for ranks in (1, 2, 3, cores, 4 * cores):
        t = ps.rank_threads(ranks)
        assert t >= 1 and (ranks * t <= cores or t == 1)
