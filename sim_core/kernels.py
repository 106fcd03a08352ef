"""Compiled stepping loops: many fixed steps per Python call, health checked after each.

``advance``: n steps at a held input (the real-time path, one call per control period).
``run``: a whole scenario under a packed waveform, sampled at every step start (zero-order
hold, as a real-time controller would), recording outputs every ``rec_every`` steps.
``run_batch``: many scenarios in parallel (numba prange), reducing each to last-cycle
energetics instead of storing time series (Figs 12-15 sweeps).
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from . import health, model
from .integrators import _workspace, step_ws
from .waveforms import wave_value

__all__ = ["advance", "run", "run_batch", "equilibrium", "BATCH_NAMES", "N_BATCH"]

_jit = nb.njit(cache=True, error_model="numpy")


@_jit
def equilibrium(x, u, P, F):
    """Algebraic scenes: Newton on the static force for d (from the current d), in place."""
    i = F[model.F_I_D]
    half = 0.5 * P[model.P_L]
    for _ in range(50):
        d = x[i]
        f0 = model.static_force(x, u, P, F, 0.0)
        h = 1e-8
        x[i] = d + h
        f1 = model.static_force(x, u, P, F, 0.0)
        x[i] = d
        kd = (f1 - f0) / h
        if kd == 0.0 or not math.isfinite(kd):
            return
        dn = d - f0 / kd
        dn = min(max(dn, -0.99 * half), 0.99 * half)
        x[i] = dn
        if abs(dn - d) < 1e-14:
            return


@_jit
def _all_finite(y):
    for k in range(y.shape[0]):
        if not math.isfinite(y[k]):
            return False
    return True


@nb.njit(cache=True, error_model="numpy", inline="always")
def _one_step(kind, A, w, C, gamma, x, u, P, F, h, xn, algebraic, J, refresh, ws):
    if algebraic:
        for q in range(x.shape[0]):
            xn[q] = x[q]
        equilibrium(xn, u, P, F)
    else:
        step_ws(kind, A, w, C, gamma, x, u, P, F, h, xn, J, refresh, ws[0], ws[1], ws[2], ws[3], ws[4], ws[5],
                ws[6], ws[7])


@nb.njit(cache=True, error_model="numpy", _nrt=False)
def advance(kind, A, w, C, gamma, x, u, P, F, h, n_steps, algebraic, hist, flags, J, jac_every, counter, active,
            Y, row, xn, K, xs, f0, xp, fp, LU, piv, lu_key, kap, out_m, dy, xq):
    """n_steps steps of h at input u, in place on x (the real-time path, one call per period).

    flags[k] is set for every event met during the call (cleared first; pull-in is checked once,
    at the end); on a fatal event the last finite state is kept and the loop stops. active[k]
    holds each event's state after the previous call and is updated. Returns (steps taken, the
    bit mask of the events that rose in this call: bit k = health.EVENT_NAMES[k], whether the
    outputs row was written and is all finite).
    J: Jacobian buffer kept across calls, refreshed by ``_jacobian_due`` (counter[0]: steps since
    the refresh, counter[1:3]: the input it saw). Y[row]: the outputs at the end, written in
    the same call when 0 <= row < len(Y) (a publish instant needs no second call; row -1: none).
    xn, K ... kap (``integrators._workspace``), out_m [2, N_MB], dy [n], xq [n]: the caller's work
    buffers, kept across calls. Compiled without the reference-counting runtime: arguments from
    Python then cost ~15 ns each (with it, each array also gets a runtime record on entry, and
    every array passed to a helper an atomic count: an empty call with these arguments took
    0.70 us instead of 0.29 us); nothing here or in its callees allocates (a callee inherits the
    setting: ``model.stiffness_ws`` and ``model.outputs_ws`` take buffers). W's factorisation is
    reused across calls under its key (J, h, gamma unchanged): the same numbers as factorising
    again."""
    for k in range(flags.shape[0]):
        flags[k] = 0
    ws = (K, xs, f0, xp, fp, LU, piv, lu_key, kap)
    taken = n_steps
    for k in range(n_steps):
        refresh, since = _jacobian_due(u, counter[1:3], int(counter[0]), jac_every)
        counter[0] = since
        _one_step(kind, A, w, C, gamma, x, u, P, F, h, xn, algebraic, J, refresh, ws)
        health.check_step(kind, A, w, C, gamma, x, xn, h, u, P, F, ws, J, algebraic, hist, flags)
        if flags[health.EV_NON_FINITE]:
            taken = k
            break
        for q in range(x.shape[0]):
            x[q] = xn[q]
        if flags[health.EV_UNSTABLE]:
            taken = k + 1
            break
    k_stiff = model.stiffness_ws(x, u, P, F, xq)  # the pull-in check's, and the outputs' stiffness
    if not flags[health.EV_NON_FINITE] and health.pulled_in(k_stiff):
        flags[health.EV_PULL_IN] = 1
    rising = 0
    for k in range(flags.shape[0]):
        if flags[k] == 1 and active[k] == 0:
            rising |= 1 << k
        active[k] = flags[k]
    finite = False
    if 0 <= row < Y.shape[0]:
        model.outputs_ws(x, u, P, F, Y[row], k_stiff, out_m, dy)
        finite = _all_finite(Y[row])
    return taken, rising, finite


@nb.njit(cache=True, error_model="numpy", inline="always")
def _jacobian_due(u, u_prev, since, jac_every):
    """Rosenbrock Jacobian refresh rule of the offline loops: at every input change and every
    jac_every steps. Updates u_prev; returns (refresh, steps since the refresh incl. this one)."""
    if u[0] != u_prev[0] or u[1] != u_prev[1] or since >= jac_every:
        u_prev[0] = u[0]
        u_prev[1] = u[1]
        return True, 1
    return False, since + 1


@_jit
def run(kind, A, w, C, gamma, x0, P, F, wp, t0, n_steps, h, rec_every, algebraic, Y, T, ev_time, jac_every):
    """Integrate from x0 at t0 for n_steps under waveform wp; Y[j] = outputs every rec_every
    steps (row 0 at t0), T[j] their times; ev_time[k] = first time of event k (NaN if none).
    Stops at a fatal event (non_finite: last finite state kept; unstable). Returns (rows
    written, final state).

    Allocates the loop's buffers and calls ``_run_loop``, which is compiled without the
    reference-counting runtime: with it, every array handed to the step and the health check took
    two atomic counts per step, three quarters of an euler step's time on the leg."""
    n = x0.shape[0]
    x = x0.copy()
    row = _run_loop(kind, A, w, C, gamma, x, np.empty(n), np.empty(2), P, F, wp, t0, n_steps, h, rec_every,
                    algebraic, Y, T, ev_time, jac_every, np.zeros(health.HIST_SIZE),
                    np.zeros(health.N_EVENTS, dtype=np.int64), np.empty((n, n)), np.array([np.nan, np.nan]),
                    _workspace(n, w.shape[0]), np.empty((2, model.N_MB)), np.empty(n), np.empty(n))
    return row, x


@nb.njit(cache=True, error_model="numpy", _nrt=False)
def _run_loop(kind, A, w, C, gamma, x, xn, u, P, F, wp, t0, n_steps, h, rec_every, algebraic, Y, T, ev_time,
              jac_every, hist, flags, J, u_prev, ws, out_m, dy, xq):
    """``run``'s loop, in place on x, in the buffers ``run`` allocated (xn, u: [n], [2]; hist, flags:
    the health check's; J: [n, n]; u_prev: [2] NaN; ws: ``integrators._workspace``; out_m, dy, xq:
    ``model.outputs_buf``'s). Returns the rows written."""
    for k in range(health.N_EVENTS):
        ev_time[k] = np.nan
    since = 0
    wave_value(wp, t0, u)
    model.outputs_buf(x, u, P, F, Y[0], out_m, dy, xq)
    T[0] = t0
    row = 1
    for n in range(n_steps):
        t = t0 + n * h
        wave_value(wp, t, u)
        refresh, since = _jacobian_due(u, u_prev, since, jac_every)
        _one_step(kind, A, w, C, gamma, x, u, P, F, h, xn, algebraic, J, refresh, ws)
        health.check_step(kind, A, w, C, gamma, x, xn, h, u, P, F, ws, J, algebraic, hist, flags)
        tn = t0 + (n + 1) * h
        for k in range(health.N_EVENTS):
            if flags[k] and math.isnan(ev_time[k]):
                ev_time[k] = tn
        if flags[health.EV_NON_FINITE]:
            return row
        for q in range(x.shape[0]):
            x[q] = xn[q]
        if (n + 1) % rec_every == 0 and row < Y.shape[0]:
            wave_value(wp, tn, u)
            model.outputs_buf(x, u, P, F, Y[row], out_m, dy, xq)
            if not _all_finite(Y[row]):  # a finite state whose observables overflow: non_finite, row dropped
                flags[health.EV_NON_FINITE] = 1
                ev_time[health.EV_NON_FINITE] = tn
                return row
            T[row] = tn
            row += 1
        if flags[health.EV_UNSTABLE]:  # fatal: the numerical solution is meaningless from here on
            return row
    return row


BATCH_NAMES = (
    "w_out_j",  # eq (17): int c v^2 over the last cycle (load work; leg: knee friction work)
    "e_in_j",  # eq (18) without recovery: int max(Phi_in i, 0) per port
    "e_in_recovery_j",  # eq (18) with recovery: int Phi_in i
    "w_passive_j",  # load work while both inputs are 0 V
    "stroke_pp_m",  # max d - min d over the last cycle
    "d_max_m", "d_min_m",
    "es_swing_j",  # max - min strain energy (eqs 22-24) over the last cycle
    "ek_swing_j",  # max - min kinetic energy over the last cycle
    "peak_current_a",  # max |i| over both ports, last cycle
    "stable",  # 1.0 when no fatal event
)
N_BATCH = len(BATCH_NAMES)
(R_W_OUT, R_E_IN, R_E_IN_RECOVERY, R_W_PASSIVE, R_STROKE_PP, R_D_MAX, R_D_MIN, R_ES_SWING, R_EK_SWING,
 R_PEAK_CURRENT, R_STABLE) = range(N_BATCH)


# The last-cycle metrics of BATCH_NAMES, accumulated sample by sample on the batch's grid: one
# definition for the fixed-step batch (below) and the adaptive one (adaptive.cycle_metrics).
# acc: the running state between samples, float [N_ACC]:
_ACC_PW, _ACC_PREC, _ACC_PL, _ACC_PASSIVE, _ACC_ES_MIN, _ACC_ES_MAX, _ACC_EK_MIN, _ACC_EK_MAX = range(8)
N_ACC = 8


@nb.njit(cache=True, error_model="numpy", inline="always")
def metrics_start(res, acc):
    """res (BATCH_NAMES) and acc before the first sample."""
    for k in range(res.shape[0]):
        res[k] = 0.0
    res[R_D_MAX] = -1e9
    res[R_D_MIN] = 1e9
    acc[_ACC_PW] = 0.0
    acc[_ACC_PREC] = 0.0
    acc[_ACC_PL] = 0.0
    acc[_ACC_PASSIVE] = 0.0
    acc[_ACC_ES_MIN] = 1e30
    acc[_ACC_ES_MAX] = -1e30
    acc[_ACC_EK_MIN] = 1e30
    acc[_ACC_EK_MAX] = -1e30


@nb.njit(cache=True, error_model="numpy", inline="always")
def metrics_sample(x, u, P, F, y, res, acc, integrate, h, edge, u_left, y_left, check_finite):
    """One grid sample at state x under input u (y, y_left: work [N_OUT]). ``integrate``: close
    the trapezoid of width h from the previous sample; ``edge``: the input switched at this sample,
    so that interval ends on its left limit (same state, input u_left), else E_in would count
    h * Phi^2 / (2 R_s) per edge never drawn. ``check_finite``: a non-finite output sets NaN
    metrics and returns False before anything is accumulated."""
    model.cycle_observables(x, u, P, F, y)
    if check_finite and not _all_finite(y):
        for k in range(res.shape[0]):
            res[k] = np.nan
        res[R_STABLE] = 0.0
        return False
    p_top = u[0] * y[model.O_CURRENT_TOP_A]
    p_bot = u[1] * y[model.O_CURRENT_BOTTOM_A]
    pw = max(p_top, 0.0) + max(p_bot, 0.0)
    prec = p_top + p_bot
    pl = y[model.O_P_LOAD_W]
    passive = u[0] == 0.0 and u[1] == 0.0
    if integrate:
        pw_end, prec_end = pw, prec
        if edge:
            model.cycle_observables(x, u_left, P, F, y_left)
            lt = u_left[0] * y_left[model.O_CURRENT_TOP_A]
            lb = u_left[1] * y_left[model.O_CURRENT_BOTTOM_A]
            pw_end = max(lt, 0.0) + max(lb, 0.0)
            prec_end = lt + lb
        res[R_W_OUT] += 0.5 * h * (pl + acc[_ACC_PL])
        res[R_E_IN] += 0.5 * h * (pw_end + acc[_ACC_PW])
        res[R_E_IN_RECOVERY] += 0.5 * h * (prec_end + acc[_ACC_PREC])
        if passive and acc[_ACC_PASSIVE] != 0.0:
            res[R_W_PASSIVE] += 0.5 * h * (pl + acc[_ACC_PL])
    acc[_ACC_PW] = pw
    acc[_ACC_PREC] = prec
    acc[_ACC_PL] = pl
    acc[_ACC_PASSIVE] = 1.0 if passive else 0.0
    d = y[model.O_STROKE_M]
    res[R_D_MAX] = max(res[R_D_MAX], d)
    res[R_D_MIN] = min(res[R_D_MIN], d)
    es = y[model.O_STRAIN_ENERGY_J]
    ek = y[model.O_KINETIC_ENERGY_J]
    acc[_ACC_ES_MIN] = min(acc[_ACC_ES_MIN], es)
    acc[_ACC_ES_MAX] = max(acc[_ACC_ES_MAX], es)
    acc[_ACC_EK_MIN] = min(acc[_ACC_EK_MIN], ek)
    acc[_ACC_EK_MAX] = max(acc[_ACC_EK_MAX], ek)
    res[R_PEAK_CURRENT] = max(res[R_PEAK_CURRENT], abs(y[model.O_CURRENT_TOP_A]), abs(y[model.O_CURRENT_BOTTOM_A]))
    return True


@nb.njit(cache=True, error_model="numpy", inline="always")
def metrics_finish(res, acc, stable):
    """The swings, and res[R_STABLE] = stable."""
    res[R_STROKE_PP] = res[R_D_MAX] - res[R_D_MIN]
    res[R_ES_SWING] = acc[_ACC_ES_MAX] - acc[_ACC_ES_MIN]
    res[R_EK_SWING] = acc[_ACC_EK_MAX] - acc[_ACC_EK_MIN]
    res[R_STABLE] = stable


@_jit
def _cycle_metrics(kind, A, w, C, gamma, x0, P, F, wp, n_cycles, steps_per_cycle, algebraic, res, jac_every):
    """One scenario of ``run_batch``: allocates the buffers of ``_cycle_metrics_loop`` (compiled without
    the reference-counting runtime, as ``_run_loop``)."""
    n = x0.shape[0]
    _cycle_metrics_loop(kind, A, w, C, gamma, x0.copy(), P, F, wp, n_cycles, steps_per_cycle, algebraic, res,
                        jac_every, np.empty((n, n)), _workspace(n, w.shape[0]), np.array([np.nan, np.nan]),
                        np.empty(n), np.empty(2), np.zeros(model.N_OUT), np.zeros(model.N_OUT), np.zeros(2),
                        np.zeros(health.HIST_SIZE),
                        np.zeros(health.N_EVENTS, dtype=np.int64), np.empty(N_ACC))


@nb.njit(cache=True, error_model="numpy", _nrt=False)
def _cycle_metrics_loop(kind, A, w, C, gamma, x, P, F, wp, n_cycles, steps_per_cycle, algebraic, res, jac_every, J,
                        ws, u_prev, xn, u, y, y_left, u_held, hist, flags, acc):
    """``_cycle_metrics``' loop, in place on x (a copy of x0): J [n, n]; ws: ``integrators._workspace``;
    u_prev [2] NaN; y, y_left [N_OUT] 0 (the entries cycle_observables fills are read); u_held [2] 0 (the
    input of the step that ended at this sample); acc [N_ACC] (metrics_sample's running state)."""
    h = 1.0 / (wp[2] * steps_per_cycle)
    since = 0
    metrics_start(res, acc)
    first = (n_cycles - 1) * steps_per_cycle
    total = n_cycles * steps_per_cycle
    for n in range(total + 1):
        t = n * h
        wave_value(wp, t, u)
        if n >= first:  # trapezoid over [t - h, t] (from the second sample), which ran on u_held
            edge = u[0] != u_held[0] or u[1] != u_held[1]
            if not metrics_sample(x, u, P, F, y, res, acc, n > first, h, edge, u_held, y_left, True):
                return
        if n == total:
            break
        refresh, since = _jacobian_due(u, u_prev, since, jac_every)
        _one_step(kind, A, w, C, gamma, x, u, P, F, h, xn, algebraic, J, refresh, ws)
        u_held[0] = u[0]
        u_held[1] = u[1]
        health.check_step(kind, A, w, C, gamma, x, xn, h, u, P, F, ws, J, algebraic, hist, flags)
        if flags[health.EV_NON_FINITE] or flags[health.EV_UNSTABLE]:  # fatal: NaN metrics, never garbage
            for k in range(res.shape[0]):
                res[k] = np.nan
            res[R_STABLE] = 0.0
            return
        for q in range(x.shape[0]):
            x[q] = xn[q]
    metrics_finish(res, acc, 0.0 if flags[health.EV_UNSTABLE] else 1.0)


@nb.njit(cache=True, parallel=True, error_model="numpy")
def run_batch(kind, A, w, C, gamma, X0, PP, F, WP, n_cycles, steps_per_cycle, algebraic, RES, jac_every):
    """RES[j] = last-cycle metrics (BATCH_NAMES) of scenario j = (X0[j], PP[j], WP[j])."""
    for j in nb.prange(PP.shape[0]):
        _cycle_metrics(kind, A, w, C, gamma, X0[j], PP[j], F, WP[j], n_cycles, steps_per_cycle, algebraic, RES[j],
                       jac_every)
