"""sim_node: the virtual DCDEA on the ROS graph.

Loads a scene (parameter ``scene``; every model parameter is a read-only ROS parameter,
overridable at start from a params file), steps ``sim_core.Simulator`` at ``control_rate_hz`` in
a dedicated thread locked to a monotonic clock (see ``dcdea_ros.pacing``), holds the latest
commands between steps under the rules of ``dcdea_ros.command_rules``, and publishes the outputs
of ``msg_defs`` at ``publish_rate_hz``. Optionally owns time (``publish_clock``), runs faster
than real time (``real_time_factor``; 0 = as fast as possible) and in ``lockstep`` with a
controller. Parameters are documented in docs/ROS_NODES.md (generated from ``SIM_PARAMS``).
"""

from __future__ import annotations

import gc
import math
import threading
import time
import traceback
from typing import Any

from rclpy.node import Node
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from msg_defs import convert
from msg_defs.interface import CHANNELS, SCALAR_OUTPUTS, service, topic
from msg_defs.qos import qos_for
from sim_core import solvers
from sim_core.params import ConfigError, parameter_specs
from sim_core.scene import load_scene
from sim_core.simulator import Simulator

from dcdea_ros.command_rules import BAD_VERDICTS, CommandGuard, InputRules, Verdict
from dcdea_ros.pacing import Pacer, name_os_thread
from dcdea_ros.shutdown import run_node
from dcdea_ros.ros_params import (NodeParam, choices_validator, declare_model_params, declare_node_params,
                                  unknown_overrides)

__all__ = ["SIM_PARAMS", "SimNode", "main"]

NODE_NAME = "dcdea_sim"

SIM_PARAMS: tuple[NodeParam, ...] = (
    NodeParam("scene", "leg_energy_recovery", "", "scene name (config/scenes) or path to a scene YAML",
              read_only=True),
    NodeParam("solver", "ros2", "", "real-time integration method of sim_core", read_only=True,
              choices=solvers.names(realtime=True)),
    NodeParam("n_substeps", 1, "1", "solver sub-steps per control period", 1, 1000, read_only=True),
    NodeParam("control_rate_hz", 1000.0, "Hz", "model steps per simulated second", 10.0, 20000.0, read_only=True),
    NodeParam("publish_rate_hz", 250.0, "Hz", "output publish rate in simulated time (capped at control_rate_hz)",
              1.0, 20000.0),
    NodeParam("diagnostics_rate_hz", 1.0, "Hz", "diagnostics publish rate (wall clock); events publish at once",
              0.1, 100.0),
    NodeParam("max_voltage_v", 4000.0, "V", "commands above are clamped to it (below 0: clamped to 0)",
              0.0, 20000.0),
    NodeParam("command_timeout_s", 0.5, "s", "simulated time without a command before the held value ramps "
              "to 0 V; 0 disables", 0.0, 3600.0),
    NodeParam("timeout_ramp_v_per_s", 10000.0, "V/s", "ramp rate to 0 V after a command timeout", 1.0, 1e9),
    NodeParam("flood_rate_hz", 2000.0, "Hz", "command arrival rate per channel above which a flood is reported "
              "(the latest command per step still wins)", 1.0, 1e6),
    NodeParam("publish_clock", False, "", "own simulated time: publish /clock every control step and stamp "
              "outputs with simulated time", read_only=True),
    NodeParam("real_time_factor", 1.0, "1", "simulated seconds per wall second; 0 = as fast as possible",
              0.0, 1000.0),
    NodeParam("lockstep", False, "", "advance only after fresh commands (or lockstep_timeout_s) at every "
              "lockstep_period_steps-th step", read_only=True),
    NodeParam("lockstep_period_steps", 1, "1", "control steps per lockstep handshake "
              "(control_rate_hz / controller rate)", 1, 100000, read_only=True),
    NodeParam("lockstep_timeout_s", 1.0, "s", "wall time to wait for the controller before advancing anyway "
              "(counted)", 0.001, 3600.0),
    NodeParam("lockstep_channels", "both", "", "which fresh commands complete a handshake",
              choices=("both", "any")),
    NodeParam("lockstep_wait_for_controller", True, "", "in lockstep, do not start stepping until a publisher "
              "of each required command topic is matched and the first handshake is answered (no timeout)",
              read_only=True),
    NodeParam("lockstep_wait_for_subscribers", 0, "1", "in lockstep, before t=0 wait (no timeout) until dcdea/state "
              "has at least this many matched subscriptions, so that recorders get state(0) and /clock(0); "
              "0 = do not wait", 0, 1000, read_only=True),
    NodeParam("max_lag_s", 0.5, "s", "lag beyond which the clock lock re-anchors (a resync, counted) instead "
              "of catching up", 0.001, 60.0),
    NodeParam("realtime_priority", 0, "1", "SCHED_FIFO priority of the stepping thread (1-99; needs "
              "CAP_SYS_NICE); 0 = normal scheduling", 0, 99, read_only=True),
    NodeParam("joint_prefix", "", "", "prefix of the joint names in joint_states and rod_state", read_only=True),
    NodeParam("warn_throttle_s", 1.0, "s", "minimum wall time between two warnings of the same kind",
              0.0, 3600.0),
)

_LIVE = {p.name for p in SIM_PARAMS if not p.read_only}


class _Throttle:
    """Per-kind log throttle (rclpy's throttle is per call site, we log from one helper)."""

    def __init__(self, logger, period_s: float):
        self.logger, self.period_s = logger, period_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def __call__(self, level: str, kind: str, message: str) -> None:
        now = time.monotonic()
        last = self._last.get(kind)
        if last is not None and now - last < self.period_s:
            self._suppressed[kind] = self._suppressed.get(kind, 0) + 1
            return
        n = self._suppressed.pop(kind, 0)
        self._last[kind] = now
        text = f"[{kind}] {message}" + (f" ({n} similar suppressed)" if n else "")
        # one call site per severity: rclpy caches the severity per call site
        if level == "error":
            self.logger.error(text)
        elif level == "warning":
            self.logger.warning(text)
        else:
            self.logger.info(text)


class SimNode(Node):
    """Thin wiring: parameters -> Simulator; commands -> CommandGuard; outputs -> msg_defs."""

    def __init__(self, **kwargs: Any):
        super().__init__(NODE_NAME, **kwargs)
        self.cfg = declare_node_params(self, SIM_PARAMS)
        base = load_scene(self.cfg["scene"])
        scene_values = {s.path: s.default for s in parameter_specs(base.params)}
        values = declare_model_params(self, parameter_specs(base.params))
        unknown = unknown_overrides(self)
        if unknown:
            raise ConfigError(f"{unknown[0]}: unknown parameter of {self.get_fully_qualified_name()} "
                              f"(model parameters are section.field, e.g. electrical.series_resistance_ohm)")
        overrides = {k: v for k, v in values.items() if v != scene_values[k]}
        self.scene = load_scene(self.cfg["scene"], overrides) if overrides else base
        self.sim = Simulator(self.scene, solver=self.cfg["solver"], n_substeps=self.cfg["n_substeps"])
        self._warm_up()
        self.add_on_set_parameters_callback(choices_validator(SIM_PARAMS))
        self.add_post_set_parameters_callback(self._on_params_set)

        self._publish_cr = self._publish_and_control_rates()
        self._dt_ns = int(round(1e9 / self.cfg["control_rate_hz"]))
        self._dt_s = self._dt_ns * 1e-9
        self._k = 0  # steps taken; simulated time = k * dt
        self._lock = threading.Condition()
        self.guard = CommandGuard(self._rules())
        # each channel's counters at the last diagnostics report: "since the last report" = the difference
        self._reported_counts = [g.counters() for g in self.guard.channels]
        self._cmd_seq = [0, 0]
        self._last_psn: list[int | None] = [None, None]
        self._stop = threading.Event()
        self._reset_requested = False
        self._reset_stats_requested = False
        self._throttle = _Throttle(self.get_logger(), self.cfg["warn_throttle_s"])
        self.pacer = Pacer(self._dt_s, self.cfg["real_time_factor"], self.cfg["max_lag_s"])
        self._epoch_ns = 0
        self._matched_at_clock0: tuple[int, ...] = ()
        self._hw = self.get_fully_qualified_name()

        # counters for diagnostics
        self.stats: dict[str, Any] = {
            "published": 0, "non_finite_outputs": 0, "step_errors": 0, "lockstep_handshakes": 0,
            "lockstep_timeouts": 0, "events_total": 0, "resets": 0, "clock_published": 0,
        }
        self.events_by_name: dict[str, int] = {}
        self.last_event = None
        self._window = {"wall": time.monotonic(), "steps": 0, "published": 0, "cpu": time.process_time()}
        self._last_good_values: dict[str, float] | None = None
        self._out_msgs = convert.OutputMessages(self.scene.has_leg, self.cfg["joint_prefix"])

        self._pubs = {t.key: self.create_publisher(Float64, t.name, qos_for(t)) for t in SCALAR_OUTPUTS}
        from diagnostic_msgs.msg import DiagnosticArray
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray
        self._pubs["rod_state"] = self.create_publisher(JointState, topic("rod_state").name,
                                                        qos_for(topic("rod_state")))
        self._pubs["state"] = self.create_publisher(Float64MultiArray, topic("state").name, qos_for(topic("state")))
        if self.scene.has_leg:
            self._pubs["joint_states"] = self.create_publisher(JointState, topic("joint_states").name,
                                                               qos_for(topic("joint_states")))
        self._diag_pub = self.create_publisher(DiagnosticArray, topic("diagnostics").name,
                                               qos_for(topic("diagnostics")))
        self._clock_pub = (self.create_publisher(Clock, topic("clock").name, qos_for(topic("clock")))
                           if self.cfg["publish_clock"] else None)
        self._clock_msg = convert.clock_message(0)
        self._cmd_topics = [topic(f"{ch}_voltage_cmd") for ch in CHANNELS]
        self._subs = [
            self.create_subscription(Float64, t.name, (lambda msg, info, i=i: self._on_command(i, msg, info)),
                                     qos_for(t))
            for i, t in enumerate(self._cmd_topics)
        ]
        self._reset_srv = self.create_service(Trigger, service("reset").name, self._on_reset)
        self._stats_srv = self.create_service(Trigger, service("reset_statistics").name, self._on_reset_statistics)
        self._thread = threading.Thread(target=self._run, name="dcdea_stepping", daemon=True)
        self.get_logger().info(
            f"scene {self.scene.name!r} ({', '.join(self.scene.state_labels)}), solver {self.cfg['solver']}, "
            f"{self.cfg['control_rate_hz']:g} Hz control, {self.cfg['publish_rate_hz']:g} Hz publish, "
            f"rtf {self.cfg['real_time_factor']:g}, publish_clock={self.cfg['publish_clock']}, "
            f"lockstep={self.cfg['lockstep']}" + (f", overrides {overrides}" if overrides else ""))

    def _warm_up(self) -> None:
        """Compile the kernels and build one set of messages before the clock lock starts."""
        out = self.sim.advance((0.0, 0.0), 1.0 / self.cfg["control_rate_hz"])
        convert.output_messages(convert.output_values(out), 0, self.scene.has_leg)
        self.sim.reset()

    # ---------------------------------------------------------------- parameters
    def _rules(self) -> InputRules:
        return InputRules(self.cfg["max_voltage_v"], self.cfg["command_timeout_s"], self.cfg["timeout_ramp_v_per_s"],
                          self.cfg["flood_rate_hz"])

    def _publish_and_control_rates(self) -> tuple[float, float]:
        """(publish rate capped at the control rate, control rate): the decimation of ``_step``."""
        return min(self.cfg["publish_rate_hz"], self.cfg["control_rate_hz"]), self.cfg["control_rate_hz"]

    def _on_params_set(self, parameters) -> None:
        with self._lock:
            for p in parameters:
                if p.name in _LIVE:
                    self.cfg[p.name] = p.value
            self.guard.set_rules(self._rules())
            self._throttle.period_s = self.cfg["warn_throttle_s"]
            self.pacer.max_lag_s = self.cfg["max_lag_s"]
            self._publish_cr = self._publish_and_control_rates()
            if any(p.name == "real_time_factor" for p in parameters):
                self.pacer.set_real_time_factor(self.cfg["real_time_factor"], time.monotonic())
            self._lock.notify_all()

    # ---------------------------------------------------------------- inputs
    def _on_command(self, index: int, msg: Float64, info=None) -> None:
        try:
            self._take_command(index, msg, info)
        except Exception:  # noqa: BLE001 - a bug here must not take the device down
            self._throttle("error", "command_callback", "command handling failed:\n" + traceback.format_exc())

    def _take_command(self, index: int, msg: Float64, info) -> None:
        raw = convert.command_value(msg)
        # publication sequence numbers tell how many commands were sent (keep-last-1 drops the
        # rest in the middleware); a jump back or a huge jump is another publisher: count 1
        psn = (info or {}).get("publication_sequence_number")
        published = 1
        if psn is not None and self._last_psn[index] is not None and 0 < psn - self._last_psn[index] < 1_000_000:
            published = psn - self._last_psn[index]
        self._last_psn[index] = psn
        with self._lock:
            verdict = self.guard.submit(index, raw, self._k * self._dt_s, published)
            self._cmd_seq[index] += 1
            flooding = self.guard.channels[index].flooding
            self._lock.notify_all()
        ch = CHANNELS[index]
        if verdict != Verdict.ACCEPTED:
            if verdict == Verdict.REJECTED_NON_FINITE:
                self._throttle("warning", f"{ch}_{verdict}",
                               f"{ch} command {raw!r} rejected (non-finite); holding "
                               f"{self.guard.channels[index].held_v:g} V")
            else:
                self._throttle("warning", f"{ch}_{verdict}",
                               f"{ch} command {raw:g} V clamped to [0, {self.cfg['max_voltage_v']:g}] V")
        if flooding:
            self._throttle("warning", f"{ch}_flood",
                           f"{ch} commands arrive at {self.guard.channels[index].arrival_rate_hz:.0f} Hz "
                           f"(> flood_rate_hz {self.cfg['flood_rate_hz']:g}); the latest per control step wins")

    def _on_reset(self, request, response):
        with self._lock:
            self._reset_requested = True
            self._lock.notify_all()
        response.success = True
        response.message = "model reset to the scene's initial state at the next control step"
        return response

    def _on_reset_statistics(self, request, response):
        with self._lock:
            self._reset_stats_requested = True
        response.success = True
        response.message = "timing statistics zeroed at the next control step"
        return response

    # ---------------------------------------------------------------- time
    def _stamp_ns(self, k: int) -> int:
        return k * self._dt_ns + (0 if self.cfg["publish_clock"] else self._epoch_ns)

    def sim_time_s(self) -> float:
        return self._k * self._dt_s

    # ---------------------------------------------------------------- stepping thread
    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        with self._lock:
            self._lock.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    def _run(self) -> None:
        name_os_thread("dcdea_step")
        try:
            self._loop()
        except Exception:  # noqa: BLE001 - a publish after shutdown, or a bug: never a silent death
            if not self._stop.is_set() and self.context.ok():
                self.get_logger().fatal("stepping thread failed:\n" + traceback.format_exc())
                self._stop.set()

    def _channels_ready(self, per_channel) -> bool:
        """The lockstep_channels rule: every channel ("both") or at least one ("any")."""
        return all(per_channel) if self.cfg["lockstep_channels"] == "both" else any(per_channel)

    def _hold_until(self, ready, progress) -> None:
        """Poll ``ready()`` every 10 ms until it holds or the node stops; log ``progress()`` every 5 s."""
        next_log = time.monotonic() + 5.0
        while not self._stop.is_set() and not ready():
            if time.monotonic() > next_log:
                self.get_logger().info(progress())
                next_log += 5.0
            self._stop.wait(0.01)

    def _wait_for_controller(self) -> None:
        def counts():
            return [self.count_publishers(t.name) for t in self._cmd_topics]

        def ready():
            clock_ok = self._clock_pub is None or self._clock_pub.get_subscription_count() > 0
            return clock_ok and self._channels_ready(counts())

        self._hold_until(ready, lambda: f"lockstep: waiting for command publishers (matched {counts()})")

    def _wait_for_subscribers(self) -> None:
        """Volatile readers only get what is published after the writer matched them: hold t=0 until
        ``lockstep_wait_for_subscribers`` readers of dcdea/state are matched (on the writer's side)."""
        need = self.cfg["lockstep_wait_for_subscribers"]
        pub = self._pubs["state"]
        if need <= 0 or pub.get_subscription_count() >= need:
            return
        self.get_logger().info(f"lockstep: waiting for {need} matched subscription(s) of "
                               f"{topic('state').name} before t=0")
        self._hold_until(lambda: pub.get_subscription_count() >= need,
                         lambda: f"lockstep: {pub.get_subscription_count()} of {need} subscription(s) of "
                                 f"{topic('state').name} matched")

    def _set_priority(self) -> None:
        prio = self.cfg["realtime_priority"]
        if prio <= 0:
            return
        try:
            import os
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))  # 0: this thread (Linux)
            self.get_logger().info(f"stepping thread: SCHED_FIFO priority {prio}")
        except (AttributeError, OSError) as exc:
            self.get_logger().warning(f"realtime_priority {prio} not applied ({exc}); normal scheduling")

    def _loop(self) -> None:
        self._set_priority()
        self._epoch_ns = self.get_clock().now().nanoseconds
        if self.cfg["lockstep"]:
            self._wait_for_subscribers()
        if self.cfg["lockstep"] and self.cfg["lockstep_wait_for_controller"]:
            self._wait_for_controller()
        diag_next = time.monotonic()
        seq_at_tick = self._tick_clock()
        self._publish_outputs(self.sim.outputs())
        self.pacer.start(time.monotonic())
        self._window.update(wall=time.monotonic(), steps=0, published=0, cpu=time.process_time())
        last_step_wall = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= diag_next:
                self._publish_diagnostics()
                diag_next = now + 1.0 / self.cfg["diagnostics_rate_hz"]
            if self.cfg["lockstep"]:
                if self._k % self.cfg["lockstep_period_steps"] == 0:
                    if not self._await_commands(seq_at_tick):
                        break
                rtf = self.cfg["real_time_factor"]
                if rtf > 0:
                    wait = last_step_wall + self._dt_s / rtf - time.monotonic()
                    if wait > 0 and self._stop.wait(wait):
                        break
                last_step_wall = time.monotonic()
                seq_at_tick = self._step()
                self.pacer.steps_done += 1
                continue
            n = self.pacer.due(now)
            if n == 0:
                wait = min(self.pacer.next_due(), diag_next) - time.monotonic()
                if wait > 0:
                    time.sleep(min(wait, 0.05))  # clock_nanosleep: cheaper than Event.wait; stop is polled
                continue
            batch = n if self.cfg["real_time_factor"] > 0 else 200
            for _ in range(batch):
                self.pacer.record_step(time.monotonic(), n == 1)
                seq_at_tick = self._step()
                if self._stop.is_set():
                    break
            if self.cfg["real_time_factor"] <= 0:
                time.sleep(0)  # let the executor thread take commands and parameter sets

    def _await_commands(self, seq_at_tick: list[int]) -> bool:
        """Lockstep handshake: fresh commands since the last /clock, or the timeout (counted).

        The very first handshake has no timeout when ``lockstep_wait_for_controller`` is set: the
        controller is still being discovered (its /clock subscription may match after its
        publishers, its first answer may go out before its publishers matched our subscriptions).
        So at t=0 only, the node repeats /clock(0) whenever a reader of /clock or a writer of a
        command matches, and every 0.5 s. Later handshakes never repeat /clock: once the controller
        has answered, /clock and the commands are reliable and the awaited /clock is the last one
        sent (nothing overwrites it), so it arrives; a repeat would only invite a second answer
        that, arriving after the next /clock, completes the next handshake with stale commands.
        """
        first = self._k == 0 and self.cfg["lockstep_wait_for_controller"]
        deadline = math.inf if first else time.monotonic() + self.cfg["lockstep_timeout_s"]
        repeat = self._k == 0 and self._clock_pub is not None
        last_repeat = time.monotonic()
        with self._lock:
            while not self._stop.is_set():
                if self._channels_ready([self._cmd_seq[i] > seq_at_tick[i] for i in range(2)]):
                    self.stats["lockstep_handshakes"] += 1
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    self.stats["lockstep_timeouts"] += 1
                    break
                self._lock.wait(min(left, 0.01 if repeat else 0.1))  # finite: Condition.wait(inf) overflows
                if repeat and not self._stop.is_set():
                    matched = self._matched_at_t0()
                    now = time.monotonic()
                    if any(n > m for n, m in zip(matched, self._matched_at_clock0)) or now - last_repeat >= 0.5:
                        # the controller may have missed /clock(0) or its answer (discovery): say it again
                        self._matched_at_clock0 = matched
                        last_repeat = now
                        self._publish_clock()
        if self._stop.is_set():
            return False
        self._throttle("warning", "lockstep_timeout",
                       f"lockstep: no fresh commands within {self.cfg['lockstep_timeout_s']:g} s at "
                       f"t={self.sim_time_s():.6f} s; advancing anyway "
                       f"({self.stats['lockstep_timeouts']} timeouts so far)")
        return True

    def _publish_clock(self) -> None:
        """/clock for the current step, refilling one message (rclpy serialises at publish)."""
        sec, nsec = divmod(self._stamp_ns(self._k), 1_000_000_000)
        self._clock_msg.clock.sec = sec
        self._clock_msg.clock.nanosec = nsec
        self._clock_pub.publish(self._clock_msg)

    def _tick_clock(self) -> list[int]:
        """Publish /clock for the current step (if owned); return the command counters before it."""
        with self._lock:
            seq = list(self._cmd_seq)
        if self._clock_pub is not None:
            if self._k == 0:
                self._matched_at_clock0 = self._matched_at_t0()  # before publishing (see _await_commands)
            self._publish_clock()
            self.stats["clock_published"] += 1
        return seq

    def _matched_at_t0(self) -> tuple[int, ...]:
        """Readers of /clock and writers of the commands matched so far (the t=0 repeat trigger)."""
        clock = self._clock_pub.get_subscription_count() if self._clock_pub is not None else 0
        return (clock, *(sub.get_publisher_count() for sub in self._subs))

    def _step(self) -> list[int]:
        t_s = self._k * self._dt_s
        with self._lock:
            if self._reset_requested:
                self._reset_requested = False
                self.sim.reset()
                self.stats["resets"] += 1
                self.get_logger().info(f"model reset at t={t_s:.6f} s")
            if self._reset_stats_requested:
                self._reset_stats_requested = False
                self.pacer.reset_statistics()
            u, started = self.guard.values(t_s)
        for ch in started:
            self._throttle("warning", f"{ch}_timeout",
                           f"no {ch} command for {self.cfg['command_timeout_s']:g} s: ramping to 0 V at "
                           f"{self.cfg['timeout_ramp_v_per_s']:g} V/s")
        try:
            events = self.sim.step(u, self._dt_s)
        except Exception as exc:  # noqa: BLE001 - keep running on the held state, loudly
            self.stats["step_errors"] += 1
            self._throttle("error", "step_error", f"advance failed at t={t_s:.6f} s: {exc!r}; state held")
            events = ()
        self._k += 1
        seq = list(self._cmd_seq)
        try:
            if events:
                self._on_events(events)
            seq = self._tick_clock()
            pr, cr = self._publish_cr
            if math.floor(self._k * pr / cr + 1e-9) > math.floor((self._k - 1) * pr / cr + 1e-9):
                self._publish_outputs(self.sim.outputs())
        except Exception:  # noqa: BLE001 - a publish after shutdown ends the loop; anything else is logged
            if self._stop.is_set() or not self.context.ok():
                raise
            self.stats["step_errors"] += 1
            self._throttle("error", "step_error", "publishing failed:\n" + traceback.format_exc())
        return seq

    def _on_events(self, events) -> None:
        for ev in events:
            self.stats["events_total"] += 1
            self.events_by_name[ev.name] = self.events_by_name.get(ev.name, 0) + 1
            self.last_event = ev
            level = "error" if ev.fatal else "warning"
            extra = " -> safe state (inputs forced to 0 V; call the reset service)" if ev.fatal else ""
            self._throttle(level, f"event_{ev.name}", f"solver event {ev.name} at t={ev.t_s:.6f} s: "
                           f"{ev.detail}{extra}")
        self._publish_diagnostics()

    def _publish_outputs(self, out) -> None:
        values = convert.output_values(out)
        values["t_s"] = self.sim_time_s()  # the device's time: never jumps back on a model reset
        bad = convert.non_finite_fields(values)
        if bad:
            self.stats["non_finite_outputs"] += 1
            self._throttle("error", "non_finite_output", f"non-finite outputs {bad} at t={out.t_s:.6f} s; "
                           "publishing the last good sample")
            if self._last_good_values is None:
                return
            values = dict(self._last_good_values)
        else:
            self._last_good_values = values
        stamp = self._stamp_ns(self._k)
        for key, msg in self._out_msgs.fill(values, stamp).items():
            self._pubs[key].publish(msg)
        self.stats["published"] += 1

    # ---------------------------------------------------------------- diagnostics
    def diagnostics_reports(self) -> list[convert.StatusReport]:
        now, cpu = time.monotonic(), time.process_time()
        w = self._window
        span = max(now - w["wall"], 1e-9)
        steps = self.pacer.steps_done - w["steps"]
        published = self.stats["published"] - w["published"]
        cpu_share = (cpu - w["cpu"]) / span
        lat_w, lat = self.pacer.lateness_window.summary_ms(), self.pacer.lateness.summary_ms()
        per = self.pacer.period_error.summary_ms()
        self._window = {"wall": now, "steps": self.pacer.steps_done, "published": self.stats["published"],
                        "cpu": cpu}
        self.pacer.lateness_window.reset()
        name = self._hw
        sim_level, sim_msg = convert.OK, "running"
        if self.sim.safe_state:
            sim_level, sim_msg = convert.ERROR, "safe state: inputs forced to 0 V (call dcdea/reset)"
        elif self.stats["non_finite_outputs"] or self.stats["step_errors"]:
            sim_level, sim_msg = convert.ERROR, "non-finite outputs or step errors (see values)"
        elif self.pacer.resyncs:
            sim_level, sim_msg = convert.WARN, "clock lock re-anchored (resync) at least once"
        reports = [convert.StatusReport(f"{name}: simulator", sim_level, sim_msg, name, {
            "scene": self.scene.name, "solver": self.sim.solver, "sim_time_s": f"{self.sim_time_s():.6f}",
            "steps": self.pacer.steps_done, "control_rate_hz": self.cfg["control_rate_hz"],
            "achieved_steps_per_wall_s": round(steps / span, 2),
            "publish_rate_hz": self.cfg["publish_rate_hz"],
            "achieved_publish_per_wall_s": round(published / span, 2),
            "real_time_factor": self.cfg["real_time_factor"],
            "achieved_real_time_factor": round(steps * self._dt_s / span, 4),
            "overruns": self.pacer.overruns, "overrun_steps": self.pacer.overrun_steps,
            "resyncs": self.pacer.resyncs,
            "lateness_window_p50_ms": lat_w["p50_ms"], "lateness_window_p99_ms": lat_w["p99_ms"],
            "lateness_window_max_ms": lat_w["max_ms"],
            "lateness_p50_ms": lat["p50_ms"], "lateness_p99_ms": lat["p99_ms"], "lateness_max_ms": lat["max_ms"],
            "period_error_p50_ms": per["p50_ms"], "period_error_p99_ms": per["p99_ms"],
            "period_error_max_ms": per["max_ms"],
            "cpu_share": round(cpu_share, 4), "safe_state": self.sim.safe_state,
            "published": self.stats["published"], "non_finite_outputs": self.stats["non_finite_outputs"],
            "step_errors": self.stats["step_errors"], "resets": self.stats["resets"],
        })]
        ev_level = convert.ERROR if self.sim.safe_state else (convert.WARN if self.events_by_name else convert.OK)
        ev_msg = "no solver events" if not self.events_by_name else \
            f"last: {self.last_event.name} at t={self.last_event.t_s:.6f} s"
        reports.append(convert.StatusReport(f"{name}: solver events", ev_level, ev_msg, name, {
            "events_total": self.stats["events_total"], **{f"count_{k}": v for k, v in self.events_by_name.items()},
            "last_detail": self.last_event.detail if self.last_event else "",
        }))
        for i, ch in enumerate(CHANNELS):
            g = self.guard.channels[i]
            c = g.counters()
            last, self._reported_counts[i] = self._reported_counts[i], c
            bad = [k for k in BAD_VERDICTS if c[k] > last[k]]
            level, msg = convert.OK, "ok" if g.received else "no command received yet (holding 0 V)"
            if g.timed_out:
                level, msg = convert.WARN, "command timeout: ramping to 0 V"
            elif g.flooding:
                level, msg = convert.WARN, f"command flood ({g.arrival_rate_hz:.0f} Hz)"
            elif bad:
                problems = bad + (["timeout"] if c["timeouts"] > last["timeouts"] else [])
                level, msg = convert.WARN, "bad commands since the last report: " + ", ".join(problems)
            reports.append(convert.StatusReport(f"{name}: {ch} command", level, msg, name, c))
        clk_level = convert.WARN if self.stats["lockstep_timeouts"] else convert.OK
        reports.append(convert.StatusReport(f"{name}: clock", clk_level,
                                            "lockstep" if self.cfg["lockstep"] else "free-running", name, {
            "publish_clock": self.cfg["publish_clock"], "lockstep": self.cfg["lockstep"],
            "lockstep_period_steps": self.cfg["lockstep_period_steps"],
            "lockstep_handshakes": self.stats["lockstep_handshakes"],
            "lockstep_timeouts": self.stats["lockstep_timeouts"],
            "clock_published": self.stats["clock_published"],
            "stamp_epoch_ns": 0 if self.cfg["publish_clock"] else self._epoch_ns,
        }))
        return reports

    def _publish_diagnostics(self) -> None:
        reports = self.diagnostics_reports()
        stamp = self._stamp_ns(self._k) if self.cfg["publish_clock"] else self.get_clock().now().nanoseconds
        self._diag_pub.publish(convert.diagnostic_array(stamp, reports))


def _start(node: SimNode) -> None:
    # start-up objects (numba, rclpy, message types) never need collecting again: keep the
    # collector's full passes short while the clock lock runs
    gc.collect()
    gc.freeze()
    node.start()


def main(argv: list[str] | None = None) -> int:
    return run_node("sim_node", SimNode, argv, start=_start, stop=SimNode.stop)

if __name__ == "__main__":
    raise SystemExit(main())
