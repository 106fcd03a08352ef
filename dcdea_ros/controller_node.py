"""controller_node: the paper's antagonistic drive (duty-ratio square pairs, sine option) as commands.

Publishes ``dcdea/top/voltage_cmd`` and ``dcdea/bottom/voltage_cmd`` at ``publish_rate_hz``,
sampling a ``sim_core.waveforms.Waveform`` at grid instants ``k / publish_rate_hz`` (so edges are
exact multiples of the publish period and every sample is exactly 0 V or the amplitude).

Time base: with ``use_sim_time:=true`` the node follows ``/clock`` and publishes once per new
publish tick of simulated time (t = simulated time, so a lockstep run is reproducible): the first
``/clock`` stamp of a tick is answered, later stamps of the same tick are not. An exact repeat of
the stamp it answered (a lockstep simulator still waiting at that handshake) is answered again
only when a command reader matched after the answer was sent (it may be the simulator's, which
missed it); otherwise the reliable answer is already on its way, and a second one would complete
the simulator's *next* handshake with this tick's values (one period of lag). Otherwise
it runs on a steady wall timer with t = 0 at start. Every waveform parameter is live; setting
``preset`` loads that preset's values into them. A change of ``frequency_hz`` or ``preset``
restarts the cycle at the next tick (no partial period, no glitch).
"""

from __future__ import annotations

from typing import Any

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64

from msg_defs.convert import ns_from_stamp
from msg_defs.interface import CHANNELS, topic
from msg_defs.qos import qos_for
from sim_core.params import ConfigError
from sim_core.waveforms import PRESETS, Waveform

from dcdea_ros.ros_params import NodeParam, choices_validator, declare_node_params, unknown_overrides
from dcdea_ros.shutdown import run_node

__all__ = ["CONTROLLER_PARAMS", "ControllerNode", "waveform_from_params", "main"]

NODE_NAME = "dcdea_controller"
WAVEFORM_FIELDS = ("waveform", "amplitude_v", "amplitude_bottom_v", "frequency_hz", "duty_ratio_top",
                   "duty_ratio_bottom", "phase_top", "phase_bottom")

CONTROLLER_PARAMS: tuple[NodeParam, ...] = (
    NodeParam("preset", "leg_energy_recovery", "", "load a preset's waveform (\"\" = use the fields below)",
              choices=("",) + tuple(sorted(PRESETS))),
    NodeParam("waveform", "square", "", "square pair, rectified (half-wave) sine, offset sine, or constant",
              choices=("square", "sine_half_wave", "sine_offset", "constant")),
    NodeParam("amplitude_v", 3000.0, "V", "on-level of the square pair / sine amplitude / constant top level",
              0.0, 20000.0),
    NodeParam("amplitude_bottom_v", -1.0, "V", "bottom channel level; -1 = same as amplitude_v", -1.0, 20000.0),
    NodeParam("frequency_hz", 0.5, "Hz", "cycle frequency", 1e-4, 1000.0),
    NodeParam("duty_ratio_top", 0.5, "1", "fraction of the cycle the top membrane is on", 0.0, 1.0),
    NodeParam("duty_ratio_bottom", 0.4, "1", "fraction of the cycle the bottom membrane is on", 0.0, 1.0),
    NodeParam("phase_top", 0.0, "1", "start of the top on-phase, in cycles", 0.0, 1.0),
    NodeParam("phase_bottom", 0.6, "1", "start of the bottom on-phase, in cycles (1 - both = passive gap)",
              0.0, 1.0),
    NodeParam("publish_rate_hz", 1000.0, "Hz", "command publish rate (edges fall on its grid)", 0.1, 10000.0),
    NodeParam("enabled", True, "", "false: publish 0 V on both channels"),
    NodeParam("duration_s", 0.0, "s", "after this long (node time base), publish 0 V once and stop; 0 = run "
              "forever", 0.0, 1e9),
)


def waveform_from_params(values: dict[str, Any]) -> Waveform:
    """Build the Waveform the fields describe (ConfigError names a bad field)."""
    bottom = values["amplitude_bottom_v"]
    return Waveform(values["waveform"], float(values["amplitude_v"]), float(values["frequency_hz"]),
                    float(values["duty_ratio_top"]), float(values["duty_ratio_bottom"]), float(values["phase_top"]),
                    float(values["phase_bottom"]), None if bottom < 0 else float(bottom))


def preset_values(name: str) -> dict[str, Any]:
    w = PRESETS[name]
    return {"waveform": w.kind, "amplitude_v": w.amplitude_v,
            "amplitude_bottom_v": -1.0 if w.amplitude_bottom_v is None else w.amplitude_bottom_v,
            "frequency_hz": w.frequency_hz, "duty_ratio_top": w.duty_ratio_top,
            "duty_ratio_bottom": w.duty_ratio_bottom, "phase_top": w.phase_top, "phase_bottom": w.phase_bottom}


class ControllerNode(Node):
    def __init__(self, **kwargs: Any):
        super().__init__(NODE_NAME, **kwargs)
        self.cfg = declare_node_params(self, CONTROLLER_PARAMS)
        unknown = unknown_overrides(self)
        if unknown:
            raise ConfigError(f"{unknown[0]}: unknown parameter of {self.get_fully_qualified_name()}")
        explicit = set(getattr(self, "_parameter_overrides", {}))
        if self.cfg["preset"]:
            # a preset gives the defaults; fields set explicitly (-p / params file) still win
            loaded = {k: v for k, v in preset_values(self.cfg["preset"]).items() if k not in explicit}
            self.cfg.update(loaded)
            self.set_parameters([rclpy.parameter.Parameter(k, value=v) for k, v in loaded.items()])
        self.waveform = waveform_from_params(self.cfg)
        self.add_on_set_parameters_callback(choices_validator(CONTROLLER_PARAMS))
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._on_params_set)
        self._pubs = [self.create_publisher(Float64, topic(f"{ch}_voltage_cmd").name,
                                            qos_for(topic(f"{ch}_voltage_cmd"))) for ch in CHANNELS]
        self._anchor_tick = 0  # tick at which the current waveform's cycle started
        self._last_tick: int | None = None
        self._last_stamp_ns: int | None = None  # the /clock stamp last answered
        self._matched_at_answer: tuple[int, ...] = ()
        self.repeated = 0  # answers re-sent for an exact repeat of a /clock
        self._finished = False
        self._last_values: tuple[float, float] | None = None
        self.published = 0
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        self._period_ns = self._period()
        if self._sim_time:
            self._clock_sub = self.create_subscription(ClockMsg, topic("clock").name, self._on_clock,
                                                       qos_for(topic("clock")))
            self._timer = None
        else:
            self._steady = Clock(clock_type=ClockType.STEADY_TIME)
            self._t0_ns = self._steady.now().nanoseconds
            self._timer = self.create_timer(self._period_ns * 1e-9, self._on_timer, clock=self._steady)
        self.get_logger().info(
            f"{self.waveform} at {self.cfg['publish_rate_hz']:g} Hz, time base "
            f"{'/clock (sim time)' if self._sim_time else 'steady wall clock'}")

    def _period(self) -> int:
        return max(1, int(round(1e9 / self.cfg["publish_rate_hz"])))

    # ------------------------------------------------------------ parameters
    def _validate(self, parameters):
        from rcl_interfaces.msg import SetParametersResult
        values = dict(self.cfg)
        for p in parameters:
            values[p.name] = p.value
        if any(p.name == "preset" and p.value for p in parameters):
            return SetParametersResult(successful=True)
        try:
            waveform_from_params(values)
        except (ConfigError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _on_params_set(self, parameters) -> None:
        names = {p.name for p in parameters}
        for p in parameters:
            if p.name in self.cfg:
                self.cfg[p.name] = p.value
        if "preset" in names and self.cfg["preset"]:
            loaded = preset_values(self.cfg["preset"])
            self.cfg.update(loaded)
            # reflect the loaded fields in the parameters (this re-enters the callbacks once, harmlessly)
            self.set_parameters([rclpy.parameter.Parameter(k, value=v) for k, v in loaded.items()])
        if names & set(WAVEFORM_FIELDS) or "preset" in names:
            self.waveform = waveform_from_params(self.cfg)
            if names & {"frequency_hz", "preset"} and self._last_tick is not None:
                self._anchor_tick = self._last_tick + 1
            self.get_logger().info(f"waveform: {self.waveform}")
        if "publish_rate_hz" in names:
            self._period_ns = self._period()
            self._last_tick = None
            self._last_stamp_ns = None
            if self._timer is not None:
                self._timer.cancel()
                self.destroy_timer(self._timer)
                self._t0_ns = self._steady.now().nanoseconds
                self._anchor_tick = 0
                self._timer = self.create_timer(self._period_ns * 1e-9, self._on_timer, clock=self._steady)

    # ------------------------------------------------------------ ticks
    def _on_clock(self, msg: ClockMsg) -> None:
        stamp_ns = ns_from_stamp(msg.clock)
        self._tick(stamp_ns // self._period_ns, stamp_ns)

    def _on_timer(self) -> None:
        self._tick(int(round((self._steady.now().nanoseconds - self._t0_ns) / self._period_ns)))

    def value_at_tick(self, tick: int) -> tuple[float, float]:
        t_s = (tick - self._anchor_tick) * self._period_ns * 1e-9
        return self.waveform.value(t_s)

    def _matched(self) -> tuple[int, ...]:
        return tuple(p.get_subscription_count() for p in self._pubs)

    def _tick(self, tick: int, stamp_ns: int | None = None) -> None:
        if self._finished:
            return
        if stamp_ns is not None and stamp_ns == self._last_stamp_ns:
            # an exact repeat of the /clock we answered: a lockstep simulator is still waiting at
            # this handshake. Every command reader matched when we answered gets the answer
            # (reliable); re-send only if a reader matched since (the simulator's may have missed it)
            matched = self._matched()
            if self._last_values is not None and any(n > m for n, m in zip(matched, self._matched_at_answer)):
                self._matched_at_answer = matched
                self._pubs[0].publish(Float64(data=self._last_values[0]))
                self._pubs[1].publish(Float64(data=self._last_values[1]))
                self.repeated += 1
            return
        if self._last_tick is not None and tick <= self._last_tick:
            return  # a later /clock of a tick already answered (lockstep_period_steps > 1)
        self._last_tick = tick
        t_s = tick * self._period_ns * 1e-9
        duration = self.cfg["duration_s"]
        if duration > 0 and t_s >= duration:
            self._finished = True
            top, bottom = 0.0, 0.0
            self.get_logger().info(f"duration {duration:g} s reached: 0 V published, stopping")
        elif not self.cfg["enabled"]:
            top, bottom = 0.0, 0.0
        else:
            top, bottom = self.value_at_tick(tick)
        self._matched_at_answer = self._matched()  # before publishing: a reader matching later re-gets it
        self._last_stamp_ns = stamp_ns
        self._pubs[0].publish(Float64(data=top))
        self._pubs[1].publish(Float64(data=bottom))
        self._last_values = (top, bottom)
        self.published += 1

    @property
    def finished(self) -> bool:
        return self._finished


def main(argv: list[str] | None = None) -> int:
    return run_node("controller_node", ControllerNode, argv)

if __name__ == "__main__":
    raise SystemExit(main())
