"""Load ``payload``: a mass on the vertical rod (section 3.5, Fig 10). Parameter: load.mass_kg."""
from __future__ import annotations

import numba as nb

from .layout import MODEL_JIT, P_M, LoadOutputs, LoadTerms

NAME = "payload"
DESCRIPTION = "payload mass on the rod (section 3.5)"
GRAVITY_ALWAYS = False


def damped(params) -> bool:
    return False


@nb.njit(inline="always", **MODEL_JIT)
def terms(d, v, P, g):
    return LoadTerms(P[P_M], -P[P_M] * g, 0.0, 0.0, P[P_M])


@nb.njit(inline="always", **MODEL_JIT)
def observe(d, v, fm, P, pot):
    return LoadOutputs(pot, 0.0, 0.0, 0.0)
