"""The bad-input rules for voltage commands, as a plain object (no ROS, no wall clock).

Per channel, with ``t_s`` the simulated time at which a command is received or used:

* **non-finite** (NaN, +-inf): rejected; the last good value is held.
* **negative** -> clamped to 0 V; **above max_voltage_v** -> clamped to ``max_voltage_v``.
* **timeout**: ``command_timeout_s`` after the last accepted command (0 disables), the held
  value ramps linearly to 0 V at ``timeout_ramp_v_per_s``; the next good command takes over at once.
* **flood**: the latest command at each control step wins (keep-last-1 QoS, nothing queues);
  an arrival rate above ``flood_rate_hz`` over a 1 s window (simulated time) is reported.

Every rule counts its occurrences; the node turns the returned verdicts into throttled
warnings and diagnostics entries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["InputRules", "Verdict", "BAD_VERDICTS", "ChannelGuard", "CommandGuard"]


@dataclass(frozen=True)
class InputRules:
    max_voltage_v: float = 3000.0
    command_timeout_s: float = 0.5
    timeout_ramp_v_per_s: float = 10000.0
    flood_rate_hz: float = 2000.0
    flood_window_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("max_voltage_v", "command_timeout_s", "timeout_ramp_v_per_s", "flood_rate_hz", "flood_window_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: {v!r} must be a finite number >= 0")
        if self.timeout_ramp_v_per_s <= 0 or self.flood_window_s <= 0:
            raise ValueError("timeout_ramp_v_per_s and flood_window_s must be > 0")


class Verdict:
    ACCEPTED = "accepted"
    REJECTED_NON_FINITE = "rejected_non_finite"
    CLAMPED_NEGATIVE = "clamped_negative"
    CLAMPED_OVER_LIMIT = "clamped_over_limit"


#: The verdicts that flag a bad command; each is also the name of its ChannelGuard counter.
BAD_VERDICTS = (Verdict.REJECTED_NON_FINITE, Verdict.CLAMPED_NEGATIVE, Verdict.CLAMPED_OVER_LIMIT)


@dataclass
class ChannelGuard:
    """One channel's held command and counters."""

    name: str
    rules: InputRules
    held_v: float = 0.0  # last accepted (clamped) command
    last_accept_t_s: float | None = None
    received: int = 0
    accepted: int = 0
    rejected_non_finite: int = 0
    clamped_negative: int = 0
    clamped_over_limit: int = 0
    timeouts: int = 0
    floods: int = 0
    superseded: int = 0  # commands replaced by a newer one before a control step used them
    dropped_by_queue: int = 0  # older commands the keep-last-1 queue replaced before we took them
    last_raw: float = 0.0
    _timed_out: bool = False
    _unused: bool = False
    _window_start_t_s: float = 0.0
    _window_count: int = 0
    flooding: bool = False
    arrival_rate_hz: float = 0.0

    def submit(self, raw: float, t_s: float, published: int = 1) -> str:
        """Apply the rules to one received command; return the verdict.

        ``published``: commands the sender published since the previous one we took (from the
        publication sequence number; > 1 when the keep-last-1 queue dropped older ones).
        """
        if published != 1:
            published = max(1, int(published))
            self.dropped_by_queue += published - 1
        self.received += 1
        self.last_raw = raw
        self._count_arrival(t_s, published)
        if not 0.0 <= raw <= self.rules.max_voltage_v:  # also NaN
            return self._submit_bad(raw, t_s)
        self._accept(float(raw), t_s)
        return Verdict.ACCEPTED

    def _submit_bad(self, raw: float, t_s: float) -> str:
        if not math.isfinite(raw):
            self.rejected_non_finite += 1
            return Verdict.REJECTED_NON_FINITE
        if raw < 0.0:
            self.clamped_negative += 1
            self._accept(0.0, t_s)
            return Verdict.CLAMPED_NEGATIVE
        self.clamped_over_limit += 1
        self._accept(self.rules.max_voltage_v, t_s)
        return Verdict.CLAMPED_OVER_LIMIT

    def _accept(self, value: float, t_s: float) -> None:
        if self._unused:
            self.superseded += 1
        self._unused = True
        self.held_v = value
        self.last_accept_t_s = t_s
        self.accepted += 1
        self._timed_out = False

    def _count_arrival(self, t_s: float, n: int = 1) -> None:
        rules = self.rules
        if t_s - self._window_start_t_s >= rules.flood_window_s or t_s < self._window_start_t_s:
            span = max(t_s - self._window_start_t_s, rules.flood_window_s)
            self.arrival_rate_hz = self._window_count / span if span > 0 else 0.0
            was = self.flooding
            self.flooding = self.arrival_rate_hz > rules.flood_rate_hz
            if self.flooding and not was:
                self.floods += 1
            self._window_start_t_s = t_s
            self._window_count = 0
        self._window_count += n
        # a flood shows within its first window, before the window closes
        if not self.flooding and self._window_count > rules.flood_rate_hz * rules.flood_window_s:
            self.flooding = True
            self.floods += 1
            span = max(t_s - self._window_start_t_s, rules.flood_window_s * 1e-3)
            self.arrival_rate_hz = self._window_count / span

    def value(self, t_s: float) -> tuple[float, bool]:
        """The value to apply at simulated time ``t_s`` and whether a timeout began just now."""
        self._unused = False
        if self.last_accept_t_s is None or self.rules.command_timeout_s <= 0:
            return self.held_v, False
        quiet = t_s - self.last_accept_t_s
        if quiet < self.rules.command_timeout_s:
            return self.held_v, False
        started = not self._timed_out
        if started:
            self.timeouts += 1
            self._timed_out = True
        ramped = self.held_v - self.rules.timeout_ramp_v_per_s * (quiet - self.rules.command_timeout_s)
        # a flood that stopped is no longer a flood
        self.flooding = False
        return max(0.0, min(self.held_v, ramped)), started

    def applied_v(self, t_s: float) -> float:
        """What ``value(t_s)`` gives, without its side effects (counting): for messages."""
        if self.last_accept_t_s is None or self.rules.command_timeout_s <= 0:
            return self.held_v
        late = t_s - self.last_accept_t_s - self.rules.command_timeout_s
        if late < 0:
            return self.held_v
        return max(0.0, min(self.held_v, self.held_v - self.rules.timeout_ramp_v_per_s * late))

    def constant_until_s(self, t_s: float) -> float:
        """Simulated time before which ``value`` stays what it is at ``t_s`` (no new command
        assumed): the start of the command timeout, ``t_s`` itself while the ramp runs, inf when
        nothing can change (no command yet, timeout disabled, ramp finished at 0 V)."""
        if self.last_accept_t_s is None or self.rules.command_timeout_s <= 0:
            return math.inf
        start = self.last_accept_t_s + self.rules.command_timeout_s
        if t_s < start:
            return start
        ramped = self.held_v - self.rules.timeout_ramp_v_per_s * (t_s - start)
        return math.inf if ramped <= 0.0 else t_s

    @property
    def timed_out(self) -> bool:
        return self._timed_out

    def counters(self) -> dict[str, float]:
        return {
            "received": self.received, "accepted": self.accepted,
            "rejected_non_finite": self.rejected_non_finite,
            "clamped_negative": self.clamped_negative, "clamped_over_limit": self.clamped_over_limit,
            "timeouts": self.timeouts, "timed_out": self._timed_out, "floods": self.floods,
            "flooding": self.flooding, "superseded": self.superseded, "dropped_by_queue": self.dropped_by_queue,
            "arrival_rate_hz": round(self.arrival_rate_hz, 1), "held_v": self.held_v,
            "last_raw": self.last_raw,
        }


@dataclass
class CommandGuard:
    """Both channels (top, bottom)."""

    rules: InputRules = field(default_factory=InputRules)

    def __post_init__(self) -> None:
        self.channels = (ChannelGuard("top", self.rules), ChannelGuard("bottom", self.rules))

    def set_rules(self, rules: InputRules) -> None:
        self.rules = rules
        for ch in self.channels:
            ch.rules = rules
            ch.held_v = min(ch.held_v, rules.max_voltage_v)

    def submit(self, index: int, raw: float, t_s: float, published: int = 1) -> str:
        return self.channels[index].submit(raw, t_s, published)

    def constant_until_s(self, t_s: float) -> float:
        """Simulated time before which ``values`` stays what it is at ``t_s`` (see ChannelGuard)."""
        return min(ch.constant_until_s(t_s) for ch in self.channels)

    def take(self, t_s: float) -> tuple[float, float, list[str], float]:
        """``values(t_s)`` and ``constant_until_s(t_s)`` in one call: (top, bottom, the channels whose
        timeout began now, the time before which the values stay). Without a watchdog (timeout
        disabled, or no command yet) that is the held values until ever, with no per-channel work."""
        top, bottom = self.channels
        timeout = self.rules.command_timeout_s
        ta, tb = top.last_accept_t_s, bottom.last_accept_t_s
        if timeout <= 0 or (ta is None and tb is None):
            top._unused = bottom._unused = False
            return top.held_v, bottom.held_v, [], math.inf
        if (ta is not None and tb is not None and t_s - ta < timeout and t_s - tb < timeout
                and t_s < ta + timeout and t_s < tb + timeout):  # value's and constant_until_s's tests
            # both channels fresh (the lockstep case): held values until the earlier timeout start
            top._unused = bottom._unused = False
            return top.held_v, bottom.held_v, [], min(ta, tb) + timeout
        (u0, u1), started = self.values(t_s)
        return u0, u1, started, self.constant_until_s(t_s)

    def values(self, t_s: float) -> tuple[tuple[float, float], list[str]]:
        """(top, bottom) to apply at ``t_s`` and the names of channels whose timeout began now."""
        out, started = [], []
        for ch in self.channels:
            v, s = ch.value(t_s)
            out.append(v)
            if s:
                started.append(ch.name)
        return (out[0], out[1]), started
