"""``dcdea simulate`` with an instrument or faults (the scene's ``instrument:`` / ``faults:``
sections, or ``--set instrument.field=value``): the device itself (``dcdea_ros.device.Device``),
stepped in this process one control step of ``dt_s`` at a time under the scene's drive, so that
the CSV holds what the bench would measure and, beside each column, its true value
(``<column>_true``). No ROS.

Rows are the device's: at ``t_k`` the state after step k, the supply columns the amplifier's
output held over the step that ended at ``t_k`` (as ``dcdea/state``), the currents at that step's
end. ``load_power_w`` is not a device output (no sensor measures it): the model's value.
Without an instrument and faults ``dcdea simulate`` runs the compiled offline core as before.

The bag of such a run (``dcdea simulate --bag``, :func:`bag_samples` into
``dcdea_ros.bag_io.write_device_bag``) carries the same measured rows at the bag's publish
instants: on every output topic the measured value, no message on a topic while a signal it
carries drops out (``dcdea/state`` keeps it, NaN), and the true row on ``dcdea/truth``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from msg_defs import signals
from sim_core import health, model

from dcdea_ros.device import Device

__all__ = ["DeviceSample", "InstrumentedRun", "bag_samples", "instrumented", "simulate_instrumented"]

def _state_label(column: str) -> str:
    """The dcdea/state label of a CSV column (msg_defs.signals, the one vocabulary)."""
    return signals.signal(column).state_field


def instrumented(scene) -> bool:
    """The scene's instrument is not ideal or it has faults (``dcdea simulate`` then runs the device);
    ConfigError names a bad field of either section."""
    from dcdea_ros.faults import faults_from_list
    from dcdea_ros.instrument import instrument_from_mapping

    return not instrument_from_mapping(scene.instrument).ideal or bool(faults_from_list(scene.faults))


@dataclass(frozen=True)
class DeviceSample:
    """One read of the device: what sim_node publishes at control step ``k`` (``dt_ns`` apart)."""

    k: int
    row: tuple  # the measured dcdea/state row (STATE_FIELDS order; NaN where a signal drops out)
    truth: tuple  # the true row (dcdea/truth)
    dropped: tuple  # the dcdea/state labels dropped out (their topics publish nothing)


@dataclass
class InstrumentedRun:
    columns: dict  # CSV column -> np.ndarray: t_s, the measured columns, then <column>_true
    events: dict = field(default_factory=dict)  # event name -> first time [s]
    samples: list = field(default_factory=list)  # DeviceSample of every CSV row, in time order
    dt_ns: int = 0  # the device's control step [ns]

    @property
    def stable(self) -> bool:
        return not any(name in health.FATAL for name in self.events)


def simulate_instrumented(scene, column_names, solver: str, dt_s: float, duration_s: float,
                          record_every: int = 1) -> InstrumentedRun:
    """The run of ``scene`` under its drive through the device (instrument and faults from the
    scene); ``column_names``: the CSV header without t_s (``dcdea_ros.cli.simulate_column_names``)."""
    dev = Device(scene, {"solver": solver, "control_rate_hz": 1.0 / dt_s, "command_timeout_s": 0.0,
                         "max_voltage_v": 20000.0})
    at = {label: j for j, label in enumerate(dev.last_good.labels)}
    n_steps = int(round(duration_s / dt_s))
    drive = scene.drive
    load, samples = [], []
    events: dict[str, float] = {}
    p_load = model.OUT_NAMES.index("p_load_w")
    for k in range(n_steps + 1):
        if k % record_every == 0:
            row, _ = dev.read()
            if row is not None:
                samples.append(DeviceSample(k, row, dev.truth, dev.dropped))
                load.append(float(dev.sim.output_vector()[p_load]))
        if k == n_steps:
            break
        top, bottom = drive.value(dev.t_s)
        dev.write(float(top), float(bottom))
        for ev in dev.advance(1):
            events.setdefault(ev.name, ev.t_s)
    m = np.array([s.row for s in samples], dtype=float).reshape(-1, len(at))
    tr = np.array([s.truth for s in samples], dtype=float).reshape(-1, len(at))
    cols = {"t_s": m[:, 0]}
    for name in column_names:
        cols[name] = np.asarray(load) if name == "load_power_w" else m[:, at[_state_label(name)]]
    for name in column_names:
        cols[f"{name}_true"] = np.asarray(load) if name == "load_power_w" else tr[:, at[_state_label(name)]]
    return InstrumentedRun(cols, events, samples, dev.dt_ns)


def bag_samples(run: InstrumentedRun, every_steps: int):
    """The samples of ``run`` at every ``every_steps``-th control step (the bag's publish instants:
    a subset of the CSV's rows, so the bag and the CSV of one run agree value for value)."""
    return [s for s in run.samples if s.k % every_steps == 0]
