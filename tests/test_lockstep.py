"""dcdea_ros.lockstep without DDS: the handshake gate, the t=0 repeat rule, and the stepper that
advances a controller period in one compiled call with the same numbers as single steps."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from dcdea_ros.command_rules import CommandGuard, InputRules
from dcdea_ros.lockstep import HANDSHAKE, STOPPED, TIMEOUT, DeviceStepper, LockstepGate, ZeroRepeat
from sim_core.scene import load_scene
from sim_core.simulator import Simulator


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_gate_completes_on_fresh_commands_of_both_channels():
    gate = LockstepGate(period_steps=10, channels="both", timeout_s=5.0)
    assert gate.is_handshake(0) and gate.is_handshake(20) and not gate.is_handshake(5)
    assert gate.next_handshake(0) == 10 and gate.next_handshake(13) == 20
    gate.command_arrived(0)  # before the mark: stale
    gate.mark_tick()
    assert gate.fresh() == [False, False]
    gate.command_arrived(0)
    assert gate.fresh() == [True, False]
    done = []
    waiter = threading.Thread(target=lambda: done.append(gate.wait()))
    waiter.start()
    gate.command_arrived(1)  # wakes the waiter (no polling period to wait out)
    waiter.join(5.0)
    assert done == [HANDSHAKE] and gate.handshakes == 1 and gate.timeouts == 0


def test_gate_any_channel_rule_and_stale_commands():
    gate = LockstepGate(channels="any", timeout_s=5.0)
    gate.mark_tick()
    gate.command_arrived(1)
    assert gate.wait() == HANDSHAKE
    gate.mark_tick()  # the next tick: the same commands are stale now
    assert gate.fresh() == [False, False]
    with pytest.raises(ValueError, match="lockstep_channels"):
        LockstepGate(channels="all")
    with pytest.raises(ValueError, match="lockstep_period_steps"):
        LockstepGate(period_steps=0)


def test_gate_times_out_and_counts_except_at_the_first_handshake():
    clock = FakeClock()
    gate = LockstepGate(timeout_s=0.5, wait_for_controller=True, clock=clock)
    gate.mark_tick()

    def idle():  # stands in for the passing wall time
        clock.t += 0.2

    assert gate.wait(first=False, on_idle=idle) == TIMEOUT
    assert gate.timeouts == 1 and gate.handshakes == 0
    # first handshake with wait_for_controller: no timeout, however long; released by the answer
    calls = []

    def idle_first():
        clock.t += 100.0
        calls.append(1)
        if len(calls) == 5:
            gate.command_arrived(0)
            gate.command_arrived(1)

    assert gate.wait(first=True, on_idle=idle_first) == HANDSHAKE
    assert len(calls) == 5 and gate.timeouts == 1


def test_gate_stop_releases_a_waiter():
    gate = LockstepGate(timeout_s=3600.0)
    gate.mark_tick()
    done = []
    waiter = threading.Thread(target=lambda: done.append(gate.wait(first=True)))
    waiter.start()
    gate.stop()
    waiter.join(5.0)
    assert done == [STOPPED]


def test_zero_repeat_on_a_new_match_or_every_half_second():
    clock = FakeClock()
    matched = [(0, 1, 1)]
    sent = []
    rep = ZeroRepeat(lambda: matched[0], lambda: sent.append(clock.t), every_s=0.5, clock=clock)
    rep.arm()
    clock.t = 0.1
    rep()
    assert sent == []  # nothing new matched, not yet 0.5 s
    matched[0] = (1, 1, 1)  # the controller's /clock reader matched: say /clock(0) again
    rep()
    assert sent == [0.1]
    clock.t = 0.3
    rep()
    assert sent == [0.1]
    clock.t = 0.61
    rep()
    assert sent == [0.1, 0.61] and rep.repeats == 2


@pytest.mark.parametrize("solver", ["ros2", "rk4", "lie"])
def test_simulator_step_n_steps_is_n_single_steps_bitwise(solver):
    scene = load_scene("leg_energy_recovery")
    a, b = Simulator(scene, solver), Simulator(scene, solver)
    for c in range(20):
        u = (3000.0 if c % 3 else 0.0, 0.0 if c % 2 else 2000.0)
        for _ in range(10):
            a.step(u, 1e-3)
        b.step(u, 1e-3, 10)
    assert np.array_equal(a.x, b.x)
    assert b.t_s == pytest.approx(a.t_s, abs=1e-12)
    with pytest.raises(ValueError, match="n_steps"):
        b.step((0.0, 0.0), 1e-3, 0)


def _stepper(timeout_s: float):
    scene = load_scene("mass_dashpot")
    guard = CommandGuard(InputRules(4000.0, timeout_s, 10000.0, 2000.0))
    return DeviceStepper(Simulator(scene), guard, 1_000_000), Simulator(scene), guard


def test_stepper_one_call_per_period_while_the_command_is_held():
    stepper, ref, guard = _stepper(0.0)
    guard.submit(0, 2500.0, 0.0)
    stepper.advance(10)
    assert stepper.calls == 1 and stepper.k == 10
    for _ in range(10):
        ref.step((2500.0, 0.0), 1e-3)
    assert np.array_equal(stepper.sim.x, ref.x)


def test_stepper_follows_the_timeout_ramp_step_by_step():
    """Watchdog: 5 ms after the last command the held 2500 V ramps down at 10 kV/s, one step at a
    time; once at 0 V the rest is one call again. Same numbers as stepping single steps."""
    stepper, ref, guard = _stepper(0.005)
    guard.submit(0, 2500.0, 0.0)
    started = []
    stepper.advance(400, on_timeout=started.append)
    assert started == ["top"]
    ref_guard = CommandGuard(InputRules(4000.0, 0.005, 10000.0, 2000.0))
    ref_guard.submit(0, 2500.0, 0.0)
    for k in range(400):
        u, _ = ref_guard.values(k * 1e-3)
        ref.step(u, 1e-3)
    assert np.array_equal(stepper.sim.x, ref.x)
    # one call up to the timeout, one per ramp step (2500 V at 10 V/step), one for the rest
    assert 250 < stepper.calls < 262, stepper.calls


def test_stepper_reports_a_step_error_and_keeps_time():
    stepper, _, _ = _stepper(0.0)

    class Broken:
        safe_state = False

        def step(self, u, dt, n=1, row=-1):
            raise RuntimeError("boom")

    stepper.sim = Broken()
    errors = []
    stepper.advance(3, on_error=lambda exc, t: errors.append((str(exc), t)))
    assert errors == [("boom", 0.0)] and stepper.k == 3
    with pytest.raises(RuntimeError):
        stepper.advance(1)
