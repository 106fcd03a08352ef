"""Load ``leg``: the three-segment leg of docs/MODEL.md, 'The leg' (Figs 19-21).

The foot is flat on the ground, the hip on a vertical guide above the ankle; the rod turns the
knee through a lever, q = q0 + d / lever. The hip mass (body + thigh + shank, plus load.mass_kg)
moves on h(q), so the rod sees an effective mass m_b h'(q)^2 / lever^2 that depends on d, and the
knee's viscous friction. Gravity always acts. Parameters: the ``leg`` section and load.mass_kg.
"""
from __future__ import annotations

import math

import numba as nb

from .layout import MODEL_JIT, P_B_KNEE, P_G, P_L1, P_L2, P_LEVER, P_M, P_M_BODY, P_Q0, LoadOutputs, LoadTerms

NAME = "leg"
DESCRIPTION = "three-segment leg turned at the knee (Figs 19-21)"
GRAVITY_ALWAYS = True


def damped(params) -> bool:
    return params.leg.knee_damping_n_m_s > 0


@nb.njit(**MODEL_JIT)
def geometry(d, P):
    """Knee flexion q, hip height h(q), dh/dq and d2h/dq2."""
    q = P[P_Q0] + d / P[P_LEVER]
    k = P[P_L1] * P[P_L2]
    h2 = P[P_L1] ** 2 + P[P_L2] ** 2 + 2.0 * k * math.cos(q)
    h = math.sqrt(h2)
    dh = -k * math.sin(q) / h
    ddh = -k * math.cos(q) / h - (k * math.sin(q)) ** 2 / (h2 * h)
    return q, h, dh, ddh


@nb.njit(inline="always", **MODEL_JIT)
def terms(d, v, P, g):
    q, h, dh, ddh = geometry(d, P)
    mb = P[P_M_BODY] + P[P_M]
    lev = P[P_LEVER]
    return LoadTerms(
        mb * dh * dh / (lev * lev),
        -mb * P[P_G] * dh / lev - P[P_B_KNEE] * v / (lev * lev),
        mb * dh * ddh / (lev * lev * lev),
        P[P_B_KNEE] * v * v / (lev * lev),
        0.0,
    )


@nb.njit(inline="always", **MODEL_JIT)
def observe(d, v, fm, P, pot):
    """pot + the hip mass's potential energy at its height h(q); the knee angle, rate and torque."""
    q, h, dh, ddh = geometry(d, P)
    return LoadOutputs(pot + (P[P_M_BODY] + P[P_M]) * P[P_G] * h, q, v / P[P_LEVER], fm * P[P_LEVER])
