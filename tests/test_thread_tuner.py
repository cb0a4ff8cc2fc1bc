"""The adaptive thread count (particlesim/thread_tuner.py): its decisions from step times, and
that a run whose count changes between steps gives the same bits."""
import numba

from particlesim import thread_tuner as T


class FakeNumba:
    def __init__(self, n):
        self.n = n

    def get_num_threads(self):
        return self.n

    def set_num_threads(self, k):
        self.n = k


def _tuner(full=2):
    t = T.ThreadTuner()
    t._numba = FakeNumba(full)
    return t


def _run(t, seconds_at, steps):
    """``steps`` steps, each taking seconds_at[threads]; returns the thread count of each step."""
    used = []
    with t.stepping():
        for _ in range(steps):
            k = t._numba.get_num_threads()
            used.append(k)
            t.record(seconds_at[k])
    return used


def test_a_quiet_machine_keeps_all_threads_and_probes_less_and_less_often():
    t = _tuner()
    used = _run(t, {2: 1.0, 1: 1.8}, 20000)
    assert t.threads == 2 and t.history == []
    assert used.count(1) == T.PROBE * t.probes
    # first probe after FIRST_INTERVAL steps, then the intervals double up to MAX_INTERVAL
    assert t.probes <= 2 + 20000 // T.MAX_INTERVAL + 4
    assert used.count(1) / len(used) < 0.02


def test_a_loaded_machine_switches_to_one_thread_and_back_when_the_load_goes():
    t = _tuner()
    used = _run(t, {2: 1.0, 1: 0.9}, 2000)          # a busy process: one thread 10 % faster
    assert t.threads == 1 and t.history[0] == (T.FIRST_INTERVAL + T.PROBE, 1)
    assert used[-1] == 1
    used = _run(t, {2: 1.0, 1: 1.8}, 3000)          # the load is gone: back to two
    assert t.threads == 2 and t.history[-1][1] == 2


def test_within_the_margin_nothing_changes():
    t = _tuner()
    _run(t, {2: 1.0, 1: 0.99}, 5000)                # 1 % faster: noise, not a reason
    assert t.threads == 2 and t.history == []


def test_the_caller_count_is_restored_after_the_steps():
    t = _tuner()
    _run(t, {2: 1.0, 1: 0.5}, 1000)
    assert t.threads == 1 and t._numba.get_num_threads() == 2


def _gas_switching_threads():
    """test_dem's gas, 40 steps, with the tuner switching between 2 threads and 1 at every probe
    (fake step times: the probed count always looks twice as fast)."""
    import test_dem
    from particlesim.simulation import Simulation
    saved = T.FIRST_INTERVAL, T.PROBE
    T.FIRST_INTERVAL, T.PROBE = 4, 2
    try:
        sim = Simulation(test_dem.periodic_gas())
        tuner = sim.thread_tuner()
        assert tuner is not None and numba.get_num_threads() == 2
        orig = tuner.record
        tuner.record = lambda dt: orig(0.5 if tuner._probe is not None else 1.0)
        used = []
        step = sim._advance

        def spy():
            used.append(numba.get_num_threads())
            step()
        sim._advance = spy
        sim.step(40)
    finally:
        T.FIRST_INTERVAL, T.PROBE = saved
    assert len(tuner.history) >= 3 and 1 in used and 2 in used, (tuner.history, used)
    return {"pos": sim.host_state()["pos"]}


def test_a_run_that_changes_its_thread_count_gives_the_same_bits(tmp_path):
    """The gas of test_dem's thread test, its thread count switched between steps (2, 1, 2, ...):
    the bits of a one-thread run."""
    import numpy as np
    import test_dem
    from devices import in_threads
    runs = in_threads(tmp_path, "test_thread_tuner", "_gas_switching_threads", counts=(2,))
    np.testing.assert_array_equal(runs[2]["pos"], test_dem._gas_after_40_steps()["pos"])
