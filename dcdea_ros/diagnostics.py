"""The device's diagnostics as plain data (no ROS): counters in, ``StatusReport`` entries out.

``DiagnosticsReporter.reports()`` gives four entries (simulator, solver events, one per command
channel, clock); the node publishes them as a ``DiagnosticArray``. Rates and the CPU share are
measured over the window since the previous report; the counters are cumulative.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Mapping

from msg_defs import convert
from msg_defs.interface import CHANNELS

from dcdea_ros.command_rules import BAD_VERDICTS, CommandGuard
from dcdea_ros.pacing import Pacer

__all__ = ["DiagnosticsReporter"]


class DiagnosticsReporter:
    """Counts what the node reports (``stats``, solver events) and builds the status entries.

    ``cfg``: the node's parameter values (read at each report: live parameters show at once);
    ``pacer``, ``guard``: the node's clock lock and command rules; ``gate``: its lockstep gate
    (or None). ``clock`` / ``cpu``: wall and process-CPU clocks (injectable for tests).
    """

    def __init__(self, hardware_id: str, scene_name: str, cfg: Mapping[str, Any], pacer: Pacer,
                 guard: CommandGuard, dt_s: float, gate=None, clock: Callable[[], float] = time.monotonic,
                 cpu: Callable[[], float] = time.process_time) -> None:
        self.hardware_id = hardware_id
        self.scene_name = scene_name
        self.cfg = cfg
        self.pacer = pacer
        self.guard = guard
        self.gate = gate
        self.dt_s = dt_s
        self._clock, self._cpu = clock, cpu
        self.stats: dict[str, Any] = {
            "published": 0, "non_finite_outputs": 0, "step_errors": 0, "events_total": 0, "resets": 0,
            "clock_published": 0,
        }
        self.events_by_name: dict[str, int] = {}
        self.last_event = None
        # each channel's counters at the last report: "since the last report" = the difference
        self._reported_counts = [g.counters() for g in guard.channels]
        self.restart_window()

    def restart_window(self) -> None:
        """Start the rate window now (the stepping loop calls it at t=0)."""
        self._window = {"wall": self._clock(), "steps": self.pacer.steps_done, "published": self.stats["published"],
                        "cpu": self._cpu()}

    def count_event(self, ev) -> None:
        self.stats["events_total"] += 1
        self.events_by_name[ev.name] = self.events_by_name.get(ev.name, 0) + 1
        self.last_event = ev

    @property
    def lockstep_handshakes(self) -> int:
        return self.gate.handshakes if self.gate is not None else 0

    @property
    def lockstep_timeouts(self) -> int:
        return self.gate.timeouts if self.gate is not None else 0

    def reports(self, sim, sim_time_s: float, epoch_ns: int = 0) -> list[convert.StatusReport]:
        """The status entries now; closes the rate window."""
        return [self._simulator(sim, sim_time_s), self._events(sim),
                *(self._channel(i, ch) for i, ch in enumerate(CHANNELS)), self._clock_report(epoch_ns)]

    def _simulator(self, sim, sim_time_s: float) -> convert.StatusReport:
        now, cpu = self._clock(), self._cpu()
        w, pacer, stats, cfg = self._window, self.pacer, self.stats, self.cfg
        span = max(now - w["wall"], 1e-9)
        steps = pacer.steps_done - w["steps"]
        published = stats["published"] - w["published"]
        cpu_share = (cpu - w["cpu"]) / span
        lat_w, lat = pacer.lateness_window.summary_ms(), pacer.lateness.summary_ms()
        per = pacer.period_error.summary_ms()
        self._window = {"wall": now, "steps": pacer.steps_done, "published": stats["published"], "cpu": cpu}
        pacer.lateness_window.reset()
        level, msg = convert.OK, "running"
        if sim.safe_state:
            level, msg = convert.ERROR, "safe state: inputs forced to 0 V (call dcdea/reset)"
        elif stats["non_finite_outputs"] or stats["step_errors"]:
            level, msg = convert.ERROR, "non-finite outputs or step errors (see values)"
        elif pacer.resyncs:
            level, msg = convert.WARN, "clock lock re-anchored (resync) at least once"
        return convert.StatusReport(f"{self.hardware_id}: simulator", level, msg, self.hardware_id, {
            "scene": self.scene_name, "solver": sim.solver, "sim_time_s": f"{sim_time_s:.6f}",
            "steps": pacer.steps_done, "control_rate_hz": cfg["control_rate_hz"],
            "achieved_steps_per_wall_s": round(steps / span, 2),
            "publish_rate_hz": cfg["publish_rate_hz"],
            "achieved_publish_per_wall_s": round(published / span, 2),
            "real_time_factor": cfg["real_time_factor"],
            "achieved_real_time_factor": round(steps * self.dt_s / span, 4),
            "overruns": pacer.overruns, "overrun_steps": pacer.overrun_steps,
            "resyncs": pacer.resyncs,
            "lateness_window_p50_ms": lat_w["p50_ms"], "lateness_window_p99_ms": lat_w["p99_ms"],
            "lateness_window_max_ms": lat_w["max_ms"],
            "lateness_p50_ms": lat["p50_ms"], "lateness_p99_ms": lat["p99_ms"], "lateness_max_ms": lat["max_ms"],
            "period_error_p50_ms": per["p50_ms"], "period_error_p99_ms": per["p99_ms"],
            "period_error_max_ms": per["max_ms"],
            "cpu_share": round(cpu_share, 4), "safe_state": sim.safe_state,
            "published": stats["published"], "non_finite_outputs": stats["non_finite_outputs"],
            "step_errors": stats["step_errors"], "resets": stats["resets"],
        })

    def _events(self, sim) -> convert.StatusReport:
        level = convert.ERROR if sim.safe_state else (convert.WARN if self.events_by_name else convert.OK)
        last = self.last_event
        msg = "no solver events" if not self.events_by_name else f"last: {last.name} at t={last.t_s:.6f} s"
        return convert.StatusReport(f"{self.hardware_id}: solver events", level, msg, self.hardware_id, {
            "events_total": self.stats["events_total"], **{f"count_{k}": v for k, v in self.events_by_name.items()},
            "last_detail": last.detail if last else "",
        })

    def _channel(self, i: int, ch: str) -> convert.StatusReport:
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
        return convert.StatusReport(f"{self.hardware_id}: {ch} command", level, msg, self.hardware_id, c)

    def _clock_report(self, epoch_ns: int) -> convert.StatusReport:
        cfg = self.cfg
        level = convert.WARN if self.lockstep_timeouts else convert.OK
        return convert.StatusReport(f"{self.hardware_id}: clock", level,
                                    "lockstep" if cfg["lockstep"] else "free-running", self.hardware_id, {
            "publish_clock": cfg["publish_clock"], "lockstep": cfg["lockstep"],
            "lockstep_period_steps": cfg["lockstep_period_steps"],
            "lockstep_handshakes": self.lockstep_handshakes,
            "lockstep_timeouts": self.lockstep_timeouts,
            "clock_published": self.stats["clock_published"],
            "stamp_epoch_ns": 0 if cfg["publish_clock"] else epoch_ns,
        })
