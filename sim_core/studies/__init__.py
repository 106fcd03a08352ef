"""The paper's figures as data: each study a compute step returning a :class:`StudyResult` and a
draw step returning its figures, one module per figure family:

    cone               fig5 (one cone's force-displacement), fig6 (work against rod height)
    characterisation   fig7 (stroke vs voltage, frequency), fig8 (time series), fig9 (leakage),
                       fig10 (payload)
    energetics         figs12_15 (power, stroke, efficiency over f x c), fig16 (strain energy),
                       fig18 (reduced duty)
    leg                figs20_21 (squat, energy recovery)

Every study runs the shared core (``sim_core.model`` through ``sim_core.runs``); batch grids go
through ``sim_core.scenarios`` (the compute path ``dcdea sweep`` uses too) with parameters named
by their schema paths (``load.damping_n_s_per_m``, ``geometry.rod_height_m``). ``STUDIES[name]``
is a :class:`Study`: ``study.compute(quick=..., progress=...)`` gives the data, ``study.draw(result)``
the figures, and calling ``study(out_dir, quick, progress)`` does both and writes into ``out_dir``
(default ``out/studies/``):

    <name>.json                 summary + settings + wall time
    <name>_<table>.csv          one CSV per table (labelled columns, SI units)
    <name>.png (or several)     the figure(s), matplotlib Agg

``quick=True`` runs coarser grids and fewer cycles (tests, smoke runs); the summary says which.

Periodic steady state. Sweeps start from the scene's rest state and run
``n_cycles = max(MIN_CYCLES, ceil(SETTLE_S * f))`` cycles, reporting the last one. With the
antagonistic symmetric drives the Maxwell branch (time constant ~ eta1/mu3 = 1 s) settles within
a few seconds: at 1 Hz, 5 and 40 cycles differ by < 0.2 % in W_out (measured, see
``settle_check`` in the figs12_15 summary). SETTLE_S = 10 s, MIN_CYCLES = 3.

Step size. The fixed-step ``ros2`` method (L-stable, 2nd order) at dt <= DT_FULL_S = 0.25 ms
(quick: 1 ms). The compiled batch integrates E_in with a trapezoid that straddles each
switching edge, which over-counts E_in by about dt * Phi^2 / R_s per cycle (0.26 mJ of 17 mJ at
dt = 1 ms); at 0.25 ms that is 0.4 %. W_out converges at 2nd order.

Sine drive: ``half_wave`` (the core's headline convention, docs/MODEL.md); ``offset`` is shown
alongside in Figs 7-8 for comparison.
"""
from __future__ import annotations

import json
from pathlib import Path

from .characterisation import fig7, fig8, fig9, fig10
from .common import (AMPLITUDE_V, DEFAULT_OUT, DT_FULL_S, DT_QUICK_S, MIN_CYCLES, SETTLE_S, SOLVER, Study,
                     StudyResult, batch_grid, col, cycles_for, jsonable, progress_bar, steps_for, write)
from .cone import fig5, fig6
from .energetics import fig16, fig18, figs12_15
from .leg import figs20_21

__all__ = [
    "jsonable", "write", "progress_bar",
    "Study", "StudyResult", "STUDIES", "DEFAULT_OUT", "resolve", "run_study", "run_all",
    "fig5", "fig6", "fig7", "fig8", "fig9", "fig10", "figs12_15", "fig16", "fig18", "figs20_21",
    "batch_grid", "cycles_for", "steps_for", "col",
    "SETTLE_S", "MIN_CYCLES", "DT_FULL_S", "DT_QUICK_S", "AMPLITUDE_V", "SOLVER",
]

STUDIES: dict[str, Study] = {s.name: s for s in (fig5, fig6, fig7, fig8, fig9, fig10, figs12_15, fig16, fig18,
                                                 figs20_21)}
_ALIASES = {"fig12": "figs12_15", "fig13": "figs12_15", "fig14": "figs12_15", "fig15": "figs12_15",
            "fig20": "figs20_21", "fig21": "figs20_21", "figs12-15": "figs12_15", "figs20-21": "figs20_21"}


def resolve(name: str) -> str:
    """Canonical study name (accepts fig12 ... fig15, fig20, fig21 and dashed forms)."""
    key = _ALIASES.get(name, name)
    if key not in STUDIES:
        raise KeyError(f"study {name!r}: not one of {sorted(STUDIES)} (or 'all')")
    return key


def run_study(name: str, out_dir: Path | None = DEFAULT_OUT, quick: bool = False,
              progress: bool = True) -> StudyResult:
    return STUDIES[resolve(name)](out_dir=out_dir, quick=quick, progress=progress)


def run_all(out_dir: Path | None = DEFAULT_OUT, quick: bool = False, progress: bool = True,
            names: list[str] | None = None) -> dict[str, StudyResult]:
    """Every study (or ``names``) in order, with a progress bar; writes ``costs.json``."""
    names = [resolve(n) for n in (names or list(STUDIES))]
    results = {}
    for name in progress_bar(names, "studies", progress):
        results[name] = run_study(name, out_dir, quick, progress)
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / "costs.json").write_text(json.dumps(
            {"quick": quick, "wall_s": {n: round(r.wall_s, 2) for n, r in results.items()},
             "total_wall_s": round(sum(r.wall_s for r in results.values()), 2)}, indent=2) + "\n")
    return results
