"""What every study shares: the result type, the settings, the batch compute path, the writers.

A study is a :class:`Study`: a ``compute`` step that returns a :class:`StudyResult` (summary
numbers and the tables behind the plots, no files) and a ``draw`` step that turns that result
into matplotlib figures. Calling the study runs both and writes the files (``write``).
"""
from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .. import runs, scenarios
from ..kernels import BATCH_NAMES
from ..scene import Scene
from ..waveforms import Waveform, sine_pair

__all__ = ["StudyResult", "Study", "jsonable", "write", "DEFAULT_OUT", "SETTLE_S", "MIN_CYCLES", "DT_FULL_S",
           "DT_QUICK_S", "AMPLITUDE_V", "SOLVER", "cycles_for", "dt_for", "steps_for", "simulate", "batch_grid", "col",
           "sine", "parabolic_peak", "progress_bar", "pyplot", "stroke_and_panel"]

DEFAULT_OUT = Path("out/studies")
SETTLE_S = 10.0
MIN_CYCLES = 3
DT_FULL_S = 0.25e-3
DT_QUICK_S = 1.0e-3
AMPLITUDE_V = 3000.0
SOLVER = "ros2"


@dataclass
class StudyResult:
    """What a study found: summary numbers (JSON), the tables behind the plots, files written."""

    name: str
    summary: dict
    tables: dict = field(default_factory=dict, repr=False)  # name -> {column: 1-D array}
    files: list = field(default_factory=list)
    wall_s: float = 0.0
    quick: bool = False

    def to_json(self) -> dict:
        return {"study": self.name, "quick": self.quick, "wall_s": round(self.wall_s, 3),
                "summary": jsonable(self.summary), "files": [str(f) for f in self.files]}


@dataclass(frozen=True)
class Study:
    """A named study: ``compute(quick, progress, **options) -> StudyResult`` and
    ``draw(result) -> {png stem: Figure}``. Calling it computes, then (with ``out_dir``) draws
    and writes CSV + PNG + JSON; ``wall_s`` covers all of it."""

    name: str
    compute: Callable[..., StudyResult]
    draw: Callable[[StudyResult], dict]

    def __call__(self, out_dir: Path | None = DEFAULT_OUT, quick: bool = False, progress: bool = True,
                 **options) -> StudyResult:
        t0 = time.perf_counter()
        res = self.compute(quick=quick, progress=progress, **options)
        if out_dir is None:
            res.wall_s = time.perf_counter() - t0
            return res
        write(res, self.draw(res), Path(out_dir), t0)
        return res


def jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [jsonable(v) for v in obj.tolist()]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


# ------------------------------------------------------------------------------------ writing

def _write_tables(out_dir: Path, name: str, tables: dict) -> list[Path]:
    files = []
    for tname, cols in tables.items():
        path = out_dir / f"{name}_{tname}.csv"
        keys = list(cols)
        n = max(len(np.atleast_1d(cols[k])) for k in keys)
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(keys)
            arrays = [np.atleast_1d(cols[k]) for k in keys]
            for j in range(n):
                w.writerow([(f"{a[j]:.9g}" if isinstance(a[j], (float, np.floating)) else a[j]) if j < len(a) else ""
                            for a in arrays])
        files.append(path)
    return files


def write(res: StudyResult, figs: dict, out_dir: Path, t_start: float) -> StudyResult:
    """Write the result's CSV tables, the PNG figures and ``<name>.json`` (summary + wall time
    since ``t_start``) into ``out_dir``; the files are appended to ``res.files``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    res.files += _write_tables(out_dir, res.name, res.tables)
    plt = pyplot()
    for fname, fig in figs.items():
        path = out_dir / f"{fname}.png"
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        res.files.append(path)
    res.wall_s = time.perf_counter() - t_start
    path = out_dir / f"{res.name}.json"
    res.files.append(path)
    path.write_text(json.dumps(res.to_json(), indent=2) + "\n")
    return res


def progress_bar(iterable, desc: str, enabled: bool, total: int | None = None):
    if not enabled:
        return iterable
    try:
        from tqdm.auto import tqdm
    except ImportError:  # tqdm is a soft dependency of the studies, never of the model
        return iterable
    return tqdm(iterable, desc=desc, total=total, leave=False, dynamic_ncols=True)


# ------------------------------------------------------------------------------------ compute

def cycles_for(frequency_hz: float, quick: bool = False) -> int:
    """Cycles to run before the reported (last) one reaches the periodic steady state."""
    return scenarios.cycles_for(frequency_hz, SETTLE_S / (2.0 if quick else 1.0), MIN_CYCLES)


def dt_for(quick: bool) -> float:
    return DT_QUICK_S if quick else DT_FULL_S


def steps_for(frequency_hz: float, quick: bool = False) -> int:
    """Fixed steps per drive cycle of the batch studies."""
    return scenarios.steps_per_cycle(frequency_hz, dt_for(quick))


# The studies' two ways into the core: every time series through ``simulate``, every grid through
# ``batch_grid`` (so a change of method, e.g. to an adaptive solver, is made here once).

def simulate(scene: Scene, duration_s: float, drive: Waveform, quick: bool, dt_s: float | None = None,
             record_every: int = 1) -> runs.Run:
    """``runs.simulate`` with the studies' method and step (``dt_for(quick)`` unless ``dt_s``)."""
    return runs.simulate(scene, SOLVER, dt_for(quick) if dt_s is None else dt_s, duration_s, drive=drive,
                         record_every=record_every)


def batch_grid(scene: Scene, rows: list[tuple[dict, Waveform]], quick: bool = False,
               x0_rows: np.ndarray | None = None, settle_s: float | None = None,
               min_cycles: int = MIN_CYCLES) -> np.ndarray:
    """Last-cycle energetics (``kernels.BATCH_NAMES`` columns) for each (overrides, waveform) row,
    overrides by named path (``{"load.damping_n_s_per_m": 10.0}``): ``scenarios.last_cycle_energetics``
    with the studies' settings (``settle_s``/``min_cycles`` override the steady-state rule)."""
    settle = SETTLE_S / (2.0 if quick else 1.0) if settle_s is None else settle_s
    return scenarios.last_cycle_energetics(scene, rows, SOLVER, dt_for(quick), settle, min_cycles, x0_rows)


def col(name: str) -> int:
    return BATCH_NAMES.index(name)


def sine(frequency_hz, mode="half_wave", amplitude_v=AMPLITUDE_V) -> Waveform:
    return sine_pair(amplitude_v, frequency_hz, mode)


def parabolic_peak(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Peak of y(x) refined by a parabola through the best sample and its neighbours (x is
    typically log10 of a swept variable). At an end of the range, the end sample."""
    j = int(np.nanargmax(y))
    if j == 0 or j == len(y) - 1:
        return float(x[j]), float(y[j])
    x0, x1, x2 = x[j - 1:j + 2]
    y0, y1, y2 = y[j - 1:j + 2]
    den = (x0 - x1) * (x0 - x2) * (x1 - x2)
    A = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / den
    B = (x2 * x2 * (y0 - y1) + x1 * x1 * (y2 - y0) + x0 * x0 * (y1 - y2)) / den
    if A >= 0:
        return float(x1), float(y1)
    xv = -B / (2 * A)
    C = y1 - A * x1 * x1 - B * x1
    return float(xv), float(A * xv * xv + B * xv + C)


# ------------------------------------------------------------------------------------ drawing

def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def stroke_and_panel(tables: dict, names: tuple, title: str, lower: str, lower_scale: float, lower_label: str,
                     xlabel: str, sharex):
    """2 x 2 figure: stroke [mm] above ``lower`` (scaled) below, one column per table in ``names``."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex=sharex)
    for column, name in enumerate(names):
        tb = tables[name]
        axes[0, column].plot(tb["t_s"], tb["stroke_m"] * 1e3)
        axes[0, column].set_ylabel("stroke [mm]")
        axes[0, column].set_title(title.format(name))
        axes[1, column].plot(tb["t_s"], tb[lower] * lower_scale)
        axes[1, column].set_ylabel(lower_label)
        axes[1, column].set_xlabel(xlabel)
        for a in axes[:, column]:
            a.grid(alpha=0.3)
    return fig
