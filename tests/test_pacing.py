"""dcdea_ros.pacing: the clock lock catches up without drift; overruns and resyncs are counted."""

import pytest
from hypothesis import given, strategies as st

from dcdea_ros.pacing import Histogram, Pacer


def run(pacer, wakes):
    for now in wakes:
        n = pacer.due(now)
        for _ in range(n):
            pacer.record_step(now, n == 1)
    return pacer


def test_on_time_wakes_take_one_step_each_without_overrun():
    p = Pacer(1e-3)
    p.start(0.0)
    run(p, [k * 1e-3 + 1e-5 for k in range(1, 1001)])
    assert p.steps_done == 1000 and p.overruns == 0


def test_late_wake_catches_up_every_due_step():
    p = Pacer(1e-3)
    p.start(0.0)
    run(p, [0.001, 0.002, 0.0075])  # woke 5.5 ms late
    assert p.steps_done == 7 and p.overruns == 1 and p.overrun_steps == 4


@given(st.lists(st.floats(0.0, 3e-3), min_size=1, max_size=300))
def test_no_drift_whatever_the_wake_pattern(gaps):
    """After any wake sequence the steps done equal the steps due: simulated time = wall time."""
    p = Pacer(1e-3, max_lag_s=1e9)
    p.start(0.0)
    now = 0.0
    for g in gaps:
        now += g
        run(p, [now])
    assert p.steps_done == int(now / 1e-3 + 1e-9)


def test_real_time_factor_scales_and_zero_means_always_due():
    p = Pacer(1e-3, real_time_factor=2.0)
    p.start(0.0)
    run(p, [0.01])
    assert p.steps_done == 20
    q = Pacer(1e-3, real_time_factor=0.0)
    q.start(0.0)
    assert q.due(0.0) == 1


def test_large_lag_resyncs_instead_of_bursting():
    p = Pacer(1e-3, max_lag_s=0.5)
    p.start(0.0)
    run(p, [0.001, 10.0])
    assert p.resyncs == 1 and p.steps_done == 2
    run(p, [10.001])
    assert p.steps_done == 3


def test_histogram_percentiles():
    h = Histogram()
    for i in range(100):
        h.add(i * 1e-4)  # 0 .. 9.9 ms
    assert h.percentile(0.5) == pytest.approx(4.9e-3, abs=2e-5)  # the 50th of 100 values
    assert h.max_s == pytest.approx(9.9e-3)
    assert h.percentile(0.99) <= h.max_s


def test_name_os_thread_is_visible_in_proc():
    import sys
    import threading
    from pathlib import Path

    from dcdea_ros.pacing import name_os_thread

    seen = {}

    def body():
        seen["ok"] = name_os_thread("dcdea_test_thr")
        seen["comm"] = Path(f"/proc/self/task/{threading.get_native_id()}/comm").read_text().strip()

    t = threading.Thread(target=body)
    t.start()
    t.join()
    if not sys.platform.startswith("linux"):
        assert seen["ok"] is False
    else:
        assert seen["ok"] and seen["comm"] == "dcdea_test_thr"
