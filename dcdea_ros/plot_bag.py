"""Plot a recorded (or offline) bag: ``dcdea plot BAG --png OUT``.

One column per device (namespace) found in the bag; rows: supply and membrane voltages [kV],
supply currents [uA], stroke [mm], strain energy [mJ], knee angle [deg] (when the device has a
leg) against time [s], and the energy per drive cycle [mJ]: the electrical input energy
(integral of the positive part of ``input_power_w``, from the samples: its accuracy is that of
the publish rate against the ~30 ms electrical time constant) and the strain-energy swing.
``energy_per_cycle`` also returns the net input (with recovery, the signed integral), which
equals the input whenever the supply is switched to 0 V rather than absorbing charge.  Cycles start at the rising
edges of the top supply voltage; without two such edges the whole record is one "cycle".

Data come from ``dcdea/state`` (every output, stamped with simulated time in its ``t_s``
field) when recorded, else from the individual scalar topics and ``joint_states`` on the bag's
log time.  Uses matplotlib's Agg backend (no display needed).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dcdea_ros.bag_io import TopicSeries, read_series

__all__ = ["DeviceSeries", "device_series", "energy_per_cycle", "plot_bag"]

_STATE = "dcdea/state"


@dataclass
class DeviceSeries:
    """One device's signals as arrays (SI units), keyed like ``msg_defs.STATE_FIELDS``."""

    namespace: str
    t_s: np.ndarray
    values: dict[str, np.ndarray]
    has_leg: bool

    def __getitem__(self, key: str) -> np.ndarray:
        return self.values[key]


def _namespaces(topics) -> list[str]:
    found = set()
    for name in topics:
        for suffix in ("/" + _STATE, "/dcdea/stroke", "/joint_states"):
            if name.endswith(suffix):
                found.add(name[: -len(suffix)])
    return sorted(found)


def device_series(series: dict[str, TopicSeries]) -> list[DeviceSeries]:
    """Group a bag's topics by device namespace ('' for an un-namespaced device)."""
    from msg_defs import interface as api

    devices = []
    for ns in _namespaces(series):
        state = series.get(f"{ns}/{_STATE}")
        joints = series.get(f"{ns}/joint_states")
        has_leg = joints is not None and len(joints) > 0
        if state is not None and len(state) and "t_s" in state.fields:
            order = np.argsort(state["t_s"], kind="stable")
            values = {k: v[order] for k, v in state.fields.items()}
            t = values["t_s"]
            devices.append(DeviceSeries(ns, t, values, has_leg))
            continue
        # no combined state: assemble from the scalar topics on the log time
        values: dict[str, np.ndarray] = {}
        t = None
        labels = {spec.key: spec for spec in api.SCALAR_OUTPUTS}
        from msg_defs.interface import STATE_FIELDS

        label_of = {path: label for label, path in STATE_FIELDS}
        for key, spec in labels.items():
            ts = series.get(f"{ns}/{spec.name}")
            if ts is None or not len(ts):
                continue
            if t is None:
                t = ts.t_s
            if len(ts) == len(t):
                values[label_of[spec.outputs_field]] = ts["data"]
        if has_leg and t is not None and len(joints) == len(t):
            key = next((k for k in joints.fields if k.endswith(".position")), None)
            if key:
                values["knee_angle_rad"] = joints[key]
        if t is None:
            continue
        t = t - t[0] if t[0] > 1e6 else t  # wall-clock log times: plot from 0
        devices.append(DeviceSeries(ns, t, values, has_leg))
    return devices


def _cycle_starts(t: np.ndarray, supply_top: np.ndarray | None) -> np.ndarray:
    if supply_top is None or len(t) < 3:
        return np.array([0])
    on = supply_top > 0.5 * np.max(supply_top) if np.max(supply_top) > 0 else np.zeros_like(supply_top, bool)
    rises = np.flatnonzero(on[1:] & ~on[:-1]) + 1
    if on[0]:
        rises = np.concatenate([[0], rises])
    return rises


def energy_per_cycle(dev: DeviceSeries) -> dict[str, np.ndarray]:
    """Per drive cycle: start time [s], input energy without / with recovery [J], strain-energy swing [J]."""
    t = dev.t_s
    p = dev.values.get("input_power_w")
    es = dev.values.get("strain_energy_j")
    starts = _cycle_starts(t, dev.values.get("top_supply_voltage_v"))
    bounds = list(starts) if len(starts) >= 2 else [0, len(t) - 1]
    if len(starts) >= 2:  # a last cycle that runs to the end of the record without a closing edge
        period = float(np.median(np.diff(t[starts])))
        if t[-1] - t[starts[-1]] >= period - 1.5 * float(np.median(np.diff(t))):
            bounds.append(len(t) - 1)
    out = {"t_start_s": [], "e_in_j": [], "e_in_recovery_j": [], "es_swing_j": []}
    for a, b in zip(bounds[:-1], bounds[1:]):
        sl = slice(a, b + 1)
        out["t_start_s"].append(t[a])
        if p is not None:
            out["e_in_j"].append(np.trapezoid(np.maximum(p[sl], 0.0), t[sl]))
            out["e_in_recovery_j"].append(np.trapezoid(p[sl], t[sl]))
        else:
            out["e_in_j"].append(np.nan)
            out["e_in_recovery_j"].append(np.nan)
        out["es_swing_j"].append(np.ptp(es[sl]) if es is not None else np.nan)
    return {k: np.asarray(v, dtype=float) for k, v in out.items()}


def _plot_or_note(ax, t, series: list[tuple[str, np.ndarray | None, float]], ylabel: str) -> None:
    drawn = False
    for label, y, scale in series:
        if y is not None and len(y) == len(t):
            ax.plot(t, y * scale, label=label, lw=1.0)
            drawn = True
    if not drawn:
        ax.text(0.5, 0.5, "not recorded", ha="center", va="center", transform=ax.transAxes, color="0.5")
    elif len(series) > 1:
        ax.legend(fontsize=7, loc="upper right")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)


def plot_bag(bag_path: str | os.PathLike, png_path: str | os.PathLike, title: str | None = None) -> Path:
    """Render ``bag_path`` to ``png_path`` (see the module docstring); returns the PNG path."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    devices = device_series(read_series(bag_path))
    if not devices:
        raise ValueError(f"{bag_path}: no device topics (dcdea/state, dcdea/stroke or joint_states) in the bag")
    rows = 6
    fig, axes = plt.subplots(rows, len(devices), figsize=(6.5 * len(devices), 2.0 * rows + 0.8),
                             squeeze=False, sharex="col")
    for col, dev in enumerate(devices):
        v, t = dev.values.get, dev.t_s
        ax = axes[:, col]
        _plot_or_note(ax[0], t, [("top supply", v("top_supply_voltage_v"), 1e-3),
                                 ("bottom supply", v("bottom_supply_voltage_v"), 1e-3),
                                 ("top membrane", v("top_voltage_v"), 1e-3),
                                 ("bottom membrane", v("bottom_voltage_v"), 1e-3)], "voltage [kV]")
        _plot_or_note(ax[1], t, [("top", v("top_current_a"), 1e6), ("bottom", v("bottom_current_a"), 1e6)],
                      "current [uA]")
        _plot_or_note(ax[2], t, [("stroke", v("stroke_m"), 1e3)], "stroke [mm]")
        _plot_or_note(ax[3], t, [("strain energy", v("strain_energy_j"), 1e3)], "strain energy [mJ]")
        knee = v("knee_angle_rad") if dev.has_leg else None
        _plot_or_note(ax[4], t, [("knee", knee, 180.0 / np.pi)], "knee angle [deg]")
        ax[4].set_xlabel("time [s]")
        ax[4].tick_params(labelbottom=True)
        ax[0].set_title(dev.namespace or "/ (no namespace)")
        # energy per cycle: its own x axis (cycle start time)
        ax[5].remove()
        ea = fig.add_subplot(rows, len(devices), (rows - 1) * len(devices) + col + 1)
        e = energy_per_cycle(dev)
        x = np.arange(len(e["t_start_s"]))
        w = 0.38
        ea.bar(x - w / 2, e["e_in_j"] * 1e3, w, label="electrical input")
        ea.bar(x + w / 2, e["es_swing_j"] * 1e3, w, label="strain-energy swing")
        ea.set_xticks(x, [f"{s:.1f}" for s in e["t_start_s"]], fontsize=7)
        ea.set_xlabel("cycle start [s]")
        ea.set_ylabel("energy per cycle [mJ]")
        ea.legend(fontsize=7)
        ea.grid(alpha=0.3, axis="y")
    fig.suptitle(title or f"{Path(bag_path).name}")
    fig.tight_layout()
    png = Path(png_path)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png
