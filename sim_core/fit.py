"""Fit a scene's parameters to a recorded run (``dcdea fit``): least squares on the compiled simulator.

Data (:class:`FitData`): time [s] from the start of the drive, the two supply voltages [V] and at
least the stroke [m]; the supply currents [A] are used when present. The input is the scene's drive
(``Waveform``, with any drive paths applied) when the recorded supplies follow it (exact switching
instants), else the zero-order hold of the recorded supplies at the data's sample times (any
supply a real controller made: PWM, random commands; switching instants known to one sample),
stated in a warning; ``drive="scene"`` refuses a run whose supplies differ from the scene's drive.

Model: ``runs.simulate`` from the variant's rest state at ``dt_s`` (default 0.5 ms), sampled at the
data times by linear interpolation. Unknowns: named schema paths
(``electrical.series_resistance_ohm``, ``material.mu1_pa`` ...), as theta = log(value / start) from
the scene's values, bounded by the schema's range intersected with [start / 100, start x 100] (the
simulator leaves its valid region well before the schema's outer limits); so every parameter is
positive and relative. Residuals: each signal divided by its noise level, estimated first from the
data (median absolute first difference / (0.6745 sqrt 2)), then, after a first fit, by the signal's
RMS residual, and refitted; so every signal counts by its own noise, not its unit.

Uncertainty (linearised at the optimum, in theta): cov = s^2 (J^T J)^+ with s^2 = sum r^2 / (m - p);
95 % interval = value x exp(+- t_{0.975, m-p} sd_theta) (the delta-method sd of the value is value x
sd_theta; the interval is that of log(value), asymmetric and positive). A parameter is flagged as
unidentifiable when J's singular values show a rank deficiency (sigma_min / sigma_max < 1e-6), when
|correlation| > 0.99 with another, when its interval spans more than a factor 2, or when it ends on
a search bound. The Jacobian is forward differences (relative step 1e-6) on a smooth, deterministic
fixed-step run."""
from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import model, runs, scenarios
from .params import ConfigError, parameter_specs
from .scene import Scene
from .waveforms import drive_fields

__all__ = ["SIGNALS", "FitData", "FitResult", "read_csv", "from_columns", "fit", "scene_document", "draw",
           "noise_level"]

# data signal -> model output (runs.Run key); the stroke is required, the currents optional
SIGNALS = {"stroke_m": "stroke_m", "current_top_a": "current_top_a", "current_bottom_a": "current_bottom_a"}
SUPPLIES = ("supply_top_v", "supply_bottom_v")
BOUND_FACTOR = 100.0
DRIVE_TOLERANCE = 0.02  # RMS of (recorded - scene drive) supplies, as a fraction of the amplitude


@dataclass
class FitData:
    t_s: np.ndarray
    supply_v: np.ndarray  # (n, 2): top, bottom
    signals: dict  # name (SIGNALS key) -> (n,) array
    source: str = ""

    def __post_init__(self):
        n = len(self.t_s)
        if n < 10:
            raise ConfigError(f"{self.source or 'data'}: {n} samples; a fit needs at least 10")
        if "stroke_m" not in self.signals:
            raise ConfigError(f"{self.source or 'data'}: no stroke_m column (the stroke is required)")
        if np.any(np.diff(self.t_s) <= 0) or not np.all(np.isfinite(self.t_s)):
            raise ConfigError(f"{self.source or 'data'}: t_s must increase strictly and be finite")
        for name, v in [("supply_v", self.supply_v), *self.signals.items()]:
            if len(v) != n or not np.all(np.isfinite(v)):
                raise ConfigError(f"{self.source or 'data'}: {name} has non-finite values or another length")


def from_columns(cols: dict, source: str = "") -> FitData:
    """FitData from labelled columns (t_s, supply_top_v, supply_bottom_v, stroke_m, [currents])."""
    missing = [c for c in ("t_s", *SUPPLIES, "stroke_m") if c not in cols]
    if missing:
        raise ConfigError(f"{source or 'data'}: missing column(s) {missing} (need t_s, supply_top_v, supply_bottom_v, "
                          f"stroke_m; current_top_a, current_bottom_a optional)")
    t = np.asarray(cols["t_s"], dtype=float)
    supply = np.column_stack([np.asarray(cols[c], dtype=float) for c in SUPPLIES])
    signals = {k: np.asarray(cols[k], dtype=float) for k in SIGNALS if k in cols}
    return FitData(t, supply, signals, source)


def read_csv(path: str | Path) -> FitData:
    """A CSV with a header row (``dcdea simulate --csv`` writes one that fits)."""
    path = Path(path)
    try:
        with path.open(newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader)
            rows = [r for r in reader if r]
    except (OSError, StopIteration) as exc:
        raise ConfigError(f"{path}: cannot read a CSV with a header ({exc or 'empty file'})") from None
    try:
        data = np.array(rows, dtype=float)
    except ValueError as exc:
        raise ConfigError(f"{path}: a value is not a number ({exc})") from None
    if data.ndim != 2 or data.shape[1] != len(header):
        raise ConfigError(f"{path}: rows do not all have the header's {len(header)} columns")
    return from_columns({h.strip(): data[:, j] for j, h in enumerate(header)}, str(path))


def noise_level(y: np.ndarray) -> float:
    """Noise of a sampled signal from its first differences (robust to the steps of a square drive)."""
    d = np.diff(y)
    mad = float(np.median(np.abs(d - np.median(d))))
    sigma = mad / (0.6745 * math.sqrt(2.0))
    if sigma <= 0:
        sigma = 1e-3 * float(np.std(y)) or 1e-12
    return sigma


@dataclass
class FitResult:
    paths: tuple
    start: np.ndarray
    value: np.ndarray
    sd: np.ndarray
    ci95: np.ndarray  # (p, 2)
    corr: np.ndarray  # (p, p)
    residual_rms: dict  # signal -> RMS of model - data, in the signal's unit
    noise: dict  # signal -> the noise level the residuals were weighted by
    warnings: list
    scene: Scene  # the fitted scene
    model: dict = field(repr=False, default_factory=dict)  # signal -> model at the data times
    n_eval: int = 0
    wall_s: float = 0.0
    message: str = ""
    drive_input: str = "scene"  # scene (its Waveform) or recorded (zero-order hold of the data's supplies)

    def fitted(self) -> dict:
        return {p: {"value": float(v), "ci95": [float(lo), float(hi)], "start": float(s)}
                for p, v, (lo, hi), s in zip(self.paths, self.value, self.ci95, self.start)}


def _start_and_bounds(scene: Scene, paths: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The scene's values of ``paths`` and the bounds of theta = log(value / start)."""
    specs = {s.path: s for s in parameter_specs(scene.params)}
    start, lo, hi = np.empty(len(paths)), np.empty(len(paths)), np.empty(len(paths))
    for j, p in enumerate(paths):
        if p not in specs:
            raise ConfigError(f"--fit {p}: not a model parameter (known: section.field of sim_core.params)")
        s = specs[p]
        if s.kind != "float":
            raise ConfigError(f"--fit {p}: a {s.kind} parameter cannot be fitted")
        start[j] = float(s.default)
        if not start[j] > 0:
            raise ConfigError(f"--fit {p}: the start value {start[j]!r} must be > 0 (fits are relative to it)")
        lo[j] = math.log(max(s.min if s.min is not None else 0.0, start[j] / BOUND_FACTOR) / start[j])
        hi[j] = math.log(min(s.max if s.max is not None else np.inf, start[j] * BOUND_FACTOR) / start[j])
        if not lo[j] < 0.0 < hi[j]:
            raise ConfigError(f"--fit {p}: the start value {start[j]!r} sits on its range's bound")
    return start, lo, hi


def _drive_mismatch(scene: Scene, data: FitData) -> float:
    """RMS of the recorded supplies minus the scene's drive, as a fraction of its amplitude (samples
    within one interval of an edge left out)."""
    w = scene.drive
    expect = np.array([w.value(t) for t in data.t_s])
    amp = max(w.amplitude_v, w.amplitude_bottom_v or 0.0, 1.0)
    dt = np.median(np.diff(data.t_s))
    near_edge = np.zeros(len(data.t_s), dtype=bool)
    for e in w.edges(float(data.t_s[0]) - dt, float(data.t_s[-1]) + dt):  # a sample within one interval of an edge
        near_edge |= np.abs(data.t_s - e) <= 1.01 * dt
    err = (data.supply_v - expect)[~near_edge]
    return float(np.sqrt(np.mean(err ** 2))) / amp if len(err) else 0.0


def _simulate_recorded(v: Scene, data: FitData, solver: str, dt_s: float) -> dict | None:
    """The model under the zero-order hold of the recorded supplies: each data interval at the
    supply of its first sample, in sub-steps <= dt_s; outputs at each data time with that sample's
    supply (the current follows the supply's step at once)."""
    from .simulator import Simulator

    sim = Simulator(v, solver=solver)
    cols = {k: model.OUT_NAMES.index(out) for k, out in SIGNALS.items() if k in data.signals}
    out = np.empty((len(data.t_s), len(cols)))
    y = np.empty(model.N_OUT)
    idx = list(cols.values())
    u = data.supply_v
    t = data.t_s
    for j in range(len(t)):
        if j:
            h = t[j] - t[j - 1]
            n = max(1, int(math.ceil(h / dt_s - 1e-9)))
            if any(ev.fatal for ev in sim.step(u[j - 1], h / n, n)):
                return None
        model.outputs(sim._x, u[j], v.P, v.F, y)
        out[j] = y[idx]
    return {k: out[:, c] for c, k in enumerate(cols)}


def _simulate(scene: Scene, overrides: dict, data: FitData, solver: str, dt_s: float,
              recorded: bool = False) -> dict | None:
    try:
        v = scenarios.variant(scene, overrides)
    except ConfigError:
        return None  # e.g. no static balance for this candidate
    if recorded:
        return _simulate_recorded(v, data, solver, dt_s)
    run = runs.simulate(v, solver, dt_s, float(data.t_s[-1]) + dt_s)
    if not run.stable or run.t_s[-1] < data.t_s[-1]:
        return None
    return {k: np.interp(data.t_s, run.t_s, run[out]) for k, out in SIGNALS.items() if k in data.signals}


def fit(scene: Scene, data: FitData, paths: list[str] | tuple, dt_s: float = 5e-4, solver: str = "ros2",
        max_nfev: int = 60, drive: str = "auto") -> FitResult:
    """Least-squares fit of ``paths`` to ``data`` from the scene's values (module docstring).

    drive: ``scene`` (the scene's Waveform; refused if the recorded supplies differ from it),
    ``recorded`` (the zero-order hold of the recorded supplies), ``auto`` (the scene's when they
    agree, else the recorded, with a warning)."""
    from scipy import stats
    from scipy.optimize import least_squares

    t0 = time.perf_counter()
    paths = tuple(paths)
    if not paths or len(set(paths)) != len(paths):
        raise ConfigError(f"--fit: give distinct section.field paths (got {list(paths)})")
    if drive not in ("auto", "scene", "recorded"):
        raise ConfigError(f"--drive: {drive!r} is not auto, scene or recorded")
    mismatch = _drive_mismatch(scene, data)
    w = scene.drive
    warnings = []
    if drive == "scene" and mismatch > DRIVE_TOLERANCE:
        raise ConfigError(f"{data.source or 'data'}: the recorded supplies differ from the scene's drive ({w.kind}, "
                          f"{w.amplitude_v:g} V, {w.frequency_hz:g} Hz) by {100 * mismatch:.1f} % RMS of the "
                          f"amplitude; give the run's drive with --set drive.<field>=... (or --drive recorded)")
    recorded = drive == "recorded" or (drive == "auto" and mismatch > DRIVE_TOLERANCE)
    if recorded and drive == "auto":
        warnings.append(f"the recorded supplies differ from the scene's drive by {100 * mismatch:.1f} % RMS: fitted "
                        f"against their zero-order hold at the data's sample times (switching instants known only "
                        f"to one sample interval)")
    start, lo, hi = _start_and_bounds(scene, paths)
    names = [k for k in SIGNALS if k in data.signals]
    sigma = {k: noise_level(data.signals[k]) for k in names}
    n_eval = [0]
    n_res = sum(len(data.t_s) for _ in names)

    def values(theta):
        return {p: float(v) for p, v in zip(paths, start * np.exp(theta))}

    def residuals(theta, sig):
        n_eval[0] += 1
        pred = _simulate(scene, values(theta), data, solver, dt_s, recorded)
        if pred is None:
            return np.full(n_res, 1e3)
        return np.concatenate([(pred[k] - data.signals[k]) / sig[k] for k in names])

    opts = dict(bounds=(lo, hi), x_scale=1.0, diff_step=1e-6, method="trf", max_nfev=max_nfev, ftol=1e-10,
                xtol=1e-10, gtol=1e-10)
    sol = least_squares(residuals, np.zeros(len(paths)), args=(sigma,), **opts)
    pred = _simulate(scene, values(sol.x), data, solver, dt_s, recorded)
    if pred is not None:  # reweight by each signal's own residual, then refine
        sigma = {k: max(float(np.sqrt(np.mean((pred[k] - data.signals[k]) ** 2))), 1e-3 * sigma[k]) for k in names}
        sol = least_squares(residuals, np.clip(sol.x, lo + 1e-12, hi - 1e-12), args=(sigma,), **opts)
        pred = _simulate(scene, values(sol.x), data, solver, dt_s, recorded)
    if pred is None:
        raise ConfigError("fit: the simulator fails at the fitted values (unstable or no static balance)")
    J = sol.jac
    m, p = J.shape
    dof = max(1, m - p)
    s2 = 2.0 * sol.cost / dof
    U, sv, Vt = np.linalg.svd(J, full_matrices=False)
    tiny = sv < 1e-6 * sv[0] if sv[0] > 0 else np.ones_like(sv, dtype=bool)
    inv = np.where(tiny, 0.0, 1.0 / np.where(sv > 0, sv, 1.0) ** 2)
    cov_theta = (Vt.T * inv) @ Vt * s2
    sd_theta = np.sqrt(np.maximum(np.diag(cov_theta), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov_theta / np.outer(sd_theta, sd_theta)
    corr[~np.isfinite(corr)] = np.nan
    np.fill_diagonal(corr, 1.0)
    tq = float(stats.t.ppf(0.975, dof))
    value = start * np.exp(sol.x)
    sd = sd_theta * value  # delta method: d value = value d theta
    ci = np.column_stack([value * np.exp(-tq * sd_theta), value * np.exp(tq * sd_theta)])
    if tiny.any():
        weak = [paths[int(np.argmax(np.abs(Vt[k])))] for k in np.flatnonzero(tiny)]
        warnings.append(f"rank-deficient Jacobian ({int(tiny.sum())} of {p} directions unidentifiable; mostly "
                        f"{', '.join(weak)}): their intervals are not meaningful")
    for i in range(p):
        for j in range(i + 1, p):
            if np.isfinite(corr[i, j]) and abs(corr[i, j]) > 0.99:
                warnings.append(f"{paths[i]} and {paths[j]} are correlated ({corr[i, j]:+.3f}): the data constrain "
                                f"a combination of them, not each")
    for j in range(p):
        if tq * sd_theta[j] > math.log(2.0):
            warnings.append(f"{paths[j]}: poorly identified (its 95 % interval spans more than a factor 2 either "
                            f"side: {ci[j, 0]:.3g}..{ci[j, 1]:.3g})")
        if np.isclose(sol.x[j], lo[j], rtol=1e-6) or np.isclose(sol.x[j], hi[j], rtol=1e-6):
            warnings.append(f"{paths[j]}: at the bound of its search range "
                            f"({start[j] * math.exp(lo[j]):.3g}..{start[j] * math.exp(hi[j]):.3g})")
    rms = {k: float(np.sqrt(np.mean((pred[k] - data.signals[k]) ** 2))) for k in names}
    fitted_scene = scenarios.variant(scene, dict(zip(paths, value)))
    return FitResult(paths, start, value, sd, ci, corr, rms, sigma, warnings, fitted_scene, pred, n_eval[0],
                     time.perf_counter() - t0, str(sol.message), "recorded" if recorded else "scene")


def scene_document(scene: Scene, fitted: FitResult | None = None, name: str | None = None) -> dict:
    """A complete scene mapping (every parameter written out) that ``load_scene`` rebuilds exactly."""
    params = scene.params.to_dict()
    fidelity = params.pop("fidelity")
    drive = drive_fields(scene.drive)
    desc = scene.description.strip()
    if fitted is not None:
        desc = (f"{desc} Fitted by dcdea fit: " + ", ".join(
            f"{p} = {v:.6g} (95 % CI {lo:.4g}..{hi:.4g}; start {s:.6g})"
            for p, (v, (lo, hi), s) in zip(fitted.paths, zip(fitted.value, fitted.ci95, fitted.start))) + ".")
    return {"name": name or scene.name, "description": desc, "fidelity": fidelity, "parameters": params,
            "drive": drive, "duration_s": scene.duration_s, "dropped": scene.dropped}


def draw(result: FitResult, data: FitData):
    """Data against the fitted model, one panel per signal, residual RMS in each title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result.model)
    scale = {"stroke_m": (1e3, "stroke [mm]"), "current_top_a": (1e6, "top current [uA]"),
             "current_bottom_a": (1e6, "bottom current [uA]")}
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 2.6 * len(names)), sharex=True, squeeze=False)
    for ax, k in zip(axes[:, 0], names):
        f, label = scale[k]
        ax.plot(data.t_s, data.signals[k] * f, ".", ms=2, color="0.5", label="data")
        ax.plot(data.t_s, result.model[k] * f, "-", lw=1.2, color="C3", label="fitted model")
        ax.set_ylabel(label)
        ax.set_title(f"{k}: RMS residual {result.residual_rms[k] * f:.3g} {label.split('[')[1][:-1]}", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"dcdea fit: {result.scene.name}, " + ", ".join(result.paths), fontsize=10)
    fig.tight_layout()
    return fig
