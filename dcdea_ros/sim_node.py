"""sim_node: the virtual DCDEA on the ROS graph, the transport of ``dcdea_ros.device.Device``.

Loads a scene (parameter ``scene``; every model parameter is a read-only ROS parameter,
overridable at start from a params file) into a ``Device`` (the Simulator, the command rules of
``dcdea_ros.command_rules``, the stepper, the outputs row and its last-good rule: no ROS in it),
steps it at ``control_rate_hz`` in a dedicated thread locked to a monotonic clock (see
``dcdea_ros.pacing``), feeds it the commands of the subscriptions, and publishes its outputs
(``msg_defs``) at ``publish_rate_hz``. Optionally owns time (``publish_clock``), runs faster
than real time (``real_time_factor``; 0 = as fast as possible) and in ``lockstep`` with a
controller. Parameters are documented in docs/ROS_NODES.md (generated from ``SIM_PARAMS``)."""

from __future__ import annotations

import gc
import threading
import time
import traceback
from typing import Any

from rclpy.node import Node
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from msg_defs import convert, wire
from msg_defs.interface import CHANNELS, SCALAR_OUTPUTS, service, topic
from msg_defs.qos import qos_for
from sim_core.params import ConfigError, parameter_specs
from sim_core.scene import load_scene

from dcdea_ros.command_intake import CommandIntake, PublisherSequences
from dcdea_ros.command_rules import Verdict
from dcdea_ros.device import SIM_PARAMS, Device, PublishSchedule, topics_without
from dcdea_ros.faults import fault_parameter_names
from dcdea_ros.instrument import instrument_from_mapping, instrument_specs
from dcdea_ros.node_params import NodeParam
from dcdea_ros.diagnostics import COMMAND_TYPE, DiagnosticsReporter
from dcdea_ros.fastdds import last_decision
from dcdea_ros.lockstep import HANDSHAKE, STOPPED, LockstepGate, ZeroRepeat
from dcdea_ros.pacing import Pacer, name_os_thread
from dcdea_ros.publish_thread import OutputSender, gil_free_enabled, publish_thread_enabled, sender_queue_instants
from dcdea_ros.shutdown import run_node
from dcdea_ros.sim_protocol import PLAYING
from dcdea_ros.ros_params import choices_validator, declare_model_params, declare_node_params, unknown_overrides

__all__ = ["SIM_PARAMS", "SimNode", "main"]

NODE_NAME = "dcdea_sim"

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
        self._build()

    def _build(self) -> None:
        """Everything but the node itself (a managed node builds it at configure: dcdea_ros.managed)."""
        self.cfg = declare_node_params(self, SIM_PARAMS)
        base = load_scene(self.cfg["scene"])
        scene_values = {s.path: s.default for s in parameter_specs(base.params)}
        values = declare_model_params(self, parameter_specs(base.params))
        # the instrument (read-only, like the model) and the live fault flags (dcdea_ros.faults)
        instrument_specs_ = instrument_specs(instrument_from_mapping(base.instrument))
        scene_values.update({s.path: s.default for s in instrument_specs_})
        values.update(declare_model_params(self, instrument_specs_, what="instrument"))
        self._fault_params = {name: (kind, target) for name, kind, target in fault_parameter_names()}
        live_faults = declare_node_params(self, [NodeParam(name, False, "", f"live fault: {kind} on {target} while "
                                                           "true (dcdea_ros.faults)")
                                                 for name, (kind, target) in self._fault_params.items()])
        unknown = unknown_overrides(self)
        if unknown:
            raise ConfigError(f"{unknown[0]}: unknown parameter of {self.get_fully_qualified_name()} "
                              f"(model parameters are section.field, e.g. electrical.series_resistance_ohm)")
        overrides = {k: v for k, v in values.items() if v != scene_values[k]}
        self.scene = load_scene(self.cfg["scene"], overrides) if overrides else base
        self._lock = threading.Condition()
        # the device itself (ROS-free): command rules, stepper, outputs row, last-good rule
        self.device = Device(self.scene, self.cfg, lock=self._lock)
        for name, on in live_faults.items():
            if on:
                self.device.set_fault(*self._fault_params[name], True)
        self.sim, self.guard, self.stepper = self.device.sim, self.device.guard, self.device.stepper
        self.device.warm_up()  # the kernels compiled before the clock lock starts
        self.add_on_set_parameters_callback(choices_validator(SIM_PARAMS))
        self.add_post_set_parameters_callback(self._on_params_set)

        self._lockstep_publish_every = self._lockstep_publish_steps()
        self._schedule = (PublishSchedule(self.cfg["control_rate_hz"], every_steps=self._lockstep_publish_every)
                          if self.cfg["lockstep"] else
                          PublishSchedule(self.cfg["control_rate_hz"], self.cfg["publish_rate_hz"]))
        self._dt_ns = self.device.dt_ns
        self._dt_s = self._dt_ns * 1e-9
        self.gate = LockstepGate(self.cfg["lockstep_period_steps"], self.cfg["lockstep_channels"],
                                 self.cfg["lockstep_timeout_s"], self.cfg["lockstep_wait_for_controller"])
        self._sequences = PublisherSequences(len(CHANNELS))  # per channel and publisher (GID)
        self._stop = threading.Event()
        self._reset_requested = False
        self._reset_stats_requested = False
        self._throttle = _Throttle(self.get_logger(), self.cfg["warn_throttle_s"])
        self.pacer = Pacer(self._dt_s, self.cfg["real_time_factor"], self.cfg["max_lag_s"])
        self._epoch_ns = 0
        self.reporter = DiagnosticsReporter(self.get_fully_qualified_name(), self.scene.name, self.cfg, self.pacer,
                                            self.guard, self._dt_s, self.gate if self.cfg["lockstep"] else None,
                                            hold_s=self.cfg["diagnostics_hold_s"])
        self.stats = self.reporter.stats  # counters for diagnostics
        self.reporter.sequences = self._sequences
        self._row: tuple[float, ...] | None = None  # the row of the current publish instant
        # the outputs go out as CDR bytes (msg_defs.wire: no per-message conversion by rclpy)
        self._out_wire = wire.OutputWire(self.scene.has_leg, self.cfg["joint_prefix"], self.cfg["frame_prefix"])
        self._state_first = self.cfg["lockstep"] and self.cfg["lockstep_answered_topic"] == "state"

        from diagnostic_msgs.msg import DiagnosticArray
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray
        types = {"rod_state": JointState, "state": Float64MultiArray, "joint_states": JointState}
        keys = self._output_keys()
        keys.sort(key=lambda k: k != "state")  # the state first: a Python driver answers it
        self._pubs = {key: self.create_publisher(types.get(key, Float64), topic(key).name, qos_for(topic(key)))
                      for key in keys}
        self._pub_keys = tuple(self._pubs)
        self._pub_list = tuple(self._pubs.values())
        self._truth_pub = (self.create_publisher(Float64MultiArray, topic("truth").name, qos_for(topic("truth")))
                           if self.cfg["publish_truth"] else None)
        self._diag_pub = self.create_publisher(DiagnosticArray, topic("diagnostics").name,
                                               qos_for(topic("diagnostics")))
        self._clock_pub = (self.create_publisher(Clock, topic("clock").name, qos_for(topic("clock")))
                           if self.cfg["publish_clock"] else None)
        self._zero_repeat = ZeroRepeat(self._matched_at_t0, self._publish_clock) if self._clock_pub else None
        # free-running (unless DCDEA_PUBLISH_THREAD=0): the outputs and /clock go out from a thread of their own,
        # so that a slow or dead reader never holds up the clock-locked stepping (dcdea_ros.publish_thread;
        # through rclpy's publish only unless DCDEA_PUBLISH_GIL_FREE=1: that path lost live readers' rows)
        self._sender = OutputSender(sender_queue_instants(self.cfg["control_rate_hz"]),
                                    on_error=self._on_publish_error, gil_free=gil_free_enabled()) \
            if publish_thread_enabled() and not self.cfg["lockstep"] else None
        # the diagnostics (1 Hz by default) stay on the stepping thread: through a sending thread of their
        # own, tests/ros/test_bad_input.py lost track of the reports (cause not found yet; see the report)
        self._diag_sender = None
        self.reporter.sender = self._sender
        self._cmd_topics = [topic(f"{ch}_voltage_cmd") for ch in CHANNELS]
        # lockstep: the stepping thread takes the commands itself (dcdea_ros.command_intake), else the executor
        self._intake = CommandIntake(self, self._on_command) if self.cfg["lockstep"] else None
        self._subs = [
            self._intake.subscribe(Float64, t.name, qos_for(t), raw=True) if self._intake is not None else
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
        if last_decision():
            self.get_logger().info(f"transport: {last_decision()}")
        self._simctl = None  # simulation_interfaces (dcdea_ros.sim_protocol), when its types can be had
        self._best_effort_seen: dict[str, list[str]] = {}  # command publishers whose QoS never matches
        self._setup_simulation_control()

    # ---------------------------------------------------------------- parameters
    def _lockstep_publish_steps(self) -> int:
        """Control steps per output publish in lockstep (lockstep_publish_rate_hz; 0: the handshake period)."""
        rate = self.cfg["lockstep_publish_rate_hz"]
        if rate <= 0:
            return self.cfg["lockstep_period_steps"]
        steps = self.cfg["control_rate_hz"] / rate
        if abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
            raise ConfigError(f"lockstep_publish_rate_hz: {rate:g} must divide control_rate_hz "
                              f"{self.cfg['control_rate_hz']:g} (a whole number of control steps per publish)")
        return int(round(steps))

    def _output_keys(self) -> list[str]:
        """The output topics to publish (publish_topics; empty: all of this scene's)."""
        available = [t.key for t in SCALAR_OUTPUTS] + ["rod_state", "state"]
        if self.scene.has_leg:
            available.append("joint_states")
        text = self.cfg["publish_topics"].strip()
        if not text:
            return available
        keys = [k.strip() for k in text.split(",") if k.strip()]
        for k in keys:
            if k not in available:
                raise ConfigError(f"publish_topics: {k!r} is not an output topic of scene {self.scene.name!r} "
                                  f"(one of {', '.join(available)})")
        return keys

    def _on_params_set(self, parameters) -> None:
        with self._lock:
            for p in parameters:
                if p.name in _LIVE:
                    self.cfg[p.name] = p.value
                elif p.name in self._fault_params:  # from the next control step on
                    self.device.set_fault(*self._fault_params[p.name], bool(p.value))
                    self.get_logger().warning(f"fault {p.name} {'set' if p.value else 'cleared'} at "
                                              f"t={self.sim_time_s():.6f} s")
            self.device.set_rules(self.cfg)
            self.gate.timeout_s = self.cfg["lockstep_timeout_s"]
            self.gate.channels = self.cfg["lockstep_channels"]
            self._throttle.period_s = self.cfg["warn_throttle_s"]
            self.reporter.hold_s = self.cfg["diagnostics_hold_s"]
            self.pacer.max_lag_s = self.cfg["max_lag_s"]
            self._schedule.set_rate(self.cfg["control_rate_hz"], self.cfg["publish_rate_hz"])
            if any(p.name == "real_time_factor" for p in parameters):
                self.pacer.set_real_time_factor(self.cfg["real_time_factor"], time.monotonic())
            self._lock.notify_all()

    # ---------------------------------------------------------------- inputs
    def _on_command(self, index: int, msg: Float64, info=None) -> None:
        try:
            self._take_command(index, msg, info)
        except Exception:  # noqa: BLE001 - a bug here must not take the device down
            self._throttle("error", "command_callback", "command handling failed:\n" + traceback.format_exc())

    def _take_command(self, index: int, msg: Float64 | bytes, info) -> None:
        raw = _command_value(msg)
        # each publisher's sequence numbers tell how many commands it sent (keep-last-1 drops the
        # rest in the middleware)
        published = self._sequences.published(index, info)
        with self._lock:
            verdict = self.device.write_channel(index, raw, published)
            flooding = self.guard.channels[index].flooding
        self.gate.command_arrived(index)
        ch = CHANNELS[index]
        if verdict != Verdict.ACCEPTED:
            if verdict == Verdict.REJECTED_NON_FINITE:
                g = self.guard.channels[index]
                applied = g.applied_v(self.stepper.t_s)
                why = "the last good command" if applied == g.held_v else \
                    f"the last good command {g.held_v:g} V ramped down by the command timeout"
                self._throttle("warning", f"{ch}_{verdict}",
                               f"{ch} command {raw!r} rejected (non-finite); applied: {applied:g} V ({why})")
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
        return self.stepper.t_s

    @property
    def events_by_name(self) -> dict[str, int]:
        return self.reporter.events_by_name

    # ---------------------------------------------------------------- stepping thread
    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._simctl is not None:
            self._simctl.cancel_all()
        self.gate.stop()
        if self._intake is not None:
            self._intake.wake()
        with self._lock:
            self._lock.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        for sender in (self._sender, self._diag_sender):
            if sender is not None:
                sender.close()

    def _run(self) -> None:
        name_os_thread("dcdea_step")
        try:
            self._loop()
        except Exception:  # noqa: BLE001 - a publish after shutdown, or a bug: never a silent death
            if not self._stop.is_set() and self.context.ok():
                self.get_logger().fatal("stepping thread failed:\n" + traceback.format_exc())
                self._stop.set()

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
            return clock_ok and self.gate.ready(counts())

        self._hold_until(ready, lambda: f"lockstep: waiting for command publishers (matched {counts()})")

    def _wait_for_subscribers(self) -> None:
        """Volatile readers only get what is published after the writer matched them: hold t=0 until
        ``lockstep_wait_for_subscribers`` readers of dcdea/state are matched (on the writer's side)."""
        need = self.cfg["lockstep_wait_for_subscribers"]
        if "state" not in self._pubs:
            raise ConfigError("lockstep_wait_for_subscribers: needs 'state' in publish_topics")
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
        self._publish_instant(True)
        self.pacer.start(time.monotonic())
        self.reporter.restart_window()
        last_step_wall = time.monotonic()
        while not self._stop.is_set():
            ctl = self._simctl
            if ctl is not None and (ctl.state != PLAYING or ctl.pending and not self.cfg["lockstep"]):
                if not self._serve_simulation_control(ctl):
                    break
                last_step_wall = time.monotonic()
                continue
            now = time.monotonic()
            if now >= diag_next:
                self._publish_diagnostics()
                diag_next = now + 1.0 / self.cfg["diagnostics_rate_hz"]
            if self.cfg["lockstep"]:
                k = self.stepper.k
                if self.gate.is_handshake(k) and not self._handshake():
                    break
                if ctl is not None and ctl.pending:
                    # a reset in lockstep: after the controller's answer to this instant (no answer of
                    # the old time left in flight); one that moved time is followed by its handshake
                    if not self._serve_simulation_control(ctl):
                        break
                    if self.stepper.k != k:
                        continue
                n = self._lockstep_chunk(k)
                rtf = self.cfg["real_time_factor"]
                if rtf > 0:
                    wait = last_step_wall + n * self._dt_s / rtf - time.monotonic()
                    if wait > 0 and self._stop.wait(wait):
                        break
                last_step_wall = time.monotonic()
                self._step(n)
                self.pacer.steps_done += n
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
                self._step()
                if self._stop.is_set():
                    break
            if self.cfg["real_time_factor"] <= 0:
                time.sleep(0)  # let the executor thread take commands and parameter sets

    def _lockstep_chunk(self, k: int) -> int:
        """Control steps from ``k`` to the next instant someone asked for: the next handshake, the next
        output publish, or the next step (lockstep_clock_every_step)."""
        if self.cfg["lockstep_clock_every_step"]:
            return 1
        every = self._lockstep_publish_every
        return min(self.gate.next_handshake(k), (k // every + 1) * every) - k

    def _handshake(self) -> bool:
        """Wait at a lockstep handshake (dcdea_ros.lockstep); False when the node stops."""
        first = self.stepper.k == 0
        repeat = self._zero_repeat if first else None
        pump = self._intake.take if self._intake is not None else None
        verdict = self.gate.wait(first, on_idle=repeat, pump=pump)
        if verdict == HANDSHAKE:
            return True
        if verdict == STOPPED or self._stop.is_set():
            return False
        self._throttle("warning", "lockstep_timeout",
                       f"lockstep: no fresh commands within {self.cfg['lockstep_timeout_s']:g} s at "
                       f"t={self.sim_time_s():.6f} s; advancing anyway "
                       f"({self.gate.timeouts} timeouts so far)")
        return True

    def _publish_clock(self) -> None:
        """/clock for the current step, as CDR bytes (msg_defs.wire)."""
        data = wire.clock_bytes(self._stamp_ns(self.stepper.k))
        if self._sender is not None:
            self._sender.submit(((self._clock_pub, data),))
        else:
            self._clock_pub.publish(data)

    def _tick_clock(self) -> None:
        """The instant of the current step: mark the lockstep gate at a handshake step, then publish
        /clock (if owned; in lockstep only at handshakes unless lockstep_clock_every_step)."""
        self._mark_handshake()
        self._publish_clock_if_due()

    def _mark_handshake(self) -> bool:
        """At a handshake step, before anything the controller answers goes out: what arrived before
        this instant is not its answer. True at a handshake step."""
        if not self.gate.is_handshake(self.stepper.k):
            return False
        if self._intake is not None:
            self._intake.take(0.0)
        self.gate.mark_tick()
        return True

    def _publish_clock_if_due(self) -> None:
        k = self.stepper.k
        lean = self.cfg["lockstep"] and not self.cfg["lockstep_clock_every_step"]
        if self._clock_pub is not None and (not lean or self.gate.is_handshake(k)):
            if k == 0 and self._zero_repeat is not None:
                self._zero_repeat.arm()  # before publishing (see dcdea_ros.lockstep)
            self._publish_clock()
            self.stats["clock_published"] += 1

    def _matched_at_t0(self) -> tuple[int, ...]:
        """Readers of /clock and writers of the commands matched so far (the t=0 repeat trigger)."""
        clock = self._clock_pub.get_subscription_count() if self._clock_pub is not None else 0
        return (clock, *(sub.get_publisher_count() for sub in self._subs))

    def _apply_requests(self) -> None:
        """Reset / reset_statistics requested by the services, at a step boundary."""
        with self._lock:
            if self._reset_requested:
                self._reset_requested = False
                self.device.reset("state")
                self.stats["resets"] += 1
                self.get_logger().info(f"model reset at t={self.sim_time_s():.6f} s")
            if self._reset_stats_requested:
                self._reset_stats_requested = False
                self.pacer.reset_statistics()

    def _on_timeout_started(self, ch: str) -> None:
        self._throttle("warning", f"{ch}_timeout",
                       f"no {ch} command for {self.cfg['command_timeout_s']:g} s: ramping to 0 V at "
                       f"{self.cfg['timeout_ramp_v_per_s']:g} V/s")

    def _on_step_error(self, exc: Exception, t_s: float) -> None:
        self.stats["step_errors"] += 1
        self._throttle("error", "step_error", f"advance failed at t={t_s:.6f} s: {exc!r}; state held")

    def _step(self, n: int = 1) -> None:
        self._apply_requests()
        k0 = self.stepper.k
        events = self.device.advance(n, self._on_timeout_started, self._on_step_error)
        try:
            if events:
                self._on_events(events)
            self._publish_instant(self._schedule.due(k0, self.stepper.k))
        except Exception:  # noqa: BLE001 - a publish after shutdown ends the loop; anything else is logged
            if self._stop.is_set() or not self.context.ok():
                raise
            self.stats["step_errors"] += 1
            self._throttle("error", "step_error", "publishing failed:\n" + traceback.format_exc())

    def _on_events(self, events) -> None:
        for ev in events:
            self.reporter.count_event(ev)
            level = "error" if ev.fatal else "warning"
            extra = " -> safe state (inputs forced to 0 V; call the reset service)" if ev.fatal else ""
            self._throttle(level, f"event_{ev.name}", f"solver event {ev.name} at t={ev.t_s:.6f} s: "
                           f"{ev.detail}{extra}")
        self._publish_diagnostics()

    def _publish_instant(self, outputs_due: bool) -> None:
        """What goes out at the current step: the handshake mark, /clock and (when due) the outputs,
        the answered topic first (``lockstep_answered_topic``); the rest overlaps the answer."""
        if not self._state_first or not outputs_due:
            self._tick_clock()
            if outputs_due:
                self._publish_outputs()
            return
        self._mark_handshake()
        self._publish_outputs(1)  # dcdea/state
        self._publish_clock_if_due()
        self._publish_outputs(start=1)

    def _publish_outputs(self, stop: int | None = None, start: int = 0) -> None:
        """The output topics ``[start:stop]`` of ``_pubs`` (the state first) for the current step:
        one gather from the raw output vector to the ``dcdea/state`` row (``STATE_FIELDS`` order),
        the messages of the published topics refilled from it. Non-finite values: the last good row."""
        if start == 0:
            self._row, bad = self.device.read()
            if bad:
                self._report_bad_row(bad)
            if self._row is None:
                return
        elif self._row is None:
            return
        keys = self._pub_keys[start:stop]
        pubs = self._pub_list[start:stop]
        if self.device.faults.configured:  # a dropped-out signal: none of the topics that carry it
            dropped = self.device.dropped  # as the read of this instant found them
            if dropped:
                kept = set(topics_without(keys, dropped))
                keys, pubs = zip(*[(k, p) for k, p in zip(keys, pubs) if k in kept]) if kept else ((), ())
        msgs = self._out_wire.fill_row(self._row, self._stamp_ns(self.stepper.k), keys)
        if self._sender is not None:
            self._sender.submit(list(zip(pubs, (msgs[key] for key in keys))))
        else:
            for key, pub in zip(keys, pubs):
                pub.publish(msgs[key])
        if stop is None:
            self.stats["published"] += 1
        if self._truth_pub is not None and (stop is None or stop > 1) and self.device.truth is not None:
            truth = self._out_wire.fill_row(self.device.truth, self._stamp_ns(self.stepper.k), ("state",))["state"]
            if self._sender is not None:
                self._sender.submit(((self._truth_pub, truth),))
            else:
                self._truth_pub.publish(truth)

    def _report_bad_row(self, bad: tuple[str, ...]) -> None:
        self.stats["non_finite_outputs"] += 1
        self._throttle("error", "non_finite_output", f"non-finite outputs {list(bad)} at t={self.sim_time_s():.6f} s; "
                       "publishing the last good sample")

    # ---------------------------------------------------------------- diagnostics
    def diagnostics_reports(self) -> list[convert.StatusReport]:
        self._check_command_publishers()
        best_effort = self._best_effort_command_publishers()
        reports = self.reporter.reports(self.sim, self.sim_time_s(), self._epoch_ns,
                                        self.get_clock().now().nanoseconds) + [self._faults_report()]
        if any(best_effort.values()):
            reports = _name_best_effort(reports, best_effort)
        return self._simulation_state_report(reports) if self._simctl is not None else reports

    def _faults_report(self) -> convert.StatusReport:
        """WARN naming every fault active now (scheduled or live), OK otherwise; the count of each
        fault's activations and the commands a command_loss ignored."""
        dev = self.device
        if dev.faults.configured:
            dev.faults.update(self.sim_time_s())
        active = dev.faults.names()
        level, msg = (convert.WARN, "fault active: " + ", ".join(active)) if active else (convert.OK, "no fault")
        values = {f"activations.{name}": n for name, n in sorted(dev.faults.counts.items())}
        values.update({"active": ",".join(active), "top_commands_lost": dev.lost_commands[0],
                       "bottom_commands_lost": dev.lost_commands[1]})
        return convert.StatusReport(f"{self.reporter.hardware_id}: faults", level, msg, self.reporter.hardware_id,
                                    values)


    def _check_command_publishers(self) -> None:
        """Who publishes on each command topic (any type), for diagnostics; a warning when that
        changes to more than one publisher or to a publisher of another type."""
        for ch, spec in zip(CHANNELS, self._cmd_topics):
            name = self.resolve_topic_name(spec.name)
            pubs = [(_node_name(i.node_namespace, i.node_name), i.topic_type, bytes(i.endpoint_gid))
                    for i in self.get_publishers_info_by_topic(name)]
            if pubs == self.reporter.publishers.get(ch):
                continue
            self.reporter.publishers[ch] = pubs
            good = [p[0] for p in pubs if p[1] == COMMAND_TYPE]
            other = [f"{p[0]} ({p[1]})" for p in pubs if p[1] != COMMAND_TYPE]
            if len(good) > 1:
                self._throttle("warning", f"{ch}_publishers", f"{len(good)} publishers on {name}: "
                               f"{', '.join(sorted(good))}; the latest command wins (the voltage flips between them)")
            if other:
                self._throttle("warning", f"{ch}_other_type", f"publisher(s) on {name} of another type than "
                               f"{COMMAND_TYPE} never match: {', '.join(sorted(other))}")

    def _publish_diagnostics(self) -> None:
        reports = self.diagnostics_reports()
        stamp = self._stamp_ns(self.stepper.k) if self.cfg["publish_clock"] else self.get_clock().now().nanoseconds
        msg = convert.diagnostic_array(stamp, reports)
        if self._diag_sender is not None:
            from rclpy.serialization import serialize_message
            self._diag_sender.submit(((self._diag_pub, serialize_message(msg)),))
        else:
            self._diag_pub.publish(msg)

    def _on_publish_error(self, exc: Exception) -> None:
        if not self._stop.is_set() and self.context.ok():
            self.stats["step_errors"] += 1
            self._throttle("error", "publish_error", f"publishing failed: {exc!r}")

    # ---------------------------------------------------------------- simulation_interfaces
    def _setup_simulation_control(self) -> None:
        """The standard's services and action under the node (``~/...``), or one line why not."""
        from dcdea_ros import sim_control

        types, why = sim_control.load_interfaces()
        if types is None:
            self.get_logger().warning(f"simulation_interfaces services not offered: {why}")
            return
        from dcdea_ros.sim_protocol import SimulationControl
        from dcdea_ros.sim_services import SimulationServices

        self._simctl = SimulationControl(PLAYING, on_quit=self._quit_soon, wake=self._wake_stepping)
        self._sim_services = SimulationServices(self, types, self._simctl, self._reset_wait_s)

    def _reset_wait_s(self) -> float:
        """How long a reset waits for the stepping thread (it may wait at a lockstep handshake)."""
        return max(5.0, 2.0 * self.cfg["lockstep_timeout_s"])

    def _wake_stepping(self) -> None:
        with self._lock:
            self._lock.notify_all()
        if self._intake is not None:
            self._intake.wake()

    def _quit_soon(self) -> None:
        """SetSimulationState QUITTING: the node shuts down once the reply is out."""
        import rclpy

        def quit_now():
            self._quit_timer.cancel()
            self.get_logger().info("simulation_interfaces: QUITTING requested, shutting down")
            rclpy.try_shutdown(context=self.context)

        self._quit_timer = self.create_timer(0.2, quit_now)

    def _serve_simulation_control(self, ctl) -> bool:
        """At a step boundary: serve the waiting requests; while paused or stopped, hold (diagnostics
        still go out); on resume re-anchor the clock lock. False when the node stops."""
        diag_next = time.monotonic()
        while not self._stop.is_set():
            if not ctl.serve(self._run_requested_steps, self._apply_simulation_reset):
                return False
            if not ctl.holding:
                break
            now = time.monotonic()
            if now >= diag_next:
                self._publish_diagnostics()
                diag_next = now + 1.0 / self.cfg["diagnostics_rate_hz"]
            with self._lock:
                if ctl.holding and not ctl.pending and not self._stop.is_set():
                    self._lock.wait(min(0.05, max(0.0, diag_next - now)))
        if ctl.take_resumed():
            # as mujoco_ros2_control on resume: the schedule starts again now, no catch-up burst
            self.pacer.start(time.monotonic())
            self.reporter.restart_window()
            self.get_logger().info(f"simulation_interfaces: playing from t={self.sim_time_s():.6f} s")
        return not self._stop.is_set()

    def _run_requested_steps(self, n: int, progress) -> bool:
        """StepSimulation / SimulateSteps: n control steps as the loop takes them (lockstep: with
        its handshakes), the last instant's outputs published, and (free-running) everything
        submitted actually published before this returns. False when the node stops."""
        k_start = self.stepper.k
        k_end = k_start + n
        published_at = None
        while self.stepper.k < k_end:
            if self._stop.is_set():
                return False
            k = self.stepper.k
            if self.cfg["lockstep"]:
                if self.gate.is_handshake(k) and not self._handshake():
                    return False
                m = min(self._lockstep_chunk(k), k_end - k)
            else:
                m = 1
            before = self.stats["published"]
            self._step(m)
            self.pacer.steps_done += m
            published_at = self.stepper.k if self.stats["published"] != before else published_at
            if progress is not None:
                progress(self.stepper.k - k_start, k_end - self.stepper.k)
        if published_at != self.stepper.k:
            self._publish_outputs()  # the reply's instant is the last published one
        if self._sender is not None:
            self._sender.flush(5.0)
        return True

    def _apply_simulation_reset(self, scope: str) -> None:
        """ResetSimulation (and STOPPED): the device restarted (``Device.restart``), the solver events
        forgotten; the new instant is published (lockstep: a handshake at it follows)."""
        k_before = self.stepper.k
        with self._lock:
            answered = [ch.held_v for ch in self.guard.channels]
            self.device.restart(scope)
            if self.cfg["lockstep"] and scope == "state":
                # the controller's answer to this handshake instant is a command for this time: kept
                for ch, v in zip(self.guard.channels, answered):
                    ch.held_v, ch.last_accept_t_s = v, self.stepper.t_s
        if scope in ("state", "all"):
            self.reporter.events_by_name.clear()
            self.reporter.last_event = None
        self.stats["resets"] += 1
        self.get_logger().info(f"simulation_interfaces: reset {scope} (t={k_before * self._dt_s:.6f} s -> "
                               f"{self.sim_time_s():.6f} s)")
        if self.stepper.k != k_before:
            self._publish_instant(True)  # /clock jumps: controllers follow it
        else:
            self._publish_outputs()  # same instant: the controller's answer to it still counts
        if self._sender is not None:
            self._sender.flush(5.0)

    def _best_effort_command_publishers(self) -> dict[str, list[str]]:
        """Per channel, the nodes publishing its commands best-effort (sensor-data QoS): they never match
        the reliable command subscription, so they drive nothing; a warning when that list changes."""
        from rclpy.qos import ReliabilityPolicy

        out = {}
        for ch, spec in zip(CHANNELS, self._cmd_topics):
            name = self.resolve_topic_name(spec.name)
            nodes = sorted(_node_name(i.node_namespace, i.node_name) for i in self.get_publishers_info_by_topic(name)
                           if i.topic_type == COMMAND_TYPE
                           and i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT)
            out[ch] = nodes
            if nodes and nodes != self._best_effort_seen.get(ch):
                self._throttle("warning", f"{ch}_best_effort",
                               f"best-effort publisher(s) on {name} never match its reliable subscription and drive "
                               f"nothing: {', '.join(nodes)} (publish with reliable QoS, depth 1)")
            self._best_effort_seen[ch] = nodes
        return out

    def _simulation_state_report(self, reports: list) -> list:
        """The simulator entry says when the simulation is held (paused or stopped), OK level."""
        import dataclasses

        from dcdea_ros.sim_protocol import STATE_NAMES

        state = self._simctl.state
        out = []
        for r in reports:
            if r.name.endswith(": simulator"):
                values = {**r.values, "simulation_state": STATE_NAMES.get(state, str(state))}
                if state != PLAYING and r.level != convert.ERROR:
                    r = dataclasses.replace(r, level=convert.OK, message=f"{STATE_NAMES[state]} "
                                            "(simulation_interfaces): no stepping; step_simulation or PLAYING")
                r = dataclasses.replace(r, values=values)
            out.append(r)
        return out


def _command_value(msg: Float64 | bytes) -> float:
    """The raw commanded value (may be non-finite) of a command taken as a message (the executor's
    subscriptions) or as CDR bytes (the lockstep intake)."""
    return convert.command_value_from_cdr(msg) if isinstance(msg, bytes) else convert.command_value(msg)


def _name_best_effort(reports: list, best_effort: dict[str, list[str]]) -> list:
    """The command entries name their best-effort publishers (WARN unless already worse)."""
    import dataclasses

    out = []
    for r in reports:
        for ch, nodes in best_effort.items():
            if nodes and r.name.endswith(f": {ch} command"):
                values = {**r.values, "best_effort_publishers": ", ".join(nodes)}
                if r.level <= convert.WARN:
                    r = dataclasses.replace(r, level=convert.WARN, message=(
                        f"best-effort publisher(s) never match the reliable subscription: {', '.join(nodes)}"
                        + ("" if r.level == convert.OK else f"; {r.message}")))
                r = dataclasses.replace(r, values=values)
        out.append(r)
    return out


def _node_name(namespace: str, name: str) -> str:
    """A publisher's node, by its full name ("a node not yet discovered" until its name arrives)."""
    if name == "_NODE_NAME_UNKNOWN_":
        return "(a node not yet discovered)"
    return f"{namespace.rstrip('/')}/{name}"


def _start(node: SimNode) -> None:
    # start-up objects (numba, rclpy, message types) never need collecting again: keep the
    # collector's full passes short while the clock lock runs
    gc.collect()
    gc.freeze()
    node.start()


def main(argv: list[str] | None = None) -> int:
    import sys

    from dcdea_ros.managed import wants_managed

    if wants_managed(sys.argv if argv is None else argv):  # -p managed:=true: a lifecycle node
        from dcdea_ros.managed import ManagedSimNode
        return run_node("sim_node", ManagedSimNode, argv, stop=ManagedSimNode.stop)
    return run_node("sim_node", SimNode, argv, start=_start, stop=SimNode.stop)

if __name__ == "__main__":
    raise SystemExit(main())
