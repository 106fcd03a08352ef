"""Load ``none``: the rod alone (its own mass and weight are the model's, not a load's).

It has no compiled functions: it is the fall-through of sim_core.loads.terms and .observe,
which return the bare rod (adding a zero load there would change how the compiler fuses the
other loads' sums, and the trajectories would no longer be bit-identical).
"""
from __future__ import annotations

NAME = "none"
DESCRIPTION = "the rod alone"
GRAVITY_ALWAYS = False  # gravity acts only when load.gravity_on


def damped(params) -> bool:
    """Whether the load dissipates (a quasi-static scene without any damping is algebraic)."""
    return False
