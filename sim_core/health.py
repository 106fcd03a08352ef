"""Named health events, checked after every step by the compiled kernels (never a silent NaN).

An event is raised on its rising edge (the first step its condition holds) with the time.
``non_finite`` and ``unstable`` are fatal: the stepper keeps the last finite state and
reports; the others are warnings about the model's validity.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from . import model

__all__ = ["EVENT_NAMES", "FATAL", "N_EVENTS", "check", "STRETCH_LIMIT", "ALTERNATION_STEPS"]

EVENT_NAMES = (
    "non_finite",  # a state became NaN/inf
    "stroke_out_of_range",  # |d| >= 0.95 L/2: a cone flattens, the truncated-cone model ends
    "stretch_out_of_range",  # radial stretch above STRETCH_LIMIT (VHB ruptures near 8-9 in total)
    "loss_of_tension",  # a membrane's radial stress <= 0: it wrinkles, eq 7 no longer holds
    "dielectric_breakdown",  # |E| above material.dielectric_strength_v_per_m
    "pull_in",  # quasi-static stiffness <= 0 at the held input: no stable balance
    "unstable",  # step-to-step velocity alternation that does not decay: numerical instability
)
N_EVENTS = len(EVENT_NAMES)
FATAL = frozenset({"non_finite", "unstable"})
(EV_NON_FINITE, EV_STROKE, EV_STRETCH, EV_TENSION, EV_BREAKDOWN, EV_PULL_IN, EV_UNSTABLE) = range(N_EVENTS)
STRETCH_LIMIT = 8.0
ALTERNATION_STEPS = 6


@nb.njit(cache=True, error_model="numpy")
def check(x, u, P, F, hist, flags):
    """Set flags[k] = 1 for every event condition that holds at x. hist: alternation detector
    state (previous velocity, previous increment, count), updated in place."""
    for k in range(x.shape[0]):
        if not math.isfinite(x[k]):
            flags[EV_NON_FINITE] = 1
            return
    d = x[F[model.F_I_D]]
    half = 0.5 * P[model.P_L]
    if abs(d) >= 0.95 * half:
        flags[EV_STROKE] = 1
        return
    iv = F[model.F_I_V]
    v = x[iv] if iv >= 0 else 0.0
    for k in range(2):
        lam1, sigma, E = model.membrane_health(k, x, u, P, F, v)
        if lam1 > STRETCH_LIMIT:
            flags[EV_STRETCH] = 1
        if sigma <= 0.0:
            flags[EV_TENSION] = 1
        if abs(E) > P[model.P_E_BREAK]:
            flags[EV_BREAKDOWN] = 1
    if iv >= 0:
        dv = v - hist[0]
        if dv * hist[1] < 0.0 and abs(dv) >= 0.98 * abs(hist[1]) and abs(dv) > 1e-9:
            hist[2] += 1.0
        else:
            hist[2] = 0.0
        if hist[2] >= ALTERNATION_STEPS:
            flags[EV_UNSTABLE] = 1
        hist[0] = v
        hist[1] = dv


@nb.njit(cache=True, error_model="numpy")
def pull_in(x, u, P, F):
    """True when the quasi-static stiffness -dF/dd of membranes + load is <= 0 at (x, u)."""
    d = x[F[model.F_I_D]]
    h = 1e-7
    xp = x.copy()
    xp[F[model.F_I_D]] = d + h
    fp = model.static_force(xp, u, P, F, 0.0)
    xp[F[model.F_I_D]] = d - h
    fm = model.static_force(xp, u, P, F, 0.0)
    return -(fp - fm) / (2.0 * h) <= 0.0


def names_from_flags(flags: np.ndarray) -> list[str]:
    return [EVENT_NAMES[k] for k in range(N_EVENTS) if flags[k]]
