"""Named health events, checked after every step by the compiled kernels (never a silent NaN).

An event is raised on its rising edge (the first step its condition holds) with the time.
``non_finite`` and ``unstable`` are fatal: the stepper keeps the last finite state and
reports; the others are warnings about the model's validity.

``unstable`` has two detectors, both cheap (no extra rhs call):

- alternation: the velocity increment changes sign every step without decaying
  (forward Euler beyond its real stability limit, R(h lambda) < -1);
- kinematic residual (``check_step``, needs the step's start state and h): the stroke
  increment must agree with the trapezoid of the velocity, d+ - d = h (v + v+)/2 + O(h^3).
  When the residual exceeds half the size of the two terms for RESIDUAL_STEPS steps in a
  row without decaying (and more than RESIDUAL_FLOOR_M), the stiff mode is not resolved:
  Heun and RK4 grow *monotonically* beyond their limit (R(h lambda) > 1 on the negative
  real axis, no alternation), and an explicit method can settle on a spurious finite
  state far outside the model's validity that no alternation test sees. Accurate runs
  (every method, 1e-5..1e-2 s, all scenes, tests/core/test_stability.py) stay below one
  such step in a row; L-stable methods damp an unresolved stiff mode within a step.
"""
from __future__ import annotations

import math

import numba as nb

from . import model

__all__ = ["EVENT_NAMES", "FATAL", "N_EVENTS", "check_step", "pull_in", "STRETCH_LIMIT", "ALTERNATION_STEPS",
           "RESIDUAL_STEPS", "RESIDUAL_FLOOR_M", "HIST_SIZE"]

EVENT_NAMES = (
    "non_finite",  # a state became NaN/inf
    "stroke_out_of_range",  # |d| >= 0.95 L/2: a cone flattens, the truncated-cone model ends
    "stretch_out_of_range",  # radial stretch above STRETCH_LIMIT (VHB ruptures near 8-9 in total)
    "loss_of_tension",  # a membrane's radial stress <= 0: it wrinkles, eq 7 no longer holds
    "dielectric_breakdown",  # |E| above material.dielectric_strength_v_per_m
    "pull_in",  # quasi-static stiffness <= 0 at the held input: no stable balance
    "unstable",  # numerical instability: non-decaying velocity alternation or kinematic residual
)
N_EVENTS = len(EVENT_NAMES)
FATAL = frozenset({"non_finite", "unstable"})
(EV_NON_FINITE, EV_STROKE, EV_STRETCH, EV_TENSION, EV_BREAKDOWN, EV_PULL_IN, EV_UNSTABLE) = range(N_EVENTS)
STRETCH_LIMIT = 8.0
ALTERNATION_STEPS = 6
RESIDUAL_STEPS = 4
RESIDUAL_FLOOR_M = 1e-9
HIST_SIZE = 5  # detector state: previous v, previous dv, alternation count, previous residual, residual count


@nb.njit(cache=True, error_model="numpy", inline="always")
def check_step(x_old, x, h, u, P, F, hist, flags):
    """Set flags[k] = 1 for every event condition that holds after a step of size h from x_old
    to x. hist (HIST_SIZE): the instability detectors' state, updated in place. The detectors
    run before the validity checks, so a run that has left the model's range is still watched
    for instability."""
    for k in range(x.shape[0]):
        if not math.isfinite(x[k]):
            flags[EV_NON_FINITE] = 1
            return
    iv = F[model.F_I_V]
    if iv >= 0:  # kinematic residual: d's increment against the trapezoid of v
        i_d = F[model.F_I_D]
        dd = x[i_d] - x_old[i_d]
        tr = 0.5 * h * (x_old[iv] + x[iv])
        res = abs(dd - tr)
        if res > 0.5 * (abs(dd) + abs(tr)) and res > RESIDUAL_FLOOR_M and res >= 0.9 * hist[3]:
            hist[4] += 1.0
        else:
            hist[4] = 0.0
        hist[3] = res
        if hist[4] >= RESIDUAL_STEPS:
            flags[EV_UNSTABLE] = 1
    v = x[iv] if iv >= 0 else 0.0
    if iv >= 0:  # step-to-step velocity alternation
        dv = v - hist[0]
        if dv * hist[1] < 0.0 and abs(dv) >= 0.98 * abs(hist[1]) and abs(dv) > 1e-9:
            hist[2] += 1.0
        else:
            hist[2] = 0.0
        if hist[2] >= ALTERNATION_STEPS:
            flags[EV_UNSTABLE] = 1
        hist[0] = v
        hist[1] = dv
    d = x[F[model.F_I_D]]
    half = 0.5 * P[model.P_L]
    if abs(d) >= 0.95 * half:
        flags[EV_STROKE] = 1
    # the membrane limits are checked beyond the stroke range too: never a silent crossing
    for k in range(2):
        lam1, sigma, E = model.membrane_health(k, x, u, P, F, v)
        if lam1 > STRETCH_LIMIT:
            flags[EV_STRETCH] = 1
        if sigma <= 0.0:
            flags[EV_TENSION] = 1
        if abs(E) > P[model.P_E_BREAK]:
            flags[EV_BREAKDOWN] = 1


@nb.njit(cache=True, error_model="numpy")
def pull_in(x, u, P, F):
    """True when the quasi-static stiffness -dF/dd of membranes + load is <= 0 at (x, u)."""
    return model.stiffness(x, u, P, F) <= 0.0
