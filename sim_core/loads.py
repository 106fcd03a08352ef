"""The load registry: what the rod can drive. One module per load, ``sim_core/load_<name>.py``.

A load module holds all of that load's physics:

- ``NAME`` (the ``load.kind`` a scene writes), ``DESCRIPTION``;
- ``GRAVITY_ALWAYS``: gravity acts whatever ``load.gravity_on`` says (the leg stands on the ground);
- ``damped(params) -> bool``: the load dissipates (a quasi-static scene with no damping is algebraic);
- ``terms(d, v, P, g) -> layout.LoadTerms``, compiled: what the load adds to the bare rod at
  stroke d [m], velocity v [m/s], gravity g [m/s^2] (0 when off): the vector field's part;
- ``observe(d, v, fm, P, pot) -> layout.LoadOutputs``, compiled: what only the outputs need, at net
  membrane force fm [N]: ``pot`` (m g d of the rod and the carried mass) plus the load's other
  potential energy, and the joint it turns.

``LOADS`` below is the registry: a load's position in it is its code in ``F[F_LOAD]``, named by
``LoadKind``. The first, ``none``, is the bare rod and has no compiled functions. Compiled code
cannot call through a table (numba's first-class functions are experimental and stop inlining),
so ``terms`` and ``observe`` dispatch with one branch per load. Each branch adds the load to the
rod inside the branch, and the vector field computes no output-only term: the compiler then
fuses the same operations as when the loads were written inline in sim_core.model (the
trajectories are bit-identical to those).
Adding a load: docs/CORE_API.md, 'Adding a load'.
"""
from __future__ import annotations

from enum import IntEnum

import numba as nb

from . import load_leg, load_mass_dashpot, load_none, load_payload
from .layout import MODEL_JIT, LoadOutputs, LoadTerms, choices

__all__ = ["LOADS", "LoadKind", "NAMES", "by_name", "terms", "observe"]

LOADS = (load_none, load_mass_dashpot, load_payload, load_leg)

LoadKind = IntEnum("LoadKind", [(m.NAME.upper(), k) for k, m in enumerate(LOADS)])
NAMES = choices(LoadKind)  # ('none', 'mass_dashpot', 'payload', 'leg'): the choices of load.kind


def by_name(name: str):
    """The load module named ``name`` (a validated load.kind)."""
    return LOADS[LoadKind[name.upper()]]


@nb.njit(inline="always", **MODEL_JIT)
def _on_rod(t, rod_mass, rod_force):
    return LoadTerms(rod_mass + t.mass_kg, rod_force + t.force_n, t.half_dm_dd, t.power_w, t.carried_kg)


@nb.njit(inline="always", **MODEL_JIT)
def terms(kind, d, v, P, g, rod_mass, rod_force):
    """Load ``kind`` (F[F_LOAD]) on a rod of mass rod_mass and own force rod_force: its LoadTerms
    with mass_kg and force_n the totals (rod + load)."""
    if kind == LoadKind.MASS_DASHPOT:
        return _on_rod(load_mass_dashpot.terms(d, v, P, g), rod_mass, rod_force)
    if kind == LoadKind.PAYLOAD:
        return _on_rod(load_payload.terms(d, v, P, g), rod_mass, rod_force)
    if kind == LoadKind.LEG:
        return _on_rod(load_leg.terms(d, v, P, g), rod_mass, rod_force)
    return LoadTerms(rod_mass, rod_force, 0.0, 0.0, 0.0)  # none: the bare rod


@nb.njit(inline="always", **MODEL_JIT)
def observe(kind, d, v, fm, P, pot):
    """Load ``kind``'s LoadOutputs (pot: the m g d of the rod and the carried mass)."""
    if kind == LoadKind.MASS_DASHPOT:
        return load_mass_dashpot.observe(d, v, fm, P, pot)
    if kind == LoadKind.PAYLOAD:
        return load_payload.observe(d, v, fm, P, pot)
    if kind == LoadKind.LEG:
        return load_leg.observe(d, v, fm, P, pot)
    return LoadOutputs(pot, 0.0, 0.0, 0.0)  # none
