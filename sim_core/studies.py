"""The paper's figures as data: one function per study, each writing PNG + CSV + JSON.

Every study runs the shared core (``sim_core.model`` through ``sim_core.runs``); nothing here
re-states the physics. A study returns a :class:`StudyResult` -- a JSON-able ``summary`` of the
numbers the paper states (units in the key names), the ``tables`` behind each plot (written as
CSV), the files written and the wall time -- and writes into ``out_dir`` (default
``out/studies/``):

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

Studies: fig5, fig6, fig7, fig8, fig9, fig10, figs12_15, fig16, fig18, figs20_21.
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
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq, minimize_scalar

from . import model, runs
from .energetics import cycle_energetics
from .scene import Scene, load_scene
from .waveforms import Waveform, constant_pair, reduced_duty_pair, sine_pair, square_pair

__all__ = [
    "jsonable",
    "StudyResult", "STUDIES", "DEFAULT_OUT", "run_study", "run_all",
    "fig5", "fig6", "fig7", "fig8", "fig9", "fig10", "figs12_15", "fig16", "fig18", "figs20_21",
    "batch_grid", "cycles_for",
]

DEFAULT_OUT = Path("out/studies")
SETTLE_S = 10.0
MIN_CYCLES = 3
DT_FULL_S = 0.25e-3
DT_QUICK_S = 1.0e-3
AMPLITUDE_V = 3000.0
SOLVER = "ros2"


# ----------------------------------------------------------------------------------- plumbing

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


def _progress(iterable, desc: str, enabled: bool, total: int | None = None):
    if not enabled:
        return iterable
    try:
        from tqdm.auto import tqdm
    except ImportError:  # tqdm is a soft dependency of the studies, never of the model
        return iterable
    return tqdm(iterable, desc=desc, total=total, leave=False, dynamic_ncols=True)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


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


def _stroke_and_panel(tables: dict, names: tuple, title: str, lower: str, lower_scale: float, lower_label: str,
                      xlabel: str, sharex):
    """2 x 2 figure: stroke [mm] above ``lower`` (scaled) below, one column per table in ``names``."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex=sharex)
    for col, name in enumerate(names):
        tb = tables[name]
        axes[0, col].plot(tb["t_s"], tb["stroke_m"] * 1e3)
        axes[0, col].set_ylabel("stroke [mm]")
        axes[0, col].set_title(title.format(name))
        axes[1, col].plot(tb["t_s"], tb[lower] * lower_scale)
        axes[1, col].set_ylabel(lower_label)
        axes[1, col].set_xlabel(xlabel)
        for a in axes[:, col]:
            a.grid(alpha=0.3)
    return fig


def _finish(name: str, summary: dict, tables: dict, figs: dict, out_dir: Path | None, t_start: float,
            quick: bool) -> StudyResult:
    """Write CSV tables, PNG figures and the JSON summary; return the StudyResult."""
    res = StudyResult(name, summary, tables, [], 0.0, quick)
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        res.files += _write_tables(out_dir, name, tables)
        plt = _pyplot()
        for fname, fig in figs.items():
            path = out_dir / f"{fname}.png"
            fig.savefig(path, dpi=110, bbox_inches="tight")
            plt.close(fig)
            res.files.append(path)
    else:
        if figs:
            plt = _pyplot()
            for fig in figs.values():
                plt.close(fig)
    res.wall_s = time.perf_counter() - t_start
    if out_dir is not None:
        path = Path(out_dir) / f"{name}.json"
        res.files.append(path)
        path.write_text(json.dumps(res.to_json(), indent=2) + "\n")
    return res


def cycles_for(frequency_hz: float, quick: bool = False) -> int:
    """Cycles to run before the reported (last) one reaches the periodic steady state."""
    settle = SETTLE_S / (2.0 if quick else 1.0)
    return max(MIN_CYCLES, int(math.ceil(settle * frequency_hz)))


def _steps_per_cycle(frequency_hz: float, quick: bool) -> int:
    dt = DT_QUICK_S if quick else DT_FULL_S
    return max(200, int(math.ceil(1.0 / (frequency_hz * dt))))


def batch_grid(scene: Scene, rows: list[tuple[dict, Waveform]], quick: bool = False,
               x0_rows: np.ndarray | None = None) -> np.ndarray:
    """Last-cycle energetics (runs.run_batch columns) for each (P-overrides, waveform) row.

    P-overrides map ``model.P_*`` indices to values. Rows are grouped by frequency (the batch
    kernel takes one cycle count and step count per call); the result keeps the row order."""
    from .kernels import BATCH_NAMES

    out = np.full((len(rows), len(BATCH_NAMES)), np.nan)
    freqs = sorted({w.frequency_hz for _, w in rows})
    for f in freqs:
        idx = [j for j, (_, w) in enumerate(rows) if w.frequency_hz == f]
        P = np.tile(scene.P, (len(idx), 1))
        for r, j in enumerate(idx):
            for k, v in rows[j][0].items():
                P[r, k] = v
        x0 = None if x0_rows is None else np.ascontiguousarray(x0_rows[idx])
        out[idx] = runs.run_batch(scene, P, [rows[j][1] for j in idx], SOLVER, cycles_for(f, quick),
                                  _steps_per_cycle(f, quick), x0_rows=x0)
    return out


def _col(name: str) -> int:
    from .kernels import BATCH_NAMES

    return BATCH_NAMES.index(name)


def _sine(frequency_hz, mode="half_wave", amplitude_v=AMPLITUDE_V) -> Waveform:
    return sine_pair(amplitude_v, frequency_hz, mode)


def _parabolic_peak(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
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


# ------------------------------------------------------------------------------- Fig 5: one cone

def _single_cone_P(scene: Scene) -> np.ndarray:
    """Packed parameters for ONE cone loaded from flat: L/2 = 0, so the cone height z = d."""
    P = scene.P.copy()
    P[model.P_L] = 0.0
    return P


def fig5(out_dir: Path | None = DEFAULT_OUT, quick: bool = False, progress: bool = True) -> StudyResult:
    """Single cone force-displacement (Fig 5): one membrane pushed out of plane by 20 mm at
    0.01 mm/s, then released at the same speed, with no voltage.

    One cone from flat: the rod-height offset of the double cone does not exist, so L = 0 and
    the disk displacement d is the cone height z (eq 1 with L/2 = 0: lambda1 = lambda_p
    sqrt(d^2 + (b-a)^2)/(b-a)). The force is the top membrane's eq (7) force (downward, reported
    as a positive magnitude); the paper plots the downward displacement as negative, so the
    CSV/plot carry ``displacement_mm = -z``. Curves: elastic (Ogden only, the branch the paper fitted
    to Fig 5), and the full three-branch material along the prescribed path (Maxwell state from
    the model's own eq 10 rate, viscous term at 0.01 mm/s), eq 7 (r_eff = a) and, for
    reference, the virtual-work force (r_eff = (a+b)/2)."""
    t0 = time.perf_counter()
    scene = load_scene("bare")
    P = _single_cone_P(scene)
    F = scene.F.copy()
    speed = 1e-5  # 0.01 mm/s
    z_max = 0.020
    n = 201 if quick else 401
    z = np.linspace(0.0, z_max, n)
    u0 = np.zeros(2)
    nx = scene.n_states
    i_d, i_v = F[model.F_I_D], F[model.F_I_V]
    i_xi = F[model.F_I_XI_TOP]

    def state(d, v=0.0, xi=None):
        x = np.zeros(nx)
        x[i_d] = d
        x[i_v] = v
        w = P[model.P_B] - P[model.P_A]
        lam = P[model.P_LAM_P] * math.hypot(d, w) / w
        x[i_xi] = lam if xi is None else xi
        x[F[model.F_I_XI_BOTTOM]] = lam
        return x

    def force_top(x, Pv, Fv):
        return -model.membrane(0, x, u0, Pv, Fv, x[i_v])[0]  # membrane pulls the disk down

    F_el = F.copy()
    F_el[model.F_MATERIAL] = 0
    F_el[model.F_I_XI_TOP] = -1
    F_el[model.F_I_XI_BOTTOM] = -1
    P_vw = P.copy()
    P_vw[model.P_R_EFF] = 0.5 * (P[model.P_A] + P[model.P_B])
    elastic = np.array([force_top(state(d), P, F_el) for d in z])
    elastic_vw = np.array([force_top(state(d), P_vw, F_el) for d in z])

    # full material along the prescribed path: out at +speed, back at -speed
    t_out = z_max / speed
    dx = np.empty(nx)

    def xi_rate(t, y):
        d, v = (speed * t, speed) if t <= t_out else (z_max - speed * (t - t_out), -speed)
        x = state(max(d, 0.0), v, y[0])
        model.rhs(x, u0, P, F, dx)
        return [dx[i_xi]]

    t_eval = np.concatenate([z / speed, t_out + (z_max - z[::-1])[1:] / speed])
    t_eval[-1] = 2 * t_out
    sol = solve_ivp(xi_rate, (0.0, 2 * t_out), [P[model.P_LAM_P]], method="LSODA", t_eval=t_eval,
                    rtol=1e-8, atol=1e-10, max_step=5.0)
    d_path = np.where(sol.t <= t_out, speed * sol.t, z_max - speed * (sol.t - t_out))
    v_path = np.where(sol.t <= t_out, speed, -speed)
    full = np.array([force_top(state(max(d, 0.0), v, xi), P, F) for d, v, xi in zip(d_path, v_path, sol.y[0])])
    loading = sol.t <= t_out
    unloading = sol.t >= t_out  # both branches include the turning point
    hyst = float(np.trapezoid(full[loading], d_path[loading]) + np.trapezoid(full[unloading], d_path[unloading]))
    w_load = float(np.trapezoid(full[loading], d_path[loading]))
    slope = np.polyfit(z, elastic, 1)
    lin_resid = float(np.max(np.abs(np.polyval(slope, z) - elastic)) / np.max(elastic))
    summary = {
        "convention": "one cone from flat: L = 0, d = cone height z; displacement_mm = -z (paper's sign)",
        "max_displacement_mm": -z_max * 1e3,
        "force_at_20mm_elastic_eq7_n": float(elastic[-1]),
        "force_at_20mm_elastic_virtual_work_n": float(elastic_vw[-1]),
        "force_at_20mm_full_loading_n": float(full[loading][-1]),
        "secant_stiffness_n_per_m": float(elastic[-1] / z_max),
        "linearity_max_residual_fraction": lin_resid,
        "hysteresis_loop_work_j": hyst,
        "loading_work_j": w_load,
        "speed_mm_per_s": speed * 1e3,
    }
    tables = {
        "elastic": {"displacement_mm": -z * 1e3, "force_eq7_n": elastic, "force_virtual_work_n": elastic_vw},
        "full_path": {"t_s": sol.t, "displacement_mm": -d_path * 1e3, "force_n": full, "xi_top": sol.y[0]},
    }
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(-z * 1e3, elastic, label="elastic, eq 7 (r = a)")
    ax.plot(-z * 1e3, elastic_vw, "--", label="elastic, virtual work (r = (a+b)/2)")
    ax.plot(-d_path * 1e3, full, ":", label="three-branch, 0.01 mm/s out and back")
    ax.set_xlabel("displacement [mm]")
    ax.set_ylabel("force [N]")
    ax.set_title("Fig 5: single cone force-displacement")
    ax.legend()
    ax.grid(alpha=0.3)
    return _finish("fig5", summary, tables, {"fig5": fig}, out_dir, t0, quick)


# ------------------------------------------------------------------------ Fig 6: rod height sweep

def _qs_scene() -> Scene:
    return load_scene("quasi_static")


def _force_at_field(scene: Scene, P: np.ndarray, d: float, field_v_per_m: float) -> float:
    """Net upward quasi-static force on the rod with the TOP membrane at a fixed field [V/m]
    (its voltage follows its thickness, Phi = E H(d)) and the bottom one passive."""
    x = np.zeros(scene.n_states)
    x[scene.F[model.F_I_D]] = d
    u = np.zeros(2)
    H_top = model.membrane(0, x, u, P, scene.F, 0.0)[5]
    u[0] = field_v_per_m * H_top
    return model.static_force(x, u, P, scene.F, 0.0)


def _work_for_rod_height(scene: Scene, L: float, field_v_per_m: float, n_curve: int = 0):
    """W_max = int_0^d_max F_out dd (section 3.3) for rod height L; optionally the curve."""
    P = scene.P.copy()
    P[model.P_L] = L
    f = lambda d: _force_at_field(scene, P, d, field_v_per_m)  # noqa: E731
    hi = 0.95 * 0.5 * L
    if f(hi) > 0:  # never balances inside the cone's range: report the range end (flagged)
        d_max, inside = hi, False
    else:
        d_max, inside = brentq(f, 0.0, hi, xtol=1e-12), True
    W = quad(f, 0.0, d_max, epsabs=1e-12, limit=200)[0]
    curve = None
    if n_curve:
        dd = np.linspace(0.0, d_max, n_curve)
        curve = (dd, np.array([f(d) for d in dd]))
    return W, d_max, f(0.0), inside, curve


def fig6(out_dir: Path | None = DEFAULT_OUT, quick: bool = False, progress: bool = True,
         field_v_per_m: float = 80e6) -> StudyResult:
    """W_max vs rod height L = 10-40 mm at a fixed 80 MV/m on one membrane (elastic, quasi-static,
    ideal electrical port: the ``quasi_static`` scene), and force-stroke curves for L = 20, 25, 30
    mm. F_out(d) is the net upward force on the rod at stroke d with the top membrane actuated (the
    blocked force at d = 0 down to zero at the free stroke d_max)."""
    t0 = time.perf_counter()
    scene = _qs_scene()
    Ls = np.arange(10e-3, 40e-3 + 1e-9, 2e-3 if quick else 0.5e-3)
    W = np.empty(len(Ls))
    dmax = np.empty(len(Ls))
    f0 = np.empty(len(Ls))
    inside = np.empty(len(Ls), dtype=bool)
    for j, L in enumerate(_progress(Ls, "fig6 L", progress)):
        W[j], dmax[j], f0[j], inside[j], _ = _work_for_rod_height(scene, L, field_v_per_m)
    j = int(np.argmax(W))
    lo, hi = Ls[max(j - 1, 0)], Ls[min(j + 1, len(Ls) - 1)]
    opt = minimize_scalar(lambda L: -_work_for_rod_height(scene, L, field_v_per_m)[0], bounds=(lo, hi),
                          method="bounded", options={"xatol": 1e-6})
    L_opt = float(opt.x)
    W_opt = float(-opt.fun)
    band = Ls[W >= 0.9 * W_opt]
    curves = {}
    for Lc in (20e-3, 25e-3, 30e-3):
        curves[Lc] = _work_for_rod_height(scene, Lc, field_v_per_m, n_curve=101)
    summary = {
        "field_v_per_m": field_v_per_m,
        "optimal_rod_height_mm": L_opt * 1e3,
        "w_max_at_optimum_mj": W_opt * 1e3,
        "optimal_height_to_radius_ratio": L_opt / scene.P[model.P_B],
        "rod_height_band_90pct_mm": [float(band.min() * 1e3), float(band.max() * 1e3)],
        "all_balanced_inside_range": bool(inside.all()),
        "curves": {f"L{int(round(Lc * 1e3))}mm": {"blocked_force_n": c[2], "free_stroke_mm": c[1] * 1e3,
                                                  "w_max_mj": c[0] * 1e3} for Lc, c in curves.items()},
    }
    tables = {
        "work": {"rod_height_mm": Ls * 1e3, "w_max_j": W, "free_stroke_m": dmax, "blocked_force_n": f0},
        "force_stroke": {},
    }
    for Lc, c in curves.items():
        tag = f"rod{int(round(Lc * 1e3))}mm"
        tables["force_stroke"][f"stroke_m_{tag}"] = c[4][0]
        tables["force_stroke"][f"force_n_{tag}"] = c[4][1]
    plt = _pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    a1.plot(Ls * 1e3, W * 1e3, "o-", ms=3)
    a1.axvline(L_opt * 1e3, color="k", ls=":", label=f"optimum {L_opt * 1e3:.1f} mm (paper 26)")
    a1.set_xlabel("rod height L [mm]")
    a1.set_ylabel("W_max [mJ]")
    a1.set_title(f"Fig 6a: one membrane at {field_v_per_m / 1e6:.0f} MV/m")
    a1.legend()
    for Lc, c in curves.items():
        a2.plot(c[4][0] * 1e3, c[4][1], label=f"L = {Lc * 1e3:.0f} mm")
    a2.set_xlabel("stroke d [mm]")
    a2.set_ylabel("F_out [N]")
    a2.set_title("Fig 6b: force-stroke")
    a2.legend()
    for a in (a1, a2):
        a.grid(alpha=0.3)
    return _finish("fig6", summary, tables, {"fig6": fig}, out_dir, t0, quick)


# ------------------------------------------------------------- Fig 7: stroke vs voltage, frequency

_SINE_MODES = ("half_wave", "offset")


def _waves(kind: str, amplitude_v: float, f: float) -> Waveform:
    if kind == "square":
        return square_pair(amplitude_v, f)
    return sine_pair(amplitude_v, f, kind.split(":")[1])


def fig7(out_dir: Path | None = DEFAULT_OUT, quick: bool = False, progress: bool = True) -> StudyResult:
    """Peak-to-peak stroke of the bare (vertical, unloaded) DCDEA vs voltage amplitude at
    0.25 Hz and vs frequency at 3 kV; square and sine (half-wave; offset for comparison)."""
    t0 = time.perf_counter()
    scene = load_scene("bare")
    amps = np.arange(1.0e3 if quick else 0.5e3, 4.0e3 + 1, 1.0e3 if quick else 0.5e3)
    freqs = np.logspace(-1, 1, 5 if quick else 11)
    kinds = ["square", "sine:half_wave", "sine:offset"]
    ia = _col("stroke_pp_m")
    amp_tab = {"amplitude_v": amps}
    freq_tab = {"frequency_hz": freqs}
    for kind in _progress(kinds, "fig7", progress):
        ra = batch_grid(scene, [({}, _waves(kind, A, 0.25)) for A in amps], quick)
        rf = batch_grid(scene, [({}, _waves(kind, AMPLITUDE_V, f)) for f in freqs], quick)
        tag = kind.replace("sine:", "sine_")
        amp_tab[f"stroke_pp_m_{tag}"] = ra[:, ia]
        freq_tab[f"stroke_pp_m_{tag}"] = rf[:, ia]
    j3 = int(np.argmin(np.abs(amps - 3000.0)))
    summary = {
        "stroke_pp_3kv_0p25hz_mm": {k.replace("stroke_pp_m_", ""): float(v[j3] * 1e3) for k, v in amp_tab.items()
                                    if k.startswith("stroke")},
        "square_exceeds_sine_everywhere": bool(np.all(amp_tab["stroke_pp_m_square"][1:] >
                                                      amp_tab["stroke_pp_m_sine_half_wave"][1:]) and
                                               np.all(freq_tab["stroke_pp_m_square"] >
                                                      freq_tab["stroke_pp_m_sine_half_wave"])),
        "stroke_ratio_10hz_to_0p1hz_square": float(freq_tab["stroke_pp_m_square"][-1] /
                                                   freq_tab["stroke_pp_m_square"][0]),
        "stroke_decreases_with_frequency": bool(np.all(np.diff(freq_tab["stroke_pp_m_square"]) < 0)),
    }
    plt = _pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for k in amp_tab:
        if k.startswith("stroke"):
            lab = k.replace("stroke_pp_m_", "")
            a1.plot(amps / 1e3, amp_tab[k] * 1e3, "o-", ms=3, label=lab)
            a2.semilogx(freqs, freq_tab[k] * 1e3, "o-", ms=3, label=lab)
    a1.set_xlabel("amplitude [kV]")
    a1.set_title("Fig 7a-b: f = 0.25 Hz")
    a2.set_xlabel("frequency [Hz]")
    a2.set_title("Fig 7c-d: 3 kV")
    for a in (a1, a2):
        a.set_ylabel("peak-to-peak stroke [mm]")
        a.grid(alpha=0.3)
        a.legend()
    return _finish("fig7", summary, {"vs_amplitude": amp_tab, "vs_frequency": freq_tab}, {"fig7": fig}, out_dir,
                   t0, quick)


# -------------------------------------------------------------------- Fig 8: time series, current

def fig8(out_dir: Path | None = DEFAULT_OUT, quick: bool = False, progress: bool = True) -> StudyResult:
    """Displacement and top-membrane current of the bare DCDEA at 3 kV, 0.25 Hz (the scene's
    drive), square and sine; the last two periods after 2 settling periods are shown."""
    t0 = time.perf_counter()
    scene = load_scene("bare")
    f = 0.25
    dt = DT_QUICK_S if quick else DT_FULL_S
    n_per = 2 if quick else 4
    waves = {"square": square_pair(AMPLITUDE_V, f), "sine_half_wave": _sine(f), "sine_offset": _sine(f, "offset")}
    tables = {}
    peak = {}
    for name, w in _progress(list(waves.items()), "fig8", progress):
        r = runs.simulate(scene, SOLVER, dt, n_per / f, drive=w, record_every=max(1, int(round(1e-3 / dt))))
        m = r.t_s >= r.t_s[-1] - 2.0 / f - 1e-9
        last = r.last_cycle(1.0 / f)
        peak[name] = float(np.max(np.abs(r["current_top_a"][last])))
        tables[name] = {"t_s": r.t_s[m] - r.t_s[m][0], "supply_top_v": np.array([w.value(t)[0] for t in r.t_s[m]]),
                        "supply_bottom_v": np.array([w.value(t)[1] for t in r.t_s[m]]),
                        "stroke_m": r["stroke_m"][m], "current_top_a": r["current_top_a"][m],
                        "current_bottom_a": r["current_bottom_a"][m]}
    summary = {
        "peak_current_a": peak,
        "peak_current_ratio_square_to_sine": peak["square"] / peak["sine_half_wave"],
        "peak_current_ratio_square_to_sine_offset": peak["square"] / peak["sine_offset"],
        "stroke_pp_mm": {k: float(np.ptp(v["stroke_m"]) * 1e3) for k, v in tables.items()},
        "overshoot_square_mm": float(_overshoot(tables["square"]) * 1e3),
        "dt_s": dt,
    }
    fig = _stroke_and_panel(tables, ("square", "sine_half_wave"), "Fig 8: {}", "current_top_a", 1e6,
                            "top current [uA]", "t [s]", sharex="col")
    return _finish("fig8", summary, tables, {"fig8": fig}, out_dir, t0, quick)


def _overshoot(tb: dict) -> float:
    """How far the square-wave stroke exceeds its end-of-half-period value (0: overdamped)."""
    d = tb["stroke_m"]
    top = tb["supply_top_v"] > 0
    best = 0.0
    # each contiguous top-on segment: max minus the value at its end
    edges = np.flatnonzero(np.diff(top.astype(int)))
    starts = [0] + list(edges + 1)
    ends = list(edges + 1) + [len(d)]
    for s, e in zip(starts, ends):
        if e - s > 2 and top[s]:
            best = max(best, float(d[s:e].max() - d[e - 1]))
    return best


# ----------------------------------------------------------------------------- Fig 9: leakage

def fig9(out_dir: Path | None = DEFAULT_OUT, quick: bool = False, progress: bool = True) -> StudyResult:
    """Charging current of the top membrane after a 3 kV step (the first on-half of the 0.25 Hz
    square: 2 s): the RC transient decays to the field-dependent leakage floor of eqs (15)-(16).
    The electrical time constant is fitted to the transient (log-linear, leakage subtracted)."""
    t0 = time.perf_counter()
    scene = load_scene("bare")
    dt = 2e-5 if not quick else 1e-4
    hold = 2.0
    r = runs.simulate(scene, SOLVER, dt, hold, drive=constant_pair(AMPLITUDE_V, 0.0),
                      record_every=max(1, int(round(1e-4 / dt))))
    t = r.t_s
    i = r["current_top_a"]
    i_leak = r["leakage_top_a"]
    floor = float(i[-1])
    rs_c = float(scene.P[model.P_RS] * scene.P[model.P_C0])
    win = (t > 0.2 * rs_c) & (t < 5.0 * rs_c) & (i - floor > 0)
    slope = np.polyfit(t[win], np.log(i[win] - floor), 1)[0]
    tau = -1.0 / slope
    summary = {
        "step_v": AMPLITUDE_V,
        "steady_current_after_charge_a": floor,
        "leakage_current_model_a": float(i_leak[-1]),
        "leakage_power_w": float(floor * AMPLITUDE_V),
        "field_after_charge_v_per_m": float(r["field_top_v_per_m"][-1]),
        "tau_fit_ms": tau * 1e3,
        "rs_times_c_ms": rs_c * 1e3,
        "rs_times_c_printed_0p9pf_ms": float(scene.P[model.P_RS] * 0.9e-12 * 1e3),
        "current_positive_after_charge": bool(floor > 0),
    }
    keep = np.unique(np.concatenate([np.flatnonzero(t < 0.3), np.arange(0, len(t), 50)]))
    tables = {"charging": {"t_s": t[keep], "current_top_a": i[keep], "leakage_top_a": i_leak[keep],
                           "voltage_top_v": r["voltage_top_v"][keep]}}
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.semilogy(t[keep], np.abs(i[keep]), label="supply current")
    ax.semilogy(t[keep], i_leak[keep], "--", label="leakage (eqs 15-16)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("current [A]")
    ax.set_title(f"Fig 9: charging, tau = {tau * 1e3:.1f} ms")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    return _finish("fig9", summary, tables, {"fig9": fig}, out_dir, t0, quick)


# -------------------------------------------------------------------------- Fig 10: payload

def fig10(out_dir: Path | None = DEFAULT_OUT, quick: bool = False, progress: bool = True) -> StudyResult:
    """Top, balance and bottom positions of the vertical DCDEA vs payload 0-40 g (payload scene,
    3 kV 0.25 Hz square). Balance = the passive static balance (scene rest state); top/bottom =
    max/min stroke over the last period in steady state."""
    t0 = time.perf_counter()
    masses = np.arange(0.0, 0.0401, 0.01 if quick else 0.005)
    scenes = [load_scene("payload", {"load.mass_kg": float(mk)}) for mk in masses]
    base = scenes[0]
    w = base.drive
    P = np.stack([s.P for s in scenes])
    X0 = np.stack([s.x0 for s in scenes])
    rows = []
    for _ in _progress([0], "fig10", progress):
        rows = runs.run_batch(base, P, [w] * len(masses), SOLVER, cycles_for(w.frequency_hz, quick),
                              _steps_per_cycle(w.frequency_hz, quick), x0_rows=X0)
    top = rows[:, _col("d_max_m")]
    bottom = rows[:, _col("d_min_m")]
    balance = X0[:, base.F[model.F_I_D]]
    total = top - bottom
    summary = {
        "drive": "square 3 kV 0.25 Hz",
        "total_stroke_mm": {f"{mk * 1e3:.0f}g": float(s * 1e3) for mk, s in zip(masses, total)},
        "balance_mm": {f"{mk * 1e3:.0f}g": float(b * 1e3) for mk, b in zip(masses, balance)},
        "payload_total_stroke_change_percent_0_to_40g": float((total[-1] - total[0]) / total[0] * 100.0),
        "balance_drop_0_to_40g_mm": float((balance[0] - balance[-1]) * 1e3),
        "upstroke_shrinks_downstroke_grows": bool(np.all(np.diff(top - balance) < 0) and
                                                  np.all(np.diff(balance - bottom) > 0)),
    }
    tables = {"positions": {"payload_kg": masses, "top_m": top, "balance_m": balance, "bottom_m": bottom,
                            "total_stroke_m": total}}
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(masses * 1e3, top * 1e3, "r-o", ms=3, label="top")
    ax.plot(masses * 1e3, balance * 1e3, "k-o", ms=3, label="balance")
    ax.plot(masses * 1e3, bottom * 1e3, "g-o", ms=3, label="bottom")
    ax.set_xlabel("payload [g]")
    ax.set_ylabel("position d [mm]")
    ax.set_title("Fig 10: positions vs payload (3 kV, 0.25 Hz)")
    ax.legend()
    ax.grid(alpha=0.3)
    return _finish("fig10", summary, tables, {"fig10": fig}, out_dir, t0, quick)


# ------------------------------------------------------------ Figs 12-15: energetics over (f, c)

def figs12_15(out_dir: Path | None = DEFAULT_OUT, quick: bool = False, progress: bool = True) -> StudyResult:
    """Power (Fig 12), stroke (Fig 14), efficiency (Fig 15) over f = 0.1-10 Hz x c = 0.1-100
    N s/m (log-spaced), square and half-wave sine, M = 10 g (mass_dashpot scene), and power vs c
    at 1 Hz (Fig 13). Peak-power frequency per c refined by a parabola in log f; optimal c at
    1 Hz by a parabola in log c over the fine 1 Hz sweep. Efficiency = W_out / E_in without
    recovery (eq 20)."""
    t0 = time.perf_counter()
    scene = load_scene("mass_dashpot")
    freqs = np.logspace(-1, 1, 5 if quick else 13)
    cs = np.logspace(-1, 2, 4 if quick else 13)
    c_fine = np.logspace(-1, 2, 13 if quick else 31)
    waves = {"square": lambda f: square_pair(AMPLITUDE_V, f), "sine": lambda f: _sine(f)}
    iw, ie, istr = _col("w_out_j"), _col("e_in_j"), _col("stroke_pp_m")
    grids = {}
    tables = {}
    summary = {"grid": {"frequency_hz": freqs, "damping_n_s_per_m": cs}, "mass_kg": scene.params.load.mass_kg,
               "sine_mode": "half_wave"}
    items = [(wname, f) for wname in waves for f in freqs]
    for wname in waves:
        grids[wname] = {"p": np.empty((len(cs), len(freqs))), "s": np.empty((len(cs), len(freqs))),
                        "eta": np.empty((len(cs), len(freqs))), "stable": np.empty((len(cs), len(freqs))),
                        "eta_rec": np.empty((len(cs), len(freqs)))}
    for wname, f in _progress(items, "figs12-15 (f, waveform)", progress):
        j = int(np.flatnonzero(freqs == f)[0])
        R = batch_grid(scene, [({model.P_C: c}, waves[wname](f)) for c in cs], quick)
        g = grids[wname]
        g["p"][:, j] = R[:, iw] * f
        g["s"][:, j] = R[:, istr]
        g["eta"][:, j] = R[:, iw] / R[:, ie]
        g["stable"][:, j] = R[:, _col("stable")]
        g["eta_rec"][:, j] = R[:, iw] / R[:, _col("e_in_recovery_j")]
    fine = {}
    waves_1hz = {**waves, "sine_offset": lambda f: _sine(f, "offset")}
    for wname in _progress(list(waves_1hz), "fig13 (c at 1 Hz)", progress):
        R = batch_grid(scene, [({model.P_C: c}, waves_1hz[wname](1.0)) for c in c_fine], quick)
        fine[wname] = {"p": R[:, iw], "eta": R[:, iw] / R[:, ie], "s": R[:, istr],
                       "es_swing": R[:, _col("es_swing_j")], "ek_swing": R[:, _col("ek_swing_j")]}
    lf = np.log10(freqs)
    lc = np.log10(c_fine)
    for wname, g in grids.items():
        peak_f = np.array([10 ** _parabolic_peak(lf, g["p"][k])[0] for k in range(len(cs))])
        lc_opt, p_opt = _parabolic_peak(lc, fine[wname]["p"])
        ke = np.unravel_index(int(np.nanargmax(g["eta"])), g["eta"].shape)
        summary[wname] = {
            "max_power_mw": float(np.nanmax(g["p"]) * 1e3),
            "max_power_at": {"f_hz": float(freqs[np.unravel_index(int(np.nanargmax(g["p"])), g["p"].shape)[1]]),
                             "c_ns_per_m": float(cs[np.unravel_index(int(np.nanargmax(g["p"])), g["p"].shape)[0]])},
            "max_power_1hz_mw": float(p_opt * 1e3),
            "optimal_damping_1hz_ns_per_m": float(10 ** lc_opt),
            "peak_power_frequency_hz": peak_f,
            "peak_power_frequency_hz_range": [float(peak_f.min()), float(peak_f.max())],
            "max_efficiency_percent": float(np.nanmax(g["eta"]) * 100),
            "max_efficiency_at": {"f_hz": float(freqs[ke[1]]), "c_ns_per_m": float(cs[ke[0]])},
            "stroke_ratio_10hz_to_0p1hz_at_min_c": float(g["s"][0, -1] / g["s"][0, 0]),
            # eq 18 with recovery (net Phi_in i): a square supply sits at 0 V while its membrane discharges, so
            # it recovers nothing under this accounting; the sine supply takes charge back while it falls
            "max_efficiency_recovery_percent": float(np.nanmax(g["eta_rec"]) * 100),
            "all_stable": bool(np.all(g["stable"] == 1.0)),
        }
        for key, arr in (("power_w", g["p"]), ("stroke_pp_m", g["s"]), ("efficiency", g["eta"])):
            tab = {"damping_n_s_per_m": cs}
            for jf, f in enumerate(freqs):
                tab[f"f_{f:.4g}hz"] = arr[:, jf]
            tables[f"{key}_{wname}"] = tab
    tables["power_vs_c_1hz"] = {"damping_n_s_per_m": c_fine,
                                **{f"power_w_{w}": fine[w]["p"] for w in fine},
                                **{f"efficiency_{w}": fine[w]["eta"] for w in fine},
                                **{f"stroke_pp_m_{w}": fine[w]["s"] for w in fine}}
    summary["power_ratio_square_to_sine_1hz"] = summary["square"]["max_power_1hz_mw"] / summary["sine"][
        "max_power_1hz_mw"]
    lc_off, p_off = _parabolic_peak(lc, fine["sine_offset"]["p"])
    summary["sine_offset_1hz"] = {"max_power_1hz_mw": p_off * 1e3, "optimal_damping_1hz_ns_per_m": 10 ** lc_off}
    summary["power_ratio_square_to_sine_offset_1hz"] = summary["square"]["max_power_1hz_mw"] / (p_off * 1e3)
    summary["fine_1hz_c_grid_n_s_per_m"] = c_fine
    both = summary["square"]["peak_power_frequency_hz_range"] + summary["sine"]["peak_power_frequency_hz_range"]
    summary["peak_power_frequency_hz_range"] = [min(both), max(both)]
    best = max(("square", "sine"), key=lambda w: summary[w]["max_efficiency_percent"])
    summary["max_efficiency_percent"] = summary[best]["max_efficiency_percent"]
    summary["max_efficiency_at"] = {**summary[best]["max_efficiency_at"], "waveform": best}
    summary["square_power_exceeds_sine_everywhere"] = bool(np.all(grids["square"]["p"] > grids["sine"]["p"]))
    # the settle check: W_out at 1 Hz, c = 10 from MIN_CYCLES+2 vs 4x the cycles
    chk = [runs.run_batch(scene, scene.P[None, :].copy(), [square_pair(AMPLITUDE_V, 1.0)], SOLVER, n,
                          _steps_per_cycle(1.0, quick))[0, iw] for n in (cycles_for(1.0, quick),
                                                                          4 * cycles_for(1.0, quick))]
    summary["settle_check"] = {"cycles": [cycles_for(1.0, quick), 4 * cycles_for(1.0, quick)],
                               "w_out_rel_change": float(abs(chk[1] - chk[0]) / chk[1])}
    figs = _energetics_figures(freqs, cs, grids, c_fine, fine, summary)
    return _finish("figs12_15", summary, tables, figs, out_dir, t0, quick)


def _energetics_figures(freqs, cs, grids, c_fine, fine, summary) -> dict:
    plt = _pyplot()
    figs = {}
    for key, label, fname, scale in (("p", "P_out [mW]", "fig12", 1e3), ("s", "stroke p-p [mm]", "fig14", 1e3),
                                     ("eta", "efficiency [%]", "fig15", 100.0)):
        fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
        for ax, wname in zip(axes, ("square", "sine")):
            cf = ax.contourf(freqs, cs, grids[wname][key] * scale, levels=20)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("frequency [Hz]")
            ax.set_title(f"{fname}: {wname}")
            fig.colorbar(cf, ax=ax, label=label)
            if key == "p":
                ax.plot(summary[wname]["peak_power_frequency_hz"], cs, "r.-", label="peak-power f")
                ax.legend(loc="lower left")
        axes[0].set_ylabel("c [N s/m]")
        figs[fname] = fig
    fig, ax = plt.subplots(figsize=(6, 4))
    for wname in fine:
        ax.semilogx(c_fine, fine[wname]["p"] * 1e3, "o-", ms=3, label=wname)
    ax.set_xlabel("c [N s/m]")
    ax.set_ylabel("P_out [mW]")
    ax.set_title("Fig 13: f = 1 Hz")
    ax.legend()
    ax.grid(alpha=0.3)
    figs["fig13"] = fig
    return figs


# --------------------------------------------------------------------- Fig 16: strain energy

def fig16(out_dir: Path | None = DEFAULT_OUT, quick: bool = False, progress: bool = True) -> StudyResult:
    """Strain energy (eqs 22-24, Ogden exponents) and displacement over one cycle at f = 1 Hz,
    c = 10 N s/m, M = 10 g, square and sine, after the settling cycles."""
    t0 = time.perf_counter()
    scene = load_scene("mass_dashpot", {"load.damping_n_s_per_m": 10.0})
    dt = DT_QUICK_S if quick else DT_FULL_S
    n = cycles_for(1.0, quick)
    tables = {}
    summary = {}
    for name, w in _progress([("square", square_pair(AMPLITUDE_V, 1.0)), ("sine", _sine(1.0))], "fig16", progress):
        r = runs.simulate(scene, SOLVER, dt, n / w.frequency_hz, drive=w)
        ce = cycle_energetics(r, w)
        m = r.last_cycle(1.0)
        t = r.t_s[m]
        tables[name] = {"t_s": t - t[0], "stroke_m": r["stroke_m"][m], "strain_energy_j": r["strain_energy_j"][m],
                        "kinetic_energy_j": r["kinetic_energy_j"][m]}
        summary[name] = {"es_swing_mj": ce.es_swing_j * 1e3, "ek_swing_mj": ce.ek_swing_j * 1e3,
                         "kinetic_to_strain_swing_ratio": ce.ek_swing_j / ce.es_swing_j,
                         "stroke_pp_mm": ce.stroke_pp_m * 1e3, "p_out_mw": ce.p_out_w * 1e3,
                         "es_min_at_stroke_mm": float(r["stroke_m"][m][np.argmin(r["strain_energy_j"][m])] * 1e3)}
    summary["kinetic_to_strain_swing_ratio"] = summary["square"]["kinetic_to_strain_swing_ratio"]
    fig = _stroke_and_panel(tables, ("square", "sine"), "Fig 16: {}, 1 Hz, c = 10 N s/m", "strain_energy_j", 1e3,
                            "E_s [mJ]", "t in cycle [s]", sharex=True)
    return _finish("fig16", summary, tables, {"fig16": fig}, out_dir, t0, quick)


# -------------------------------------------------------------------- Fig 18: reduced duty

def fig18(out_dir: Path | None = DEFAULT_OUT, quick: bool = False, progress: bool = True) -> StudyResult:
    """Share of the cycle's load work done while both membranes are off, and the total work, vs
    duty ratio 0.5 -> 0.2 (``reduced_duty_pair``), f = 1 Hz, c = 10 N s/m, M = 10 g."""
    t0 = time.perf_counter()
    scene = load_scene("mass_dashpot", {"load.damping_n_s_per_m": 10.0})
    drs = np.round(np.arange(0.5, 0.2 - 1e-9, -0.1 if quick else -0.025), 4)
    R = None
    for _ in _progress([0], "fig18", progress):
        R = batch_grid(scene, [({}, reduced_duty_pair(AMPLITUDE_V, 1.0, dr)) for dr in drs], quick)
    w_out = R[:, _col("w_out_j")]
    w_pass = R[:, _col("w_passive_j")]
    frac = w_pass / w_out
    j2 = int(np.argmin(np.abs(drs - 0.2)))
    summary = {
        "passive_work_fraction_dr0p2": float(frac[j2]),
        "total_work_dr0p5_mj": float(w_out[0] * 1e3),
        "total_work_dr0p2_mj": float(w_out[j2] * 1e3),
        "fraction_grows_as_dr_falls": bool(np.all(np.diff(frac) > 0)),
        "work_falls_as_dr_falls": bool(np.all(np.diff(w_out) < 0)),
        "efficiency_percent": {f"dr{dr:g}": float(w / e * 100) for dr, w, e in zip(drs, w_out, R[:, _col("e_in_j")])},
    }
    tables = {"duty": {"duty_ratio": drs, "w_out_j": w_out, "w_passive_j": w_pass, "passive_fraction": frac,
                       "e_in_j": R[:, _col("e_in_j")]}}
    plt = _pyplot()
    fig, a1 = plt.subplots(figsize=(6, 4))
    a1.plot(drs, frac * 100, "b-o", ms=3)
    a1.set_xlabel("duty ratio")
    a1.set_ylabel("passive share of W_out [%]", color="b")
    a1.invert_xaxis()
    a2 = a1.twinx()
    a2.plot(drs, w_out * 1e3, "r-s", ms=3)
    a2.set_ylabel("W_out per cycle [mJ]", color="r")
    a1.set_title("Fig 18: f = 1 Hz, c = 10 N s/m")
    a1.grid(alpha=0.3)
    return _finish("fig18", summary, tables, {"fig18": fig}, out_dir, t0, quick)


# ------------------------------------------------------------------------ Figs 20-21: the leg

def _deg(x):
    return np.degrees(x)


def figs20_21(out_dir: Path | None = DEFAULT_OUT, quick: bool = False, progress: bool = True) -> StudyResult:
    """The leg. Fig 20: knee flexion under the 1 Hz square squat (``leg_squat``) without and with
    a 5 g payload. Fig 21: the 2 s energy-recovery cycle (``leg_energy_recovery``: Phi_I on 0-1 s,
    both off 1-1.2 s, Phi_II on 1.2-2 s) in steady state: knee stroke in the passive gap
    |q(1.2) - q(1.0)|, active |q(2.0) - q(1.2)|, total max - min over the cycle, and Delta E_s =
    strain energy minus its value in the passive rest state."""
    t0 = time.perf_counter()
    dt = DT_QUICK_S if quick else DT_FULL_S
    tables = {}
    summary = {"fig20": {}}
    jobs = [("squat_0g", "leg_squat", 0.0), ("squat_5g", "leg_squat", 0.005), ("recovery", "leg_energy_recovery", 0.0)]
    for tag, sname, mass in _progress(jobs, "figs20-21", progress):
        scene = load_scene(sname, {"load.mass_kg": mass})
        w = scene.drive
        period = w.period_s
        n = cycles_for(w.frequency_hz, quick)
        r = runs.simulate(scene, SOLVER, dt, n * period, drive=w, record_every=max(1, int(round(1e-3 / dt))))
        m = r.last_cycle(period)
        t = r.t_s[m] - r.t_s[m][0]
        q = r["knee_angle_rad"][m]
        rest = np.empty(model.N_OUT)  # the observables at rest: discharged, at balance
        model.outputs(scene.x0, np.zeros(2), scene.P, scene.F, rest)
        es_rest = float(rest[model.O_STRAIN_ENERGY_J])
        tables[tag] = {"t_s": t, "supply_top_v": np.array([w.value(tk)[0] for tk in r.t_s[m]]),
                       "supply_bottom_v": np.array([w.value(tk)[1] for tk in r.t_s[m]]),
                       "knee_angle_rad": q, "stroke_m": r["stroke_m"][m],
                       "delta_strain_energy_j": r["strain_energy_j"][m] - es_rest}
        if tag.startswith("squat"):
            q_rest = float(rest[model.O_KNEE_ANGLE_RAD])
            summary["fig20"][tag] = {"knee_stroke_deg": float(_deg(np.ptp(q))), "knee_min_deg": float(_deg(q.min())),
                                     "knee_max_deg": float(_deg(q.max())), "rest_knee_deg": float(_deg(q_rest)),
                                     "events": [e for e, _ in r.events]}
        else:
            def at(ts):
                return float(np.interp(ts, t, q))
            q10, q12, q20 = at(1.0), at(1.2), at(t[-1])
            summary["knee_passive_deg"] = float(_deg(abs(q12 - q10)))
            summary["knee_active_deg"] = float(_deg(abs(q20 - q12)))
            summary["knee_total_deg"] = float(_deg(np.ptp(q)))
            summary["delta_es_peak_mj"] = float(np.max(tables[tag]["delta_strain_energy_j"]) * 1e3)
            summary["delta_es_released_in_gap_mj"] = float(
                (np.interp(1.0, t, tables[tag]["delta_strain_energy_j"]) -
                 np.interp(1.2, t, tables[tag]["delta_strain_energy_j"])) * 1e3)
            summary["passive_gap_lifts_leg"] = bool(q12 < q10)
            summary["events"] = [e for e, _ in r.events]
    f20 = summary["fig20"]
    summary["fig20"]["payload_lowers_stance"] = bool(f20["squat_5g"]["rest_knee_deg"] > f20["squat_0g"]["rest_knee_deg"])
    summary["fig20"]["squat_still_works_5g"] = bool(f20["squat_5g"]["knee_stroke_deg"] > 0.5 * f20["squat_0g"]["knee_stroke_deg"])
    plt = _pyplot()
    fig20, ax = plt.subplots(figsize=(6, 4))
    for tag in ("squat_0g", "squat_5g"):
        ax.plot(tables[tag]["t_s"], _deg(tables[tag]["knee_angle_rad"]), label=tag.replace("squat_", "payload "))
    ax.set_xlabel("t in cycle [s]")
    ax.set_ylabel("knee flexion [deg]")
    ax.set_title("Fig 20: squat, 1 Hz square")
    ax.legend()
    ax.grid(alpha=0.3)
    fig21, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    tb = tables["recovery"]
    axes[0].plot(tb["t_s"], tb["supply_top_v"] / 1e3, label="Phi_I")
    axes[0].plot(tb["t_s"], tb["supply_bottom_v"] / 1e3, label="Phi_II")
    axes[0].set_ylabel("[kV]")
    axes[0].legend()
    axes[1].plot(tb["t_s"], _deg(tb["knee_angle_rad"]))
    axes[1].set_ylabel("knee flexion [deg]")
    axes[1].set_title(f"passive {summary['knee_passive_deg']:.1f} deg, active {summary['knee_active_deg']:.1f} deg, "
                      f"total {summary['knee_total_deg']:.1f} deg")
    axes[2].plot(tb["t_s"], tb["delta_strain_energy_j"] * 1e3)
    axes[2].set_ylabel("Delta E_s [mJ]")
    axes[2].set_xlabel("t in cycle [s]")
    for a in axes:
        a.axvspan(1.0, 1.2, color="0.9")
        a.grid(alpha=0.3)
    return _finish("figs20_21", summary, tables, {"fig20": fig20, "fig21": fig21}, out_dir, t0, quick)


# ----------------------------------------------------------------------------------- registry

STUDIES: dict[str, Callable[..., StudyResult]] = {
    "fig5": fig5, "fig6": fig6, "fig7": fig7, "fig8": fig8, "fig9": fig9, "fig10": fig10,
    "figs12_15": figs12_15, "fig16": fig16, "fig18": fig18, "figs20_21": figs20_21,
}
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
    for name in _progress(names, "studies", progress):
        results[name] = run_study(name, out_dir, quick, progress)
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / "costs.json").write_text(json.dumps(
            {"quick": quick, "wall_s": {n: round(r.wall_s, 2) for n, r in results.items()},
             "total_wall_s": round(sum(r.wall_s for r in results.values()), 2)}, indent=2) + "\n")
    return results
