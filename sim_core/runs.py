"""Offline runs of a scene: fixed-step (compiled), and the scipy reference on the same rhs.

``simulate`` returns a labelled ``Run`` (times, every output of ``model.OUT_NAMES``, events).
``reference`` integrates the same vector field with ``scipy.integrate.solve_ivp``, restarting
at every switching edge of the drive (so no step straddles a discontinuity), and samples
the same outputs at the requested times.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from . import adaptive, health, kernels, model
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
             jac_every: int = 1, t0_s: float = 0.0, rtol: float | None = None, atol=None) -> Run:
    """Run of ``scene`` under ``drive`` (default: the scene's); t0_s: the start time (a run
    continued from ``x0``).

    Fixed-step solvers (``integrators.METHODS``): steps of dt_s, sampled each step start;
    jac_every: Rosenbrock methods refresh the Jacobian every that many steps and at every
    input change (1 = every step). Adaptive solvers (``adaptive.ADAPTIVE_METHODS``): error
    control at rtol (default 1e-6) and atol (per state; default rtol times the state scales of
    ``default_atol``), restarted at every drive edge, sampled every dt_s * record_every."""
    from .solvers import check_solver

    check_solver(solver, "simulate")
    duration = scene.duration_s if duration_s is None else float(duration_s)
    drive = drive or scene.drive
    if scene.linear is not None:  # a linear scene steps by its exact ZOH discretisation, whatever the solver
        return _simulate_linear(scene, dt_s, duration, drive, record_every, x0, float(t0_s))
    if solver in adaptive.ADAPTIVE_METHODS:
        return _simulate_adaptive(scene, solver, dt_s * record_every, duration, drive, x0,
                                  1e-6 if rtol is None else float(rtol), atol, float(t0_s))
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


def _simulate_linear(scene, dt_s, duration, drive, record_every, x0, t0):
    """``simulate`` of a linear scene (``sim_core.linear``): exact zero-order-hold steps of dt_s."""
    from . import linear

    lin = scene.linear
    n_steps = int(round(duration / dt_s))
    rows = n_steps // record_every + 1
    Y = np.empty((rows, model.N_OUT))
    T = np.empty(rows)
    Ad, Bd = lin.zoh(dt_s)
    x_start = scene.x0 if x0 is None else np.asarray(x0, dtype=float)
    n, x = linear.run(Ad, Bd, lin.x_e, lin.u_e, np.ascontiguousarray(x_start, dtype=float), scene.P, scene.F,
                      drive.packed, t0, n_steps, float(dt_s), int(record_every), Y, T)
    events = [] if np.all(np.isfinite(x)) else [("non_finite", float(T[n - 1]))]
    return Run(scene.name, "zoh", T[:n].copy(), dict(zip(model.OUT_NAMES, np.ascontiguousarray(Y[:n].T))), events,
               x, _series_resistance(scene))


def default_atol(scene: Scene, rtol: float) -> np.ndarray:
    """Per-state absolute tolerance: rtol times the state's scale (d 1 mm, v 1 cm/s, q 3 uC,
    Maxwell stretches 1), as for the scipy reference."""
    scale = np.ones(scene.n_states)
    scale[scene.F[model.F_I_D]] = 1e-3
    if scene.F[model.F_I_V] >= 0:
        scale[scene.F[model.F_I_V]] = 1e-2
    for k in (model.F_I_Q_TOP, model.F_I_Q_BOTTOM):
        if scene.F[k] >= 0:
            scale[scene.F[k]] = 3e-6
    return rtol * scale


def segments(drive: Waveform, t_end: float, hold_dt_s: float | None = None, t0: float = 0.0):
    """(bounds, U): the intervals on which the input is held (square: between switching edges,
    exact; sine: sub-intervals of 1/(200 f), held at their start; hold_dt_s: the zero-order hold
    at that period) and the input on each. The reference and the adaptive loop share it.

    Computed once per (drive, t_end, hold_dt_s, t0) and copied out (the edges' Python loop was ~20 us,
    a tenth of a loose-tolerance adaptive run)."""
    bounds, U = _segments(drive, float(t_end), None if hold_dt_s is None else float(hold_dt_s), float(t0))
    return bounds.copy(), U.copy()


@functools.lru_cache(maxsize=32)  # a held sine's are ~16 000 segments (0.4 MB) per 8 s
def _segments(drive: Waveform, t_end: float, hold_dt_s: float | None, t0: float):
    if hold_dt_s:
        breaks = list(np.arange(0.0, t_end + 0.5 * hold_dt_s, hold_dt_s)[1:])
    elif drive.kind == "square" or drive.kind == "constant":
        breaks = drive.edges(t0, t_end)
    else:
        breaks = list(np.arange(0.0, t_end, 1.0 / (200.0 * drive.frequency_hz))[1:])
    bounds = np.array([t0] + [b for b in breaks if t0 + 1e-13 < b < t_end - 1e-13] + [t_end], dtype=float)
    # the input at each segment's start (a square: at its middle), in one compiled call (drive.value's
    # wave_value; one Python-level call per segment was half of a short adaptive run's overhead)
    times = bounds[:-1] if hold_dt_s or drive.kind != "square" else 0.5 * (bounds[:-1] + bounds[1:])
    U = np.empty((times.shape[0], 2))
    adaptive.held_inputs(drive.packed, times, U)
    return bounds, U


@functools.lru_cache(maxsize=None)
def _adaptive_tableau(solver: str):
    """adaptive.adaptive_arrays of a registered method, packed once (read-only for the kernels)."""
    return adaptive.adaptive_arrays(adaptive.ADAPTIVE_METHODS[solver])


@functools.lru_cache(maxsize=None)
def _dense_array(solver: str):
    """adaptive.dense_array of a registered method (how ``integrate`` samples its steps), packed once."""
    return adaptive.dense_array(adaptive.ADAPTIVE_METHODS[solver])


def _simulate_adaptive(scene, solver, sample_dt, duration, drive, x0, rtol, atol, t0=0.0):
    if scene.algebraic:
        raise ValueError(f"solver: {solver!r} is adaptive; the algebraic scene {scene.name!r} has no ODE "
                         "(use a fixed-step solver)")
    if not (math.isfinite(rtol) and rtol > 0):
        raise ValueError(f"rtol: {rtol!r} must be a positive number")
    atol_v = default_atol(scene, rtol) if atol is None else np.broadcast_to(np.asarray(atol, dtype=float),
                                                                            (scene.n_states,)).copy()
    if atol is not None and not np.all(np.isfinite(atol_v) & (atol_v > 0)):
        raise ValueError(f"atol: {atol!r} must be positive numbers (one, or one per state)")
    n_out = int(round(duration / sample_dt))
    t_out = t0 + np.arange(n_out + 1) * sample_dt
    t_out[-1] = min(t_out[-1], t0 + duration)
    # a sine is held at its start value over each sample period (the fixed-step path's zero-order
    # hold at that step; the reference's 1/(200 f) hold makes current spikes at every hold step)
    hold = min(sample_dt, 1.0 / (200.0 * drive.frequency_hz)) if drive.kind.startswith("sine") else None
    bounds, U = segments(drive, t0 + duration, hold_dt_s=hold, t0=t0)
    Y = np.empty((len(t_out), model.N_OUT))
    ev = np.empty(health.N_EVENTS)
    stats = np.zeros(adaptive.N_STATS)
    x_final = np.empty(scene.n_states)
    tab = _adaptive_tableau(solver)
    x_start = np.ascontiguousarray(scene.x0 if x0 is None else np.asarray(x0, dtype=float), dtype=float)
    method = adaptive.ADAPTIVE_METHODS[solver]
    if method.partner:  # a switching method: its explicit partner's tableau too
        n = adaptive.integrate_switching(*tab, _dense_array(solver), *_adaptive_tableau(method.partner),
                                         method.partner_tol, x_start,
                                         scene.P, scene.F, bounds, U, t_out, Y, rtol, atol_v, min(1e-4, duration), ev,
                                         stats, x_final)
    else:
        n = adaptive.integrate(*tab, _dense_array(solver), x_start, scene.P, scene.F, bounds, U, t_out, Y, rtol, atol_v,
                               min(1e-4, duration), ev, stats, x_final)
    events = [(health.EVENT_NAMES[k], float(ev[k])) for k in range(health.N_EVENTS) if not math.isnan(ev[k])]
    # one transposing copy; each output is a row of it (the per-output copies were a third of a short run's cost)
    run = Run(scene.name, solver, t_out[:n].copy(), dict(zip(model.OUT_NAMES, np.ascontiguousarray(Y[:n].T))),
              events, x_final, _series_resistance(scene))
    run.stats = {name: (float if name.startswith("h_") else int)(stats[k])
                 for k, name in enumerate(adaptive.STATS_NAMES)}
    run.nfev = int(stats[adaptive.ST_NFEV])
    return run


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
    A sample at a segment's start is its start state, one at the run's end the end state; only a segment
    with a sample inside it asks solve_ivp for its interpolant.
    """
    if scene.algebraic:
        raise ValueError("reference: algebraic scenes have no ODE (use simulate)")
    drive = drive or scene.drive
    t_eval = np.asarray(t_eval, dtype=float)
    t_end = float(t_eval[-1])
    if hold_dt_s:
        breaks = list(np.arange(0.0, t_end + 0.5 * hold_dt_s, hold_dt_s)[1:])
    elif drive.kind == "square" or drive.kind == "constant":
        breaks = drive.edges(0.0, t_end)
    else:
        breaks = list(np.arange(0.0, t_end, 1.0 / (200.0 * drive.frequency_hz))[1:])
    bounds = [0.0] + [b for b in breaks if 0.0 < b < t_end] + [t_end]
    atol_v = default_atol(scene, rtol) if atol is None else atol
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
        idx = np.flatnonzero(mask)
        at_start = np.abs(t_eval[idx] - t0) <= 1e-12
        at_end = (t_eval[idx] >= t1 - 1e-12) & (t1 >= t_end)
        # the interpolant only where a sample lies inside the segment: solve_ivp builds it at every step
        # in Python, which for LSODA is ~40 % of a run that samples nothing inside (the bench's timing runs)
        dense = bool(np.any(~at_start & ~at_end))
        sol = solve_ivp(_rhs_py(scene, u), (t0, t1), x, method=method, rtol=rtol, atol=atol_v, dense_output=dense)
        nfev += sol.nfev
        if not sol.success:
            events.append(("non_finite", t0))
            break
        for j, start, end in zip(idx, at_start, at_end):
            xs = x if start else (sol.y[:, -1] if end else sol.sol(t_eval[j]))
            uj = np.array(drive.value(t_eval[j])) if not hold_dt_s else u
            model.outputs(xs, uj, scene.P, scene.F, Y[j])
        x = sol.y[:, -1].copy()
    run = Run(scene.name, f"solve_ivp:{method}", t_eval.copy(),
              {name: Y[:, k].copy() for k, name in enumerate(model.OUT_NAMES)}, events, x, _series_resistance(scene))
    run.nfev = nfev
    return run


BATCH_RTOL = 1e-3  # run_batch's default tolerance for adaptive solvers


def run_batch(scene: Scene, P_rows: np.ndarray, waves: list[Waveform], solver: str = "ros2",
              n_cycles: int = 4, steps_per_cycle: int = 1000, x0_rows: np.ndarray | None = None,
              jac_every: int = 1, rtol: float | None = None, atol=None) -> np.ndarray:
    """Last-cycle energetics (kernels.BATCH_NAMES columns) for each (P_rows[j], waves[j]).

    Fixed-step solvers step 1 / (f steps_per_cycle); adaptive ones (same call, another solver
    name, rtol default BATCH_RTOL = 1e-3: W_out of the 30 x 30 x 2 map within 0.24 % of the finer
    fixed map, the fixed ros2/j10 path 1.46 %) integrate under error control, restarted at every edge, and sample
    the last cycle on that same grid (the metrics' trapezoids are the same)."""
    from .solvers import check_solver

    check_solver(solver, "run_batch")
    P_rows = np.ascontiguousarray(P_rows, dtype=float)
    WP = np.ascontiguousarray(np.stack([wv.packed for wv in waves]))
    X0 = np.ascontiguousarray(np.tile(scene.x0, (len(P_rows), 1)) if x0_rows is None else x0_rows)
    RES = np.empty((len(P_rows), len(kernels.BATCH_NAMES)))
    if solver in adaptive.ADAPTIVE_METHODS:
        if scene.algebraic:
            raise ValueError(f"solver: {solver!r} is adaptive; the algebraic scene {scene.name!r} has no ODE")
        if adaptive.ADAPTIVE_METHODS[solver].partner:
            raise ValueError(f"solver: {solver!r} switches between two methods, which the batch path does not "
                             "(run_batch: use one of them, e.g. rodas4)")
        r = BATCH_RTOL if rtol is None else float(rtol)
        if not (math.isfinite(r) and r > 0):
            raise ValueError(f"rtol: {rtol!r} must be a positive number")
        atol_v = default_atol(scene, r) if atol is None else np.broadcast_to(np.asarray(atol, dtype=float),
                                                                             (scene.n_states,)).copy()
        tab = _adaptive_tableau(solver)
        alpha, gam_i = adaptive.stage_times(adaptive.ADAPTIVE_METHODS[solver])
        adaptive.run_batch(*tab, X0, P_rows, scene.F, WP, int(n_cycles), int(steps_per_cycle), r, atol_v, RES, alpha,
                           gam_i)
        return RES
    kind, A, w, C, gamma = tableau_arrays(METHODS[solver])
    kernels.run_batch(kind, A, w, C, gamma, X0, P_rows, scene.F, WP, int(n_cycles), int(steps_per_cycle),
                      scene.algebraic, RES, int(jac_every))
    return RES
