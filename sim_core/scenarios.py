"""Scenarios: a scene varied by named parameter paths, run in one compiled batch.

One override vocabulary for the studies, ``dcdea sweep`` and ``dcdea fit``, the one ``--set`` and
``load_scene`` take: a scenario is a mapping ``{"section.field": value}`` over the model schema
(``sim_core.params``: e.g. ``load.damping_n_s_per_m``) and the drive (``drive.frequency_hz``,
``drive.amplitude_v``, ``drive.duty_ratio_top`` ... ``waveforms.DRIVE_SCHEMA``). ``variant`` turns a scene and
such a mapping into the scene it names (parameters re-validated, packed arrays and the rest state
rebuilt), ``last_cycle_energetics`` runs many of them through ``runs.run_batch`` and returns the
last-cycle energetics of eqs 17-22 (``kernels.BATCH_NAMES`` columns), one row per scenario.

Periodic steady state: ``n_cycles = max(min_cycles, ceil(settle_s * f))`` cycles from the rest
state, the last one reported; steps per cycle ``max(200, ceil(1 / (f dt)))``.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Iterable, Mapping

import numpy as np

from . import runs
from .kernels import BATCH_NAMES
from .params import ConfigError
from .scene import Scene, build_scene, split_overrides
from .waveforms import Waveform, apply_drive_overrides, drive_fields

__all__ = ["BATCH_NAMES", "variant", "cycles_for", "steps_per_cycle", "last_cycle_energetics"]


def _with_drive(drive: Waveform, drive_part: dict) -> Waveform:
    return apply_drive_overrides(drive, drive_part) if drive_part else drive


def variant(scene: Scene, overrides: Mapping | None, drive: Waveform | None = None) -> Scene:
    """The scene with named-path overrides applied: model paths re-validated through the schema
    (P/F/x0 rebuilt by ``scene.build_scene``), drive paths (``drive.<field>``, ``drive.preset``)
    applied to ``drive`` or the scene's drive by ``waveforms.apply_drive_overrides``. No overrides
    and no drive: ``scene`` itself."""
    model_part, drive_part = split_overrides(dict(overrides or {}))
    model_part = {k: float(v) if isinstance(v, np.floating) else v for k, v in model_part.items()}
    base_drive = scene.drive if drive is None else drive
    if model_part:
        data = {"name": scene.name, "description": scene.description, "parameters": scene.params.to_dict(),
                "drive": drive_fields(scene.drive), "duration_s": scene.duration_s, "dropped": scene.dropped}
        scene = build_scene(data, model_part, name=scene.name)
    new_drive = _with_drive(base_drive, drive_part)
    if new_drive is not scene.drive:
        scene = dataclasses.replace(scene, drive=new_drive)
    return scene


def cycles_for(frequency_hz: float, settle_s: float, min_cycles: int) -> int:
    """Cycles to run before the reported (last) one reaches the periodic steady state."""
    return max(min_cycles, int(math.ceil(settle_s * frequency_hz)))


def steps_per_cycle(frequency_hz: float, dt_s: float) -> int:
    return max(200, int(math.ceil(1.0 / (frequency_hz * dt_s))))


def last_cycle_energetics(scene: Scene, scenarios: Iterable[tuple[Mapping, Waveform | None]], solver: str,
                          dt_s: float, settle_s: float, min_cycles: int,
                          x0_rows: np.ndarray | None = None) -> np.ndarray:
    """Last-cycle energetics (``BATCH_NAMES`` columns), one row per ``(overrides, drive)`` scenario.

    ``overrides`` are named paths (model and drive); ``drive`` is the scenario's waveform before
    its drive paths apply (None: the scene's). Each row starts from its own variant's rest state
    unless ``x0_rows`` is given. Rows are grouped by frequency (the batch kernel takes one cycle
    and step count per call); the result keeps the row order. All rows must share the scene's
    fidelity (one state layout per batch)."""
    models: dict = {}  # one scene per distinct set of model overrides (the drive paths are cheap)
    P_rows, X0, waves = [], [], []
    for overrides, drive in scenarios:
        model_part, drive_part = split_overrides(overrides)
        key = tuple(sorted(model_part.items()))
        if key not in models:
            v = variant(scene, model_part)
            if v.state_labels != scene.state_labels or not np.array_equal(v.F, scene.F):
                raise ConfigError(f"{sorted(model_part)}: a batch varies parameters only, not the fidelity "
                                  f"(states {v.state_labels} vs {scene.state_labels})")
            models[key] = v
        v = models[key]
        P_rows.append(v.P)
        X0.append(v.x0)
        waves.append(_with_drive(scene.drive if drive is None else drive, drive_part))
    n = len(waves)
    out = np.full((n, len(BATCH_NAMES)), np.nan)
    if n == 0:
        return out
    P_all = np.stack(P_rows)
    X_all = np.stack(X0) if x0_rows is None else np.asarray(x0_rows, dtype=float)
    freqs = np.array([w.frequency_hz for w in waves])
    for f in sorted(set(freqs.tolist())):
        idx = np.flatnonzero(freqs == f)
        out[idx] = runs.run_batch(scene, P_all[idx], [waves[j] for j in idx], solver,
                                  cycles_for(f, settle_s, min_cycles), steps_per_cycle(f, dt_s),
                                  x0_rows=np.ascontiguousarray(X_all[idx]))
    return out
