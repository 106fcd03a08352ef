"""dcdea_ros.command_rules: every bad-input rule, without ROS."""

import math

import pytest
from hypothesis import given, strategies as st

from dcdea_ros.command_rules import ChannelGuard, CommandGuard, InputRules, Verdict


def guard(**kw):
    return ChannelGuard("top", InputRules(**kw))


def test_non_finite_rejected_and_last_good_held():
    g = guard()
    assert g.submit(1500.0, 0.0) == Verdict.ACCEPTED
    for bad in (math.nan, math.inf, -math.inf):
        assert g.submit(bad, 0.01) == Verdict.REJECTED_NON_FINITE
        assert g.value(0.01)[0] == 1500.0
    assert g.rejected_non_finite == 3 and g.accepted == 1


def test_negative_and_over_limit_clamped():
    g = guard(max_voltage_v=3000.0)
    assert g.submit(-5.0, 0.0) == Verdict.CLAMPED_NEGATIVE and g.value(0.0)[0] == 0.0
    assert g.submit(5000.0, 0.0) == Verdict.CLAMPED_OVER_LIMIT and g.value(0.0)[0] == 3000.0
    assert g.submit(3000.0, 0.0) == Verdict.ACCEPTED
    assert (g.clamped_negative, g.clamped_over_limit) == (1, 1)


def test_timeout_holds_then_ramps_linearly_to_zero_and_recovers():
    g = guard(command_timeout_s=0.2, timeout_ramp_v_per_s=10000.0)
    g.submit(3000.0, 1.0)
    assert g.value(1.19) == (3000.0, False)
    v, started = g.value(1.25)
    assert started and v == pytest.approx(3000.0 - 10000.0 * 0.05)
    assert g.value(1.3)[0] == pytest.approx(2000.0) and g.timeouts == 1
    assert g.value(1.6) == (0.0, False)
    g.submit(1000.0, 1.7)
    assert g.value(1.7) == (1000.0, False) and not g.timed_out


def test_timeout_zero_disables():
    g = guard(command_timeout_s=0.0)
    g.submit(2000.0, 0.0)
    assert g.value(1e6)[0] == 2000.0


def test_no_command_yet_holds_zero_without_timeout():
    g = guard(command_timeout_s=0.1)
    assert g.value(10.0) == (0.0, False) and g.timeouts == 0


def test_flood_detected_and_latest_wins():
    g = guard(flood_rate_hz=2000.0)
    t = 0.0
    for i in range(3000):  # 10 kHz for 0.3 s
        g.submit(float(i % 3000), t)
        t += 1e-4
    assert g.flooding and g.floods == 1
    assert g.value(t)[0] == 2999.0
    assert g.superseded > 0


def test_normal_rate_is_not_a_flood():
    g = guard(flood_rate_hz=2000.0)
    for i in range(5000):  # 1 kHz for 5 s, one command per control step
        g.submit(100.0, i * 1e-3)
        g.value(i * 1e-3)
    assert not g.flooding and g.floods == 0 and g.superseded == 0


@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(0.0, 10000.0))
def test_applied_value_is_always_finite_and_within_limits(raw, limit):
    g = guard(max_voltage_v=limit)
    g.submit(raw, 0.0)
    v, _ = g.value(0.0)
    assert math.isfinite(v) and 0.0 <= v <= limit


def test_command_guard_two_channels_independent():
    cg = CommandGuard(InputRules(command_timeout_s=0.1))
    cg.submit(0, 1000.0, 0.0)
    cg.submit(1, 2000.0, 0.05)
    (top, bottom), started = cg.values(0.12)
    assert started == ["top"] and bottom == 2000.0 and top < 1000.0


def test_applied_v_is_value_without_side_effects():
    from dcdea_ros.command_rules import ChannelGuard, InputRules

    g = ChannelGuard("top", InputRules(3000.0, 0.5, 10000.0, 2000.0))
    assert g.applied_v(0.0) == 0.0
    g.submit(2500.0, 0.0)
    for t in (0.1, 0.55, 0.9):
        assert g.applied_v(t) == g.value(t)[0]
    assert g.applied_v(0.9) == 0.0 and g.held_v == 2500.0  # ramped down: 0 V applied, 2500 V held
    assert g.timeouts == 1  # counted by value() only


@given(st.lists(st.tuples(st.sampled_from(["top", "bottom", "take"]), st.floats(0.0, 0.2),
                          st.floats(-100.0, 5000.0)), max_size=40),
       st.sampled_from([0.0, 0.05, 0.25]))
def test_take_equals_values_and_constant_until(ops, timeout):
    """``CommandGuard.take`` (with its fast path for two fresh channels) gives what ``values`` and
    ``constant_until_s`` give, with the same side effects, at every step of a random command history."""
    rules = InputRules(command_timeout_s=timeout, timeout_ramp_v_per_s=20000.0)
    fast, slow = CommandGuard(rules), CommandGuard(rules)
    t = 0.0
    for what, dt, raw in ops:
        t += dt
        if what == "take":
            u0, u1, started, until = fast.take(t)
            (v0, v1), started_slow = slow.values(t)
            assert (u0, u1, started, until) == (v0, v1, started_slow, slow.constant_until_s(t))
            assert [c.counters() for c in fast.channels] == [c.counters() for c in slow.channels]
        else:
            i = 0 if what == "top" else 1
            assert fast.submit(i, raw, t) == slow.submit(i, raw, t)
