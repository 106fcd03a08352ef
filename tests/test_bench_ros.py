"""The bench_ros wake-penalty probe runs and reports CPU times (no timing is asserted)."""

import math

from dcdea_ros.bench_ros import wake_penalty


def test_wake_penalty_reports_both_modes():
    res = wake_penalty("bare", n=20, sleep_s=1e-4)
    assert set(res) == {"core_step_cpu_warm_us", "core_step_cpu_after_sleep_us"}
    assert all(math.isfinite(v) and v > 0 for v in res.values())
