"""Offline runs of a scene: fixed-step (compiled), and the scipy reference on the same rhs.

``simulate`` returns a labelled ``Run`` (times, every output of ``model.OUT_NAMES``, events).
``reference`` integrates the same vector field with ``scipy.integrate.solve_ivp``, restarting
at every switching edge of the drive (so no step straddles a discontinuity), and samples
the same outputs at the requested times.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from . import health, kernels, model
from .integrators import METHODS, tableau_arrays
from .scene import Scene
from .waveforms import Waveform

__all__ = ["Run", "simulate", "outputs_series", "reference", "run_batch"]


@dataclass
class Run:
    scene: str
    solver: str
    t_s: np.ndarray
    y: dict = field(repr=False)
    events: list = field(default_factory=list)  # [(name, t_s)]
    x_final: np.ndarray | None = None
    series_resistance_ohm: float | None = None  # R_s of the RC ports (None: ideal port)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.y[name]

    @property
    def stable(self) -> bool:
        return not any(name in health.FATAL for name, _ in self.events)

    def last_cycle(self, period_s: float) -> np.ndarray:
        """Boolean mask of the samples in the last full period."""
        return self.t_s >= self.t_s[-1] - period_s - 1e-12


def simulate(scene: Scene, solver: str = "ros2", dt_s: float = 1e-3, duration_s: float | None = None,
             drive: Waveform | None = None, record_every: int = 1, x0: np.ndarray | None = None,
             jac_every: int = 1, t0_s: float = 0.0) -> Run:
    """Fixed-step run of ``scene`` under ``drive`` (default: the scene's), sampled each step start.

    jac_every: Rosenbrock methods refresh the Jacobian every that many steps and at every
    input change (1 = every step). t0_s: the start time (a run continued from ``x0``)."""
    if solver not in METHODS:
        raise ValueError(f"solver: {solver!r} is not one of {sorted(METHODS)}")
    duration = scene.duration_s if duration_s is None else float(duration_s)
    drive = drive or scene.drive
    n_steps = int(round(duration / dt_s))
    rows = n_steps // record_every + 1
    Y = np.empty((rows, model.N_OUT))
    T = np.empty(rows)
    ev = np.empty(health.N_EVENTS)
    kind, A, w, C, gamma = tableau_arrays(METHODS[solver])
    x_start = scene.x0 if x0 is None else np.asarray(x0, dtype=float)
    n, x = kernels.run(kind, A, w, C, gamma, x_start, scene.P, scene.F, drive.packed, float(t0_s), n_steps, dt_s,
                       record_every, scene.algebraic, Y, T, ev, int(jac_every))
    events = [(health.EVENT_NAMES[k], float(ev[k])) for k in range(health.N_EVENTS) if not math.isnan(ev[k])]
    return Run(scene.name, solver, T[:n].copy(), {name: Y[:n, k].copy() for k, name in enumerate(model.OUT_NAMES)},
               events, x, _series_resistance(scene))


def outputs_series(run: Run, scene: Scene, drive: Waveform | None = None, every: int = 1):
    """Every ``every``-th sample of ``run`` as ``simulator.Outputs`` (what the live device would
    publish at that instant), with the drive's supply voltages (default: the scene's drive)."""
    from .simulator import outputs_from_vector

    drive = drive or scene.drive
    Y = np.stack([run[name] for name in model.OUT_NAMES], axis=1)
    for j in range(0, len(run.t_s), every):
        yield outputs_from_vector(run.t_s[j], Y[j], drive.value(run.t_s[j]), scene.has_leg)


def _series_resistance(scene: Scene) -> float | None:
    return float(scene.P[model.P_RS]) if scene.F[model.F_I_Q_TOP] >= 0 else None


def _rhs_py(scene: Scene, u: np.ndarray):
    P, F = scene.P, scene.F

    def f(t, x):
        dx = np.empty_like(x)
        model.rhs(x, u, P, F, dx)
        return dx

    return f


def reference(scene: Scene, t_eval: np.ndarray, drive: Waveform | None = None, method: str = "Radau",
              rtol: float = 1e-9, atol: float | None = None, x0: np.ndarray | None = None,
              hold_dt_s: float | None = None) -> Run:
    """solve_ivp on the same rhs, restarted at every drive edge; outputs sampled at t_eval.

    With ``hold_dt_s`` the input is the zero-order hold of the drive at that period (what the
    fixed-step solvers see); otherwise square drives are exact and sines are held over
    sub-intervals of at most 1/(200 f) (so a sine reference is itself an approximation, stated).
    """
    if scene.algebraic:
        raise ValueError("reference: algebraic scenes have no ODE (use simulate)")
    drive = drive or scene.drive
    t_eval = np.asarray(t_eval, dtype=float)
    t_end = float(t_eval[-1])
    if hold_dt_s:
        breaks = list(np.arange(0.0, t_end, hold_dt_s)[1:])
    elif drive.kind == "square" or drive.kind == "constant":
        breaks = drive.edges(0.0, t_end)
    else:
        breaks = list(np.arange(0.0, t_end, 1.0 / (200.0 * drive.frequency_hz))[1:])
    bounds = [0.0] + [b for b in breaks if 0.0 < b < t_end] + [t_end]
    n = scene.n_states
    if atol is None:
        scale = np.ones(n)
        scale[scene.F[model.F_I_D]] = 1e-3
        if scene.F[model.F_I_V] >= 0:
            scale[scene.F[model.F_I_V]] = 1e-2
        for k in (model.F_I_Q_TOP, model.F_I_Q_BOTTOM):
            if scene.F[k] >= 0:
                scale[scene.F[k]] = 3e-6
        atol_v = rtol * scale
    else:
        atol_v = atol
    x = (scene.x0 if x0 is None else np.asarray(x0, dtype=float)).copy()
    Y = np.full((len(t_eval), model.N_OUT), np.nan)
    nfev = 0
    events = []
    for t0, t1 in zip(bounds[:-1], bounds[1:]):
        if t1 - t0 <= 1e-13:
            continue
        if hold_dt_s:
            u = np.array(drive.value(t0))
        else:
            u = np.array(drive.value(0.5 * (t0 + t1)) if drive.kind == "square" else drive.value(t0))
        mask = (t_eval >= t0 - 1e-12) & (t_eval < t1 - 1e-12) if t1 < t_end else (t_eval >= t0 - 1e-12)
        sol = solve_ivp(_rhs_py(scene, u), (t0, t1), x, method=method, rtol=rtol, atol=atol_v, dense_output=True)
        nfev += sol.nfev
        if not sol.success:
            events.append(("non_finite", t0))
            break
        for j in np.flatnonzero(mask):
            xs = sol.sol(t_eval[j])
            uj = np.array(drive.value(t_eval[j])) if not hold_dt_s else u
            model.outputs(xs, uj, scene.P, scene.F, Y[j])
        x = sol.y[:, -1].copy()
    run = Run(scene.name, f"solve_ivp:{method}", t_eval.copy(),
              {name: Y[:, k].copy() for k, name in enumerate(model.OUT_NAMES)}, events, x, _series_resistance(scene))
    run.nfev = nfev
    return run


def run_batch(scene: Scene, P_rows: np.ndarray, waves: list[Waveform], solver: str = "ros2",
              n_cycles: int = 4, steps_per_cycle: int = 1000, x0_rows: np.ndarray | None = None,
              jac_every: int = 1) -> np.ndarray:
    """Last-cycle energetics (kernels.BATCH_NAMES columns) for each (P_rows[j], waves[j])."""
    kind, A, w, C, gamma = tableau_arrays(METHODS[solver])
    P_rows = np.ascontiguousarray(P_rows, dtype=float)
    WP = np.ascontiguousarray(np.stack([wv.packed for wv in waves]))
    X0 = np.ascontiguousarray(np.tile(scene.x0, (len(P_rows), 1)) if x0_rows is None else x0_rows)
    RES = np.empty((len(P_rows), len(kernels.BATCH_NAMES)))
    kernels.run_batch(kind, A, w, C, gamma, X0, P_rows, scene.F, WP, int(n_cycles), int(steps_per_cycle),
                      scene.algebraic, RES, int(jac_every))
    return RES
