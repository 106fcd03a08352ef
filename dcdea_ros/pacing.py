"""Clock-locked scheduling of control steps, and bounded-memory timing statistics (no ROS).

Step ``k`` (simulated interval ``[k dt, (k+1) dt]``) is due at wall time
``anchor + (k + 1 - anchor_step) * dt / rtf`` on a monotonic clock: simulated time never runs
ahead of the scaled wall clock. When the stepping loop wakes late, every step already due is
executed back to back (catch-up), so simulated time does not drift from the clock; a wake that
finds more than one step due is an **overrun** (counted, with the number of late steps). Only a
lag beyond ``max_lag_s`` (e.g. the machine was suspended) re-anchors the schedule: a **resync**,
counted and reported, the one case where drift is accepted. ``rtf = 0`` means as fast as
possible: every step is due at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Histogram", "Pacer", "name_os_thread"]


def name_os_thread(name: str) -> bool:
    """Give the calling thread an OS-visible name (Linux prctl PR_SET_NAME, at most 15 bytes), so
    ``top -H`` and /proc/<pid>/task/*/comm tell the stepping thread apart; False where unsupported."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(15, name.encode()[:15], 0, 0, 0) == 0  # 15 = PR_SET_NAME
    except (OSError, AttributeError):
        return False


class Histogram:
    """Fixed-bin histogram of non-negative durations [s] (10 us bins to 100 ms, then overflow)."""

    def __init__(self, bin_s: float = 10e-6, max_s: float = 0.1):
        self.bin_s = bin_s
        self.counts = np.zeros(int(round(max_s / bin_s)) + 1, dtype=np.int64)
        self.max_s = 0.0
        self.n = 0

    def add(self, value_s: float) -> None:
        value_s = max(0.0, value_s)
        i = min(int(value_s / self.bin_s), len(self.counts) - 1)
        self.counts[i] += 1
        self.n += 1
        if value_s > self.max_s:
            self.max_s = value_s

    def percentile(self, q: float) -> float:
        """Upper edge of the bin holding the q-quantile (0 < q <= 1); 0 when empty."""
        if self.n == 0:
            return 0.0
        k = int(np.searchsorted(np.cumsum(self.counts), math.ceil(q * self.n)))
        return min((k + 1) * self.bin_s, self.max_s) if k < len(self.counts) - 1 else self.max_s

    def reset(self) -> None:
        self.counts[:] = 0
        self.max_s = 0.0
        self.n = 0

    def summary_ms(self) -> dict[str, float]:
        return {"p50_ms": round(self.percentile(0.5) * 1e3, 3), "p99_ms": round(self.percentile(0.99) * 1e3, 3),
                "max_ms": round(self.max_s * 1e3, 3), "n": self.n}


@dataclass
class Pacer:
    period_s: float
    real_time_factor: float = 1.0
    max_lag_s: float = 0.5

    def __post_init__(self) -> None:
        if not (self.period_s > 0 and math.isfinite(self.period_s)):
            raise ValueError(f"period_s: {self.period_s!r} must be > 0")
        self.steps_done = 0
        self.overruns = 0  # wakes that found more than one step due
        self.overrun_steps = 0  # steps executed at least one period late
        self.resyncs = 0
        self._anchor_wall = 0.0
        self._anchor_step = 0
        self._last_wake: float | None = None
        self.lateness = Histogram()  # how late each step ran vs its due time (cumulative)
        self.lateness_window = Histogram()  # same, since the last diagnostics report
        self.period_error = Histogram()  # |wake-to-wake interval - period| when one step was due

    def reset_statistics(self) -> None:
        """Zero the counters and histograms (not the schedule)."""
        self.overruns = self.overrun_steps = self.resyncs = 0
        for h in (self.lateness, self.lateness_window, self.period_error):
            h.reset()
        self._last_wake = None

    def start(self, now_s: float) -> None:
        self._anchor_wall = now_s
        self._anchor_step = self.steps_done
        self._last_wake = None

    def set_real_time_factor(self, rtf: float, now_s: float) -> None:
        """Change the factor without a jump: re-anchor at the current step."""
        self.real_time_factor = float(rtf)
        self.start(now_s)

    def due_time(self, step: int) -> float:
        """Wall time at which ``step`` (0-based) may run; -inf when rtf == 0."""
        if self.real_time_factor <= 0:
            return -math.inf
        return self._anchor_wall + (step + 1 - self._anchor_step) * self.period_s / self.real_time_factor

    def next_due(self) -> float:
        return self.due_time(self.steps_done)

    def due(self, now_s: float) -> int:
        """Number of steps due at ``now_s`` (>= 0); counts overruns and resyncs."""
        if self.real_time_factor <= 0:
            return 1
        # a step due within a millionth of a period counts as due (float rounding of the schedule)
        tol = 1e-6 * self.period_s / self.real_time_factor
        if now_s < self.next_due() - tol:
            return 0
        n = int(math.floor((now_s - self._anchor_wall) * self.real_time_factor / self.period_s + 1e-6)) \
            - (self.steps_done - self._anchor_step)
        n = max(n, 1)
        lag = now_s - self.next_due()
        if lag > self.max_lag_s:
            self.resyncs += 1
            self._anchor_wall = now_s - self.period_s / self.real_time_factor
            self._anchor_step = self.steps_done
            n = 1
        elif n > 1:
            self.overruns += 1
            self.overrun_steps += n - 1
        return n

    def record_step(self, now_s: float, single_due: bool) -> None:
        """Record that the next step ran at ``now_s``."""
        if self.real_time_factor > 0:
            late = now_s - self.next_due()
            self.lateness.add(late)
            self.lateness_window.add(late)
            if single_due and self._last_wake is not None:
                self.period_error.add(abs(now_s - self._last_wake - self.period_s / self.real_time_factor))
            self._last_wake = now_s if single_due else None
        self.steps_done += 1
