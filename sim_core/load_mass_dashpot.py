"""Load ``mass_dashpot``: a mass M and a dashpot c driven along the rod (section 4, Figs 11-18).

Parameters: load.mass_kg (M), load.damping_n_s_per_m (c); gravity only with load.gravity_on.
"""
from __future__ import annotations

import numba as nb

from .layout import MODEL_JIT, P_C, P_M, LoadOutputs, LoadTerms

NAME = "mass_dashpot"
DESCRIPTION = "mass M + dashpot c on the rod (section 4)"
GRAVITY_ALWAYS = False


def damped(params) -> bool:
    return params.load.damping_n_s_per_m > 0


@nb.njit(inline="always", **MODEL_JIT)
def terms(d, v, P, g):
    return LoadTerms(P[P_M], -P[P_C] * v - P[P_M] * g, 0.0, P[P_C] * v * v, P[P_M])


@nb.njit(inline="always", **MODEL_JIT)
def observe(d, v, fm, P, pot):
    return LoadOutputs(pot, 0.0, 0.0, 0.0)
