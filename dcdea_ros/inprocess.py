"""The lockstep device in the caller's process: no DDS, no child processes.

``InProcessDevice`` is what ``sim_node`` does in lockstep, minus the transport: the same
``Simulator`` (scene, overrides, solver, sub-steps), the same command rules
(``dcdea_ros.command_rules``: clamp, NaN, watchdog), the same ``DeviceStepper`` (one compiled call
per controller period while the commands are held), the same outputs (``msg_defs`` labels, the
device's time ``k * dt``). The driver is called at every handshake instant on the state of that
instant, exactly as ``dcdea_ros.testing``'s DDS driver answers ``dcdea/state``; so the two runs
agree (a test checks it to 1e-12). ``dcdea_ros.testing.virtual_device(..., transport="inprocess")``
uses it; a bag, when asked, is written with ``dcdea_ros.bag_io``'s writer.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from msg_defs import interface as api
from sim_core import model
from sim_core.scene import load_scene
from sim_core.simulator import Simulator, outputs_from_vector

from dcdea_ros.command_rules import CommandGuard, InputRules
from dcdea_ros.lockstep import DeviceStepper

__all__ = ["InProcessDevice", "InProcessResult", "state_index"]

Driver = Callable[[float, dict], Sequence[float]]


def state_index(has_leg: bool) -> np.ndarray:
    """Where each ``STATE_FIELDS`` value sits in ``[t, u_top, u_bottom, 0, *model outputs]``.

    Found by feeding ``msg_defs.output_values`` distinct numbers (so it follows the converters,
    never a copy of them): a sample is then one numpy gather instead of an ``Outputs`` object and
    a dict per publish."""
    y = np.arange(10.0, 10.0 + model.N_OUT)
    values = api.output_values(outputs_from_vector(-1.0, y, (-2.0, -3.0), has_leg))
    where = {-1.0: 0, -2.0: 1, -3.0: 2, 0.0: 3, **{float(v): 4 + j for j, v in enumerate(y)}}
    return np.array([where[v] for v in values.values()], dtype=np.int64)


@dataclasses.dataclass
class InProcessResult:
    """Every published state (``{t_ns: STATE_FIELDS values}``), and the loop's counters."""

    samples: dict[int, tuple[float, ...]]
    handshakes: int
    wall_s: float
    calls: int  # compiled Simulator calls
    events: list
    bag_counts: dict[str, int] | None = None


class InProcessDevice:
    """One lockstep device: ``run(driver, duration_s)``; parameters as sim_node's (``params``:
    ``max_voltage_v``, ``command_timeout_s``, ``timeout_ramp_v_per_s``, ``flood_rate_hz``)."""

    def __init__(self, scene: str, *, overrides: dict[str, Any] | None = None, solver: str = "ros2",
                 n_substeps: int = 1, control_rate_hz: float = 1000.0, period_steps: int = 1,
                 publish_every: int | None = None, params: dict[str, Any] | None = None) -> None:
        from dcdea_ros.sim_node import SIM_PARAMS  # the device's defaults, one schema

        cfg = {p.name: p.default for p in SIM_PARAMS}
        cfg.update(params or {})
        self.scene = load_scene(scene, dict(overrides)) if overrides else load_scene(scene)
        self.sim = Simulator(self.scene, solver=solver, n_substeps=int(n_substeps))
        self.dt_ns = int(round(1e9 / float(control_rate_hz)))
        self.period_steps = int(period_steps)
        self.publish_every = int(publish_every or period_steps)
        if self.period_steps < 1 or self.publish_every < 1 or self.period_steps % self.publish_every:
            raise ValueError(f"publish every {self.publish_every} control steps must divide the handshake period "
                             f"of {self.period_steps} (the driver answers the state of each handshake)")
        self.guard = CommandGuard(InputRules(float(cfg["max_voltage_v"]), float(cfg["command_timeout_s"]),
                                             float(cfg["timeout_ramp_v_per_s"]), float(cfg["flood_rate_hz"])))
        self.stepper = DeviceStepper(self.sim, self.guard, self.dt_ns)
        self._labels = [label for label, _ in api.STATE_FIELDS]
        self._state_index = state_index(self.scene.has_leg)
        self._last_good: tuple[float, ...] | None = None

    def _row(self) -> tuple[float, ...] | None:
        """The dcdea/state sample the device would publish now (the last good one over non-finite
        outputs; None before any good one): ``msg_defs.output_values`` of the Simulator's outputs,
        gathered from the raw output vector in one indexing (``state_index``)."""
        u = self.stepper.u_applied
        z = np.concatenate(((self.stepper.t_s, u[0], u[1], 0.0), self.sim.output_vector()))
        row = tuple(z[self._state_index].tolist())
        if not math.isfinite(sum(row)) and any(not math.isfinite(v) for v in row):
            return self._last_good
        self._last_good = row
        return row

    def run(self, driver: Driver, duration_s: float, bag: str | Path | None = None, storage: str = "mcap",
            record: Sequence[str] = ("state", "rod_state", "joint_states", "top_voltage_cmd",
                                     "bottom_voltage_cmd", "clock")) -> InProcessResult:
        """Step to ``duration_s`` (simulated), calling ``driver(t_s, state)`` at every handshake."""
        end_ns = int(round(float(duration_s) * 1e9))
        samples: dict[int, tuple[float, ...]] = {}
        events: list = []
        writer = _BagOut(bag, storage, self.scene, record) if bag is not None else None
        handshakes = 0
        wall0 = time.perf_counter()
        stepper, guard = self.stepper, self.guard
        try:
            while True:
                k = stepper.k
                t_ns = k * self.dt_ns
                handshake = k % self.period_steps == 0
                if writer is not None and handshake:
                    writer.clock(t_ns)
                row = self._row() if k % self.publish_every == 0 else None
                if row is not None:
                    samples[t_ns] = row
                    if writer is not None:
                        writer.outputs(self.sim.outputs(), row[0], t_ns)
                if t_ns >= end_ns:
                    break
                if handshake:
                    state = samples.get(t_ns)
                    if state is None:  # non-finite outputs and no good sample yet: nothing was published
                        raise RuntimeError(f"non-finite outputs at t={stepper.t_s:.6f} s before any good sample")
                    top, bottom = driver(state[0], dict(zip(self._labels, state)))
                    t_s = stepper.t_s
                    guard.submit(0, float(top), t_s)
                    guard.submit(1, float(bottom), t_s)
                    handshakes += 1
                    if writer is not None:
                        writer.commands(t_ns, float(top), float(bottom))
                n = min((k // self.period_steps + 1) * self.period_steps,
                        (k // self.publish_every + 1) * self.publish_every) - k
                events.extend(stepper.advance(n))
        finally:
            counts = writer.close() if writer is not None else None
        return InProcessResult(samples, handshakes, time.perf_counter() - wall0, stepper.calls, events, counts)


class _BagOut:
    """The topics the recorder would have recorded, written with ``dcdea_ros.bag_io.BagWriter``,
    logged at simulated time."""

    def __init__(self, path, storage: str, scene, record: Sequence[str]) -> None:
        from dcdea_ros.bag_io import BagWriter, typestore

        self._store = typestore()
        self._has_leg = scene.has_leg
        keys = [k for k in record if k != "diagnostics" and (k != "joint_states" or scene.has_leg)]
        self._writer = BagWriter(path, storage=storage).open()
        self._names = {}
        for key in keys:
            spec = api.topic(key)
            self._names[key] = api.absolute_name("/", spec.name)
            self._writer.add_topic(self._names[key], spec.type_name)  # no offered QoS: nothing was offered
        T = self._store.types
        self._f64 = T["std_msgs/msg/Float64"]
        self._clock_t, self._time_t = T["rosgraph_msgs/msg/Clock"], T["builtin_interfaces/msg/Time"]

    def clock(self, t_ns: int) -> None:
        if "clock" in self._names:
            sec, nsec = divmod(t_ns, 1_000_000_000)
            self._writer.write(self._names["clock"], t_ns, self._clock_t(clock=self._time_t(sec=sec, nanosec=nsec)))

    def outputs(self, out, t_s: float, t_ns: int) -> None:
        from dcdea_ros.bag_io import offline_messages

        out = dataclasses.replace(out, t_s=t_s)
        for key, msg in offline_messages(out, has_leg=self._has_leg, store=self._store):
            if key in self._names:
                self._writer.write(self._names[key], t_ns, msg)

    def commands(self, t_ns: int, top: float, bottom: float) -> None:
        for key, v in (("top_voltage_cmd", top), ("bottom_voltage_cmd", bottom)):
            if key in self._names:
                self._writer.write(self._names[key], t_ns, self._f64(data=v))

    def close(self) -> dict[str, int]:
        counts = self._writer.counts()
        self._writer.close()
        return counts
