"""The DCDEA vector field and its outputs, eqs (1)-(16) with the slips resolved (docs/MODEL.md).

Pure, compiled (numba) functions of ``(x, u, P, F)``:

- ``x``: state, layout given by the scene (``F[F_I*]`` hold the index of each state or -1);
- ``u``: the two supply voltages (top, bottom) [V], held constant by the caller;
- ``P``: packed float parameters (index constants ``P_*``, sim_core.layout; filled by sim_core.scene);
- ``F``: packed integer codes and state indices (``F_*``; the codes are the IntEnums of
  sim_core.layout and sim_core.loads.LoadKind).

Each load's physics is in its own module (sim_core.loads); this module holds the rod and the
membranes.

The rhs has no time argument: inputs are held between calls, so every scene is autonomous
over a step. Membrane i has sign s = +1 (top, I) or -1 (bottom, II); z = L/2 + s d.
"""
from __future__ import annotations

import math
from collections import namedtuple

import numba as nb
import numpy as np

from . import loads
from .layout import (  # noqa: F401  (model.P_*, model.F_* stay the public names of the packed layout)
    F_CAPACITANCE, F_ELECTRICAL, F_GRAVITY, F_I_D, F_I_Q_BOTTOM, F_I_Q_TOP, F_I_V, F_I_XI_BOTTOM, F_I_XI_TOP,
    F_INERTIA, F_LOAD, F_MATERIAL, F_NAMES, MODEL_JIT, N_F, N_P, P_A, P_AL1, P_AL2, P_AL3, P_B, P_B_KNEE, P_C, P_C0,
    P_E_BREAK, P_EB, P_EPS, P_ETA1, P_ETA2, P_G, P_GAMMA, P_H0, P_H_ANKLE, P_L, P_L1, P_L2, P_LAM_P, P_LAM_P_NEG_AL1,
    P_LAM_P_NEG_AL2, P_LEVER, P_M,
    P_M_BODY, P_M_ROD, P_MU1, P_MU2, P_MU3, P_NAMES, P_Q0, P_R_EFF, P_RS, CapacitanceKind, ElectricalKind,
    InertiaKind, MaterialKind,
)

__all__ = [
    "P_NAMES", "F_NAMES", "N_P", "N_F", "OUT_NAMES", "N_OUT", "MEMBRANE_FIELDS", "N_MB", "Membrane", "EPS0",
    "rhs", "outputs", "membrane", "membrane_health", "membrane_forces_v", "static_force", "stiffness",
    "quasi_static_velocity", "jacobian", "jacobian_mh", "cycle_observables", "rhs_health", "N_MH",
]

EPS0 = 8.8541878128e-12

OUT_NAMES = (
    "stroke_m", "velocity_m_per_s",
    "voltage_top_v", "voltage_bottom_v",
    "current_top_a", "current_bottom_a",
    "leakage_top_a", "leakage_bottom_a",
    "field_top_v_per_m", "field_bottom_v_per_m",
    "stress_top_pa", "stress_bottom_pa",
    "stretch_top", "stretch_bottom",
    "strain_energy_j", "maxwell_energy_j", "kinetic_energy_j", "potential_energy_j",
    "capacitor_energy_j",
    "input_power_w",
    "actuator_force_n",
    "p_viscous_w", "p_maxwell_w", "p_load_w", "p_resistive_w", "p_leakage_w", "p_electrostatic_w",
    "p_cap_conversion_w",
    "knee_angle_rad", "knee_velocity_rad_per_s", "knee_torque_nm",
    "capacitance_top_f", "capacitance_bottom_f",
    "stiffness_n_per_m",
)
N_OUT = len(OUT_NAMES)
(O_STROKE_M, O_VELOCITY_M_PER_S,
 O_VOLTAGE_TOP_V, O_VOLTAGE_BOTTOM_V,
 O_CURRENT_TOP_A, O_CURRENT_BOTTOM_A,
 O_LEAKAGE_TOP_A, O_LEAKAGE_BOTTOM_A,
 O_FIELD_TOP_V_PER_M, O_FIELD_BOTTOM_V_PER_M,
 O_STRESS_TOP_PA, O_STRESS_BOTTOM_PA,
 O_STRETCH_TOP, O_STRETCH_BOTTOM,
 O_STRAIN_ENERGY_J, O_MAXWELL_ENERGY_J, O_KINETIC_ENERGY_J, O_POTENTIAL_ENERGY_J,
 O_CAPACITOR_ENERGY_J,
 O_INPUT_POWER_W,
 O_ACTUATOR_FORCE_N,
 O_P_VISCOUS_W, O_P_MAXWELL_W, O_P_LOAD_W, O_P_RESISTIVE_W, O_P_LEAKAGE_W, O_P_ELECTROSTATIC_W,
 O_P_CAP_CONVERSION_W,
 O_KNEE_ANGLE_RAD, O_KNEE_VELOCITY_RAD_PER_S, O_KNEE_TORQUE_NM,
 O_CAPACITANCE_TOP_F, O_CAPACITANCE_BOTTOM_F,
 O_STIFFNESS_N_PER_M) = range(N_OUT)

# One membrane's state (``membrane``): force_up is its contribution to the net upward force on
# the rod (eq 6 signs); the rest in the order of membrane_forces_v's out_m columns (MB_*).
# p1, p2: lam1^alpha1, lam1^alpha2 (the Ogden powers); exp_eb: exp(E / Eb) of eq (15) (1 without leakage) --
# what the Jacobian's exact stroke column reuses instead of taking its own log and exp
MEMBRANE_FIELDS = (
    "force_up", "lam1", "dlam", "sin_t", "cos_t", "H", "phi", "E", "sigma", "sigma_visc", "lam_e", "C", "i_leak",
    "p1", "p2", "exp_eb",
)
N_MB = len(MEMBRANE_FIELDS)
(MB_FORCE_UP, MB_LAM1, MB_DLAM, MB_SIN_T, MB_COS_T, MB_H, MB_PHI, MB_E, MB_SIGMA, MB_SIGMA_VISC, MB_LAM_E, MB_C,
 MB_I_LEAK, MB_P1, MB_P2, MB_EXP_EB) = range(N_MB)
Membrane = namedtuple("Membrane", MEMBRANE_FIELDS)
# rhs_health's mh: (lam1, sigma, E) of each membrane, then per membrane these fields for jacobian_mh
(MH_H, MH_SIN_T, MH_DLAM, MH_LAM_E, MH_C, MH_COS_T, MH_P1, MH_P2, MH_EXP_EB) = range(9)
N_MH_EXTRA = 9
N_MH = 6 + 2 * N_MH_EXTRA

_jit = nb.njit(**MODEL_JIT)
_jit_inline = nb.njit(inline="always", **MODEL_JIT)
# the vector field and its Jacobian allocate nothing: compiled without the reference-counting runtime,
# so the arrays passed into their inlined helpers take no atomic reference counts
_jit_no_nrt = nb.njit(_nrt=False, **MODEL_JIT)


@_jit
def _ogden_stress(lam1, P):
    """Hyperelastic radial stress [Pa], first two terms of eq (9) with lambda2 = lam_p, lambda3 =
    1/(lam1 lam_p).

    One log and two exp (the hot path): lam1^alpha = exp(alpha log lam1) and lambda3^alpha =
    lam_p^-alpha / lam1^alpha, lam_p^-alpha packed once (P_LAM_P_NEG_AL1/2, scene.fill_derived)."""
    l1 = math.log(lam1)
    p1 = math.exp(P[P_AL1] * l1)
    p2 = math.exp(P[P_AL2] * l1)
    return P[P_MU1] * (p1 - P[P_LAM_P_NEG_AL1] / p1) + P[P_MU2] * (p2 - P[P_LAM_P_NEG_AL2] / p2)


@_jit
def _ogden_stress_powers(lam1, P):
    """``_ogden_stress`` and its two powers (sigma, lam1^alpha1, lam1^alpha2): the same arithmetic."""
    l1 = math.log(lam1)
    p1 = math.exp(P[P_AL1] * l1)
    p2 = math.exp(P[P_AL2] * l1)
    return P[P_MU1] * (p1 - P[P_LAM_P_NEG_AL1] / p1) + P[P_MU2] * (p2 - P[P_LAM_P_NEG_AL2] / p2), p1, p2


@_jit_inline
def _ogden_energy_density(lam1, P):
    """Strain energy density [J/m^3], eq (23) with the Ogden exponents alpha_p (not 2 and 4),
    lambda2 = lam_p, lambda3 = 1/(lam1 lam_p): the powers as in ``_ogden_stress``."""
    l1 = math.log(lam1)
    p1 = math.exp(P[P_AL1] * l1)
    p2 = math.exp(P[P_AL2] * l1)
    r = 1.0 / (p1 * p2)
    n1 = P[P_LAM_P_NEG_AL1]
    n2 = P[P_LAM_P_NEG_AL2]
    return (P[P_MU1] / P[P_AL1] * (p1 + 1.0 / n1 + n1 * p2 * r - 3.0)
            + P[P_MU2] / P[P_AL2] * (p2 + 1.0 / n2 + n2 * p1 * r - 3.0))


@_jit
def _pow_pair(lam_e, al):
    """(lam_e^al, lam_e^-al), with a multiply for the paper's alpha3 = 2."""
    if al == 2.0:
        sq = lam_e * lam_e
        return sq, 1.0 / sq
    p = math.exp(al * math.log(lam_e))
    return p, 1.0 / p


@_jit
def _maxwell_stress(lam_e, P):
    """Maxwell spring radial stress [Pa], eq (9) 4th term with lambda2^e = 1."""
    p, inv = _pow_pair(lam_e, P[P_AL3])
    return P[P_MU3] * (p - inv)


@_jit
def _maxwell_energy_density(lam_e, P):
    p, inv = _pow_pair(lam_e, P[P_AL3])
    return P[P_MU3] / P[P_AL3] * (p + 1.0 + inv - 3.0)


@_jit
def _xi_rate(xi, lam_e, P):
    """Dashpot stretch rate, eq (10) with lambda2^e = 1 (eq 11 dropped, see MODEL.md)."""
    p, inv = _pow_pair(lam_e, P[P_AL3])
    mu3 = P[P_MU3]
    return xi / (3.0 * P[P_ETA1]) * (mu3 * (p - inv) - 0.5 * mu3 * (1.0 - inv))


@_jit
def _kinematics(s, d, P):
    """Eqs (1)-(5), slant-length form. Returns lam1, dlam1_dd, sin_theta, cos_theta, H."""
    w = P[P_B] - P[P_A]
    z = 0.5 * P[P_L] + s * d
    ell = math.sqrt(z * z + w * w)
    lam1 = P[P_LAM_P] * ell / w
    dlam = s * P[P_LAM_P] * z / (w * ell)
    H = P[P_H0] / (lam1 * P[P_LAM_P])
    return lam1, dlam, z / ell, w / ell, H


@_jit
def _capacitance(lam1, cos_t, H, P, F):
    if F[F_CAPACITANCE] == CapacitanceKind.CONSTANT:
        return P[P_C0]
    area = math.pi * (P[P_B] ** 2 - P[P_A] ** 2) / cos_t
    return P[P_EPS] * area / H


@_jit_inline
def _leak_area(cos_t, P):
    """Eq (16): the lateral area of the cone [m^2], through which the leakage current flows."""
    return math.pi * (P[P_B] * P[P_B] - P[P_A] * P[P_A]) / cos_t


@_jit_inline
def membrane(k, x, u, P, F, v):
    """Membrane k (0 top, 1 bottom) at state x, velocity v: a ``Membrane`` (MEMBRANE_FIELDS):
    force_up, lam1, dlam, sin_t, cos_t, H, phi (across the membrane), E, sigma (total), sigma_visc,
    lam_e, C, i_leak, where force_up is its contribution to the net upward force on the rod."""
    s = 1.0 if k == 0 else -1.0
    d = x[F[F_I_D]]
    lam1, dlam, sin_t, cos_t, H = _kinematics(s, d, P)
    C = _capacitance(lam1, cos_t, H, P, F)
    iq = F[F_I_Q_TOP + k]
    phi = u[k] if iq < 0 else x[iq] / C
    E = phi / H
    s_og, p1, p2 = _ogden_stress_powers(lam1, P)
    sigma = s_og - P[P_EPS] * E * E
    lam_e = 1.0
    ixi = F[F_I_XI_TOP + k]
    if ixi >= 0:
        lam_e = lam1 / x[ixi]
        sigma += _maxwell_stress(lam_e, P)
    s_visc = 0.0
    if F[F_MATERIAL] != MaterialKind.ELASTIC:
        s_visc = P[P_ETA2] * dlam * v / lam1  # eq (9) last term: eta2 * lam_dot / lam
        sigma += s_visc
    i_leak = 0.0
    ee = 1.0
    if F[F_ELECTRICAL] == ElectricalKind.RC_LEAK:
        area = _leak_area(cos_t, P)
        ee = math.exp(E / P[P_EB])
        i_leak = P[P_GAMMA] * E * ee * area  # eq (15)
    force = 2.0 * math.pi * P[P_R_EFF] * H * sigma * sin_t  # eq (7) (r_eff = a) or virtual work
    return Membrane((-force if k == 0 else force), lam1, dlam, sin_t, cos_t, H, phi, E, sigma, s_visc, lam_e, C,
                    i_leak, p1, p2, ee)


@_jit
def membrane_health(k, x, u, P, F, v):
    """(lam1, sigma_total, E) of membrane k: what the health check needs, without eq 15's exp."""
    s = 1.0 if k == 0 else -1.0
    lam1, dlam, sin_t, cos_t, H = _kinematics(s, x[F[F_I_D]], P)
    iq = F[F_I_Q_TOP + k]
    phi = u[k] if iq < 0 else x[iq] / _capacitance(lam1, cos_t, H, P, F)
    E = phi / H
    sigma = _ogden_stress(lam1, P) - P[P_EPS] * E * E
    ixi = F[F_I_XI_TOP + k]
    if ixi >= 0:
        sigma += _maxwell_stress(lam1 / x[ixi], P)
    if F[F_MATERIAL] != MaterialKind.ELASTIC:
        sigma += P[P_ETA2] * dlam * v / lam1
    return lam1, sigma, E


@_jit
def membrane_forces_v(x, u, P, F, out_m, v):
    """Both membranes at velocity v into out_m[2, N_MB] (row k: membrane k, columns MB_*);
    returns the net upward membrane force [N]."""
    net = 0.0
    for k in range(2):
        m = membrane(k, x, u, P, F, v)
        net += m.force_up
        for j in range(N_MB):
            out_m[k, j] = m[j]
    return net


@_jit_inline
def _load(d, v, P, F):
    """The rod and its load (sim_core.loads) at stroke d, velocity v: LoadTerms with mass_kg and
    force_n the totals (effective mass, force up [N])."""
    g = P[P_G] if F[F_GRAVITY] == 1 else 0.0
    return loads.terms(F[F_LOAD], d, v, P, g, P[P_M_ROD], -P[P_M_ROD] * g)


@_jit
def static_force(x, u, P, F, v):
    """Net force on the rod (membranes + load) at state x and velocity v, without inertia."""
    fm = membrane(0, x, u, P, F, v).force_up + membrane(1, x, u, P, F, v).force_up
    fl = _load(x[F[F_I_D]], v, P, F).force_n
    return fm + fl


@_jit_inline
def _dashpot_per_velocity(k, H, sin_t, dlam, lam1, P, F):
    """d(force_up)/dv of membrane k from its (H, sin_t, dlam, lam1): its eta2 dashpot's share of
    eq (6)'s damping, from eq (9)'s last term sigma_visc = eta2 lam1_dot / lam1 = eta2 dlam v / lam1
    [N s/m]."""
    if F[F_MATERIAL] == MaterialKind.ELASTIC:
        return 0.0
    g = 2.0 * math.pi * P[P_R_EFF] * H * sin_t * P[P_ETA2] * dlam / lam1
    return -g if k == 0 else g


@_jit_inline
def _force_per_velocity(k, m, P, F):
    """``_dashpot_per_velocity`` of membrane k (Membrane m)."""
    return _dashpot_per_velocity(k, m.H, m.sin_t, m.dlam, m.lam1, P, F)


@_jit_inline
def _balance_velocity(m0, m1, d, P, F):
    """Overdamped rod from the membranes at v = 0: the net force is affine in v, F(v) = F0 - B v
    (membranes' eta2 and the load's damping), and the balance gives v = F0 / B (0 when B <= 0)."""
    l0 = _load(d, 0.0, P, F).force_n
    l1 = _load(d, 1.0, P, F).force_n
    f0 = m0.force_up + m1.force_up + l0
    B = -(_force_per_velocity(0, m0, P, F) + _force_per_velocity(1, m1, P, F) + (l1 - l0))
    if B <= 0.0:
        return 0.0
    return f0 / B


@_jit
def quasi_static_velocity(x, u, P, F):
    """Overdamped rod: the force is affine in v, F(v) = F0 - B v; the balance gives v = F0 / B."""
    m0 = membrane(0, x, u, P, F, 0.0)
    m1 = membrane(1, x, u, P, F, 0.0)
    return _balance_velocity(m0, m1, x[F[F_I_D]], P, F)


@_jit_inline
def _rhs_membranes(x, u, P, F, dx):
    """``rhs`` into dx; returns the two Membranes it evaluated (at v; at 0 when quasi-static)."""
    d = x[F[F_I_D]]
    if F[F_INERTIA] == InertiaKind.DYNAMIC:
        v = x[F[F_I_V]]
        m0 = membrane(0, x, u, P, F, v)
        m1 = membrane(1, x, u, P, F, v)
        ld = _load(d, v, P, F)
        # eq (6) (+ the leg's configuration-dependent inertia term)
        dx[F[F_I_V]] = (m0.force_up + m1.force_up + ld.force_n - ld.half_dm_dd * v * v) / ld.mass_kg
    else:
        m0 = membrane(0, x, u, P, F, 0.0)
        m1 = membrane(1, x, u, P, F, 0.0)
        v = _balance_velocity(m0, m1, d, P, F)
    dx[F[F_I_D]] = v
    for k in range(2):
        mk = m0 if k == 0 else m1
        ixi = F[F_I_XI_TOP + k]
        if ixi >= 0:
            dx[ixi] = _xi_rate(x[ixi], mk.lam_e, P)
        iq = F[F_I_Q_TOP + k]
        if iq >= 0:
            i_supply = (u[k] - mk.phi) / P[P_RS]  # series resistor: i = (Phi_in - Q/C)/R_s
            dx[iq] = i_supply - mk.i_leak  # eq (12): Q_dot = i - i_leak
    return m0, m1


@_jit_no_nrt
def rhs(x, u, P, F, dx):
    """Vector field dx = f(x, u): eqs (6), (10), (12)-(14). Writes into dx, returns nothing.

    Quasi-static inertia: the membranes are evaluated once, at v = 0 (what the charge and
    Maxwell rates read does not depend on v; the balance velocity is ``_balance_velocity``)."""
    _rhs_membranes(x, u, P, F, dx)


@_jit_no_nrt
def rhs_health(x, u, P, F, dx, mh):
    """``rhs``, and what the health check reads of the membranes it evaluated: mh[3 k : 3 k + 3] =
    (lam1, sigma_total, E) of membrane k, as ``membrane_health`` at the velocity x[v] (0 when
    quasi-static) gives them, without evaluating the membranes again. With mh of N_MH entries also
    what ``jacobian_mh`` reads of them at x (MH_* after the first six)."""
    m0, m1 = _rhs_membranes(x, u, P, F, dx)
    mh[0] = m0.lam1
    mh[1] = m0.sigma
    mh[2] = m0.E
    mh[3] = m1.lam1
    mh[4] = m1.sigma
    mh[5] = m1.E
    if mh.shape[0] >= N_MH:
        for k in range(2):
            m = m0 if k == 0 else m1
            o = 6 + N_MH_EXTRA * k
            mh[o + MH_H] = m.H
            mh[o + MH_SIN_T] = m.sin_t
            mh[o + MH_DLAM] = m.dlam
            mh[o + MH_LAM_E] = m.lam_e
            mh[o + MH_C] = m.C
            mh[o + MH_COS_T] = m.cos_t
            mh[o + MH_P1] = m.p1
            mh[o + MH_P2] = m.p2
            mh[o + MH_EXP_EB] = m.exp_eb


@nb.njit(inline="always", **MODEL_JIT)
def _fd_column(x, u, P, F, f0, J, xp, fp, j):
    """Column j of the Jacobian by a forward difference (xp == x on entry and on return)."""
    h = max(1e-7 * abs(x[j]), 1e-11)
    xp[j] = x[j] + h
    rhs(xp, u, P, F, fp)
    for i in range(x.shape[0]):
        J[i, j] = (fp[i] - f0[i]) / h
    xp[j] = x[j]


@_jit_inline
def _jacobian_fields(k, x, u, P, F, v, mh, from_mh):
    """(lam1, E, H, sin_t, dlam, lam_e, C, cos_t, sigma, p1, p2, exp_eb) of membrane k at (x, v): from mh
    (``rhs_health``'s N_MH entries at x) or evaluated."""
    if from_mh:
        o = 6 + N_MH_EXTRA * k
        return (mh[3 * k], mh[3 * k + 2], mh[o + MH_H], mh[o + MH_SIN_T], mh[o + MH_DLAM], mh[o + MH_LAM_E],
                mh[o + MH_C], mh[o + MH_COS_T], mh[3 * k + 1], mh[o + MH_P1], mh[o + MH_P2], mh[o + MH_EXP_EB])
    m = membrane(k, x, u, P, F, v)
    return m.lam1, m.E, m.H, m.sin_t, m.dlam, m.lam_e, m.C, m.cos_t, m.sigma, m.p1, m.p2, m.exp_eb


@_jit_inline
def _jacobian(x, u, P, F, f0, J, xp, fp, mh, from_mh):
    """J = df/dx of ``rhs`` at x (f0 = rhs(x)) into J[n, n]; xp, fp: work [n].

    Every column is exact for a dynamic rod (issue 19; before, the d column was a forward difference,
    one rhs call): d (read by every component) through eqs (1)-(16) differentiated along the stroke
    (``_membrane_d_column``; the load's own terms by a forward difference of the load alone); v enters
    dd/dt = v and, affinely (the eta2 dashpots, the load's damping) plus the leg's -half_dm_dd v^2,
    dv/dt; a membrane's own states, xi_k and q_k, reach only that membrane's rates and, through its
    force, dv/dt -- eqs (6), (9), (10), (12), (15) differentiated at the membranes of the base point (two
    membrane and three load evaluations instead of six rhs calls; from mh, no membrane evaluation and no
    transcendental at all). Quasi-static inertia (v = F0/B depends on every state): all columns by
    differences.
    Returns the number of rhs calls made. from_mh: the membranes' fields at x are read from mh
    (``rhs_health`` at x, N_MH entries) instead of evaluated."""
    n = x.shape[0]
    for j in range(n):
        xp[j] = x[j]
    iv = F[F_I_V]
    if F[F_INERTIA] != InertiaKind.DYNAMIC:
        for j in range(n):
            _fd_column(x, u, P, F, f0, J, xp, fp, j)
        return n
    i_d = F[F_I_D]
    v = x[iv]
    d = x[i_d]
    ld = _load(d, v, P, F)
    mass = ld.mass_kg
    # the v column: dd/dt = v; dv/dt through the eta2 dashpots, the load's damping (affine in v)
    # and the leg's -half_dm_dd v^2; the membranes' charge and Maxwell rates do not read v
    for i in range(n):
        J[i, iv] = 0.0
    J[i_d, iv] = 1.0
    dload = _load(d, v + 1.0, P, F).force_n - ld.force_n
    f0_ = _jacobian_fields(0, x, u, P, F, v, mh, from_mh)
    f1_ = _jacobian_fields(1, x, u, P, F, v, mh, from_mh)
    fpv = (_dashpot_per_velocity(0, f0_[2], f0_[3], f0_[4], f0_[0], P, F)  # (H, sin_t, dlam, lam1)
           + _dashpot_per_velocity(1, f1_[2], f1_[3], f1_[4], f1_[0], P, F))
    J[iv, iv] = (fpv + dload - 2.0 * ld.half_dm_dd * v) / mass
    # the d column, exact: eqs (1)-(16) differentiated along d at the base point's membranes (no rhs call,
    # no transcendental: the Ogden powers and eq 15's exponential are the rhs's own); the load's terms by a
    # forward difference of the load alone (the step of integrators.jacobian_fd_ws)
    for i in range(n):
        J[i, i_d] = 0.0
    hd = max(1e-7 * abs(d), 1e-11)
    ld_p = _load(d + hd, v, P, F)
    dforce_load = (ld_p.force_n - ld.force_n) / hd
    dmass = (ld_p.mass_kg - mass) / hd
    dhalf = (ld_p.half_dm_dd - ld.half_dm_dd) / hd
    net = f0[iv] * mass  # the net force of eq (6), (+ the leg's inertia term)
    dnet = dforce_load - dhalf * v * v
    w_ba = P[P_B] - P[P_A]
    for k in range(2):
        f_ = f0_ if k == 0 else f1_
        dnet += _membrane_d_column(k, x, u, P, F, v, f_, w_ba, J)
    J[iv, i_d] = dnet / mass - net * dmass / (mass * mass)
    for k in range(2):
        ixi = F[F_I_XI_TOP + k]
        iq = F[F_I_Q_TOP + k]
        if ixi < 0 and iq < 0:
            continue
        lam1, m_E, m_H, sin_t, dlam, lam_e, m_C, cos_t, _, _, _, exp_eb = f0_ if k == 0 else f1_
        dforce = 2.0 * math.pi * P[P_R_EFF] * m_H * sin_t  # d(force)/d(sigma), eq (7)
        if k == 0:
            dforce = -dforce
        if ixi >= 0:  # lam_e = lam1 / xi
            for i in range(n):
                J[i, ixi] = 0.0
            p, inv = _pow_pair(lam_e, P[P_AL3])
            mu3 = P[P_MU3]
            al3 = P[P_AL3]
            xi = x[ixi]
            J[iv, ixi] = dforce * (-mu3 * al3 * (p + inv) / xi) / mass
            J[ixi, ixi] = (mu3 * (p - 0.5 * inv - 0.5) - mu3 * al3 * (p + 0.5 * inv)) / (3.0 * P[P_ETA1])
        if iq >= 0:  # phi = q / C, E = phi / H
            for i in range(n):
                J[i, iq] = 0.0
            dE = 1.0 / (m_C * m_H)
            J[iv, iq] = dforce * (-2.0 * P[P_EPS] * m_E * dE) / mass
            di_leak = 0.0
            if F[F_ELECTRICAL] == ElectricalKind.RC_LEAK:
                area = _leak_area(cos_t, P)
                # eq 15's exp(E / Eb) is the membrane's own (exp_eb), not taken again
                di_leak = P[P_GAMMA] * area * exp_eb * (1.0 + m_E / P[P_EB]) * dE
            J[iq, iq] = -1.0 / (m_C * P[P_RS]) - di_leak
    return 0


@_jit_inline
def _membrane_d_column(k, x, u, P, F, v, fields, w_ba, J):
    """Membrane k's part of the exact d column: J[xi_k, d] and J[q_k, d] written, d(force_up)/dd returned.

    With z = L/2 + s d, ell = w / cos_t: d lam1/dd = dlam, d dlam/dd = lam_p w / ell^3, d sin_t/dd =
    s cos_t^2 / ell, d cos_t/dd = -s sin_t cos_t / ell, dH/dd = -H dlam / lam1 (eqs 1-5); phi = q / C (C
    constant, or eps A / H with A = pi (b^2 - a^2) / cos_t), or the supply; E = phi / H; sigma of eq (9)
    term by term; force = 2 pi r_eff H sigma sin_t (eq 7); the Maxwell rate of eq (10) through lam_e =
    lam1 / xi; the charge rate of eq (12) through phi and eq (15)'s leakage."""
    lam1, E, H, sin_t, dlam, lam_e, C, cos_t, sigma, p1, p2, ee = fields
    s = 1.0 if k == 0 else -1.0
    ell = w_ba / cos_t
    ddlam = P[P_LAM_P] * w_ba / (ell * ell * ell)
    dsin = s * cos_t * cos_t / ell
    dcos = -s * sin_t * cos_t / ell
    dH = -H * dlam / lam1
    iq = F[F_I_Q_TOP + k]
    phi = E * H
    dphi = 0.0
    if iq >= 0 and F[F_CAPACITANCE] == CapacitanceKind.DEFORMING:  # C = eps A / H: dC / C = -dcos/cos - dH/H
        dphi = phi * (dcos / cos_t + dH / H)
    dE = (dphi - E * dH) / H
    dsig = ((P[P_MU1] * P[P_AL1] * (p1 + P[P_LAM_P_NEG_AL1] / p1)
             + P[P_MU2] * P[P_AL2] * (p2 + P[P_LAM_P_NEG_AL2] / p2)) / lam1 * dlam
            - 2.0 * P[P_EPS] * E * dE)
    ixi = F[F_I_XI_TOP + k]
    if ixi >= 0:
        xi = x[ixi]
        p3, inv3 = _pow_pair(lam_e, P[P_AL3])
        dlam_e = dlam / xi
        dsig += P[P_MU3] * P[P_AL3] * (p3 + inv3) / lam_e * dlam_e
        J[ixi, F[F_I_D]] = P[P_MU3] * P[P_AL3] * (p3 + 0.5 * inv3) / (3.0 * P[P_ETA1]) * dlam / lam_e
    if F[F_MATERIAL] != MaterialKind.ELASTIC:
        dsig += P[P_ETA2] * v * (ddlam / lam1 - dlam * dlam / (lam1 * lam1))
    if iq >= 0:
        di_leak = 0.0
        if F[F_ELECTRICAL] == ElectricalKind.RC_LEAK:
            area = _leak_area(cos_t, P)
            i_leak = P[P_GAMMA] * E * ee * area
            di_leak = P[P_GAMMA] * area * ee * (1.0 + E / P[P_EB]) * dE - i_leak * dcos / cos_t
        J[iq, F[F_I_D]] = -dphi / P[P_RS] - di_leak
    dforce = 2.0 * math.pi * P[P_R_EFF] * (dH * sigma * sin_t + H * dsig * sin_t + H * sigma * dsin)
    return -dforce if k == 0 else dforce


@_jit_no_nrt
def jacobian(x, u, P, F, f0, J, xp, fp):
    """J = df/dx of ``rhs`` at x (f0 = rhs(x)) into J[n, n]; xp, fp: work [n] (``_jacobian``).
    Returns the number of rhs calls made."""
    return _jacobian(x, u, P, F, f0, J, xp, fp, xp, False)  # (xp: an mh that is not read)


@_jit_no_nrt
def jacobian_mh(x, u, P, F, f0, mh, J, xp, fp):
    """``jacobian`` from the membranes that ``rhs_health`` at (x, u) left in mh[N_MH] (f0 its dx):
    the same J, without evaluating the two membranes again."""
    return _jacobian(x, u, P, F, f0, J, xp, fp, mh, True)


@_jit
def stiffness(x, u, P, F):
    """Quasi-static tangent stiffness -dF/dd [N/m] of membranes + load at the held input u
    (central difference of ``static_force``); <= 0 is electromechanical pull-in."""
    return stiffness_ws(x, u, P, F, np.empty(x.shape[0]))


@_jit_no_nrt
def stiffness_ws(x, u, P, F, xp):
    """``stiffness`` with a work buffer xp [n] of the caller's: it allocates nothing, so a kernel
    compiled without the reference-counting runtime can call it (a callee is compiled with its
    caller's runtime setting, and an allocation there fails to compile)."""
    i_d = F[F_I_D]
    hstep = 1e-7
    for q in range(x.shape[0]):
        xp[q] = x[q]
    xp[i_d] = x[i_d] + hstep
    fp = static_force(xp, u, P, F, 0.0)
    xp[i_d] = x[i_d] - hstep
    fmn = static_force(xp, u, P, F, 0.0)
    return -(fp - fmn) / (2.0 * hstep)


@_jit_inline
def _membrane_volume(P):
    """Eq (24): the membrane volume [m^3] of the strain energy (eq 22)."""
    return math.pi * (P[P_B] ** 2 - P[P_A] ** 2) * P[P_H0] / P[P_LAM_P] ** 2


@_jit
def outputs(x, u, P, F, y):
    """Observables and power flows at (x, u) into y[N_OUT] (names in OUT_NAMES)."""
    outputs_buf(x, u, P, F, y, np.empty((2, N_MB)), np.empty(x.shape[0]), np.empty(x.shape[0]))


@_jit_no_nrt
def outputs_buf(x, u, P, F, y, out_m, dy, xq):
    """``outputs`` in the caller's work buffers (out_m [2, N_MB], dy and xq [n]: ``outputs_ws``'s and
    ``stiffness_ws``'s): it allocates nothing, so the loops compiled without the reference-counting
    runtime call it."""
    outputs_ws(x, u, P, F, y, stiffness_ws(x, u, P, F, xq), out_m, dy)


@_jit_no_nrt
def outputs_ws(x, u, P, F, y, k_stiff, out_m, dx):
    """``outputs`` with the quasi-static stiffness already known (``stiffness(x, u, P, F)``, the
    most costly output: the real-time step's pull-in check has just computed it) and work buffers
    of the caller's (out_m [2, N_MB], dx [n]): it allocates nothing (see ``stiffness_ws``)."""
    rhs(x, u, P, F, dx)
    d = x[F[F_I_D]]
    v = x[F[F_I_V]] if F[F_I_V] >= 0 else dx[F[F_I_D]]
    fm = membrane_forces_v(x, u, P, F, out_m, v)
    ld = _load(d, v, P, F)
    vol = _membrane_volume(P)
    kappa = 2.0 * P[P_R_EFF] / (P[P_A] + P[P_B])  # eq 7 force / virtual-work force
    es = 0.0
    emx = 0.0
    p_visc = 0.0
    p_mx = 0.0
    p_res = 0.0
    p_leak = 0.0
    p_es = 0.0
    p_conv = 0.0
    p_in = 0.0
    e_cap = 0.0
    for k in range(2):
        lam1 = out_m[k, MB_LAM1]
        dlam = out_m[k, MB_DLAM]
        phi = out_m[k, MB_PHI]
        E = out_m[k, MB_E]
        C = out_m[k, MB_C]
        i_leak = out_m[k, MB_I_LEAK]
        es += vol * _ogden_energy_density(lam1, P)  # eq (22)
        lam_dot_rel = dlam * v / lam1
        if F[F_I_XI_TOP + k] >= 0:
            ixi = F[F_I_XI_TOP + k]
            lam_e = out_m[k, MB_LAM_E]
            emx += kappa * vol * _maxwell_energy_density(lam_e, P)
            p_mx += kappa * vol * _maxwell_stress(lam_e, P) * dx[ixi] / x[ixi]
        p_visc += kappa * vol * out_m[k, MB_SIGMA_VISC] * lam_dot_rel
        # electrostatic part of eq (7) force times the rod velocity: mechanical power it delivers
        p_es += kappa * vol * P[P_EPS] * E * E * lam_dot_rel
        iq = F[F_I_Q_TOP + k]
        if iq >= 0:
            i_s = (u[k] - phi) / P[P_RS]
            p_res += i_s * i_s * P[P_RS]
            if F[F_CAPACITANCE] == CapacitanceKind.DEFORMING:
                # dC/dt via the chain rule: C = eps A0 lam1^2 lam2^2 / H0  ->  dC/dd = 2 C dlam/lam1
                p_conv += 0.5 * phi * phi * 2.0 * C * dlam * v / lam1
            e_cap += 0.5 * x[iq] * x[iq] / C
        else:
            i_s = i_leak
        p_leak += phi * i_leak
        p_in += u[k] * i_s
        y[O_VOLTAGE_TOP_V + k] = phi
        y[O_CURRENT_TOP_A + k] = i_s
        y[O_LEAKAGE_TOP_A + k] = i_leak
        y[O_FIELD_TOP_V_PER_M + k] = E
        y[O_STRESS_TOP_PA + k] = out_m[k, MB_SIGMA]
        y[O_STRETCH_TOP + k] = lam1
        y[O_CAPACITANCE_TOP_F + k] = C
    y[O_STROKE_M] = d
    y[O_VELOCITY_M_PER_S] = v
    y[O_STRAIN_ENERGY_J] = es
    y[O_MAXWELL_ENERGY_J] = emx
    y[O_KINETIC_ENERGY_J] = 0.5 * ld.mass_kg * v * v if F[F_INERTIA] == InertiaKind.DYNAMIC else 0.0
    g = P[P_G] if F[F_GRAVITY] == 1 else 0.0
    lo = loads.observe(F[F_LOAD], d, v, fm, P, (P[P_M_ROD] + ld.carried_kg) * g * d)
    y[O_POTENTIAL_ENERGY_J] = lo.potential_j
    y[O_CAPACITOR_ENERGY_J] = e_cap
    y[O_INPUT_POWER_W] = p_in
    y[O_ACTUATOR_FORCE_N] = fm
    y[O_P_VISCOUS_W] = p_visc  # dissipated in the eta2 dashpot (>= 0)
    y[O_P_MAXWELL_W] = p_mx  # dissipated in the Maxwell dashpot (>= 0)
    y[O_P_LOAD_W] = ld.power_w
    y[O_P_RESISTIVE_W] = p_res
    y[O_P_LEAKAGE_W] = p_leak
    y[O_P_ELECTROSTATIC_W] = p_es
    y[O_P_CAP_CONVERSION_W] = p_conv
    y[O_KNEE_ANGLE_RAD] = lo.joint_rad
    y[O_KNEE_VELOCITY_RAD_PER_S] = lo.joint_rad_per_s
    y[O_KNEE_TORQUE_NM] = lo.joint_torque_nm
    y[O_STIFFNESS_N_PER_M] = k_stiff


@_jit_no_nrt
def cycle_observables(x, u, P, F, y):
    """The outputs the batch energetics read (kernels.BATCH_NAMES), into their OUT_NAMES slots
    of y[N_OUT] (the others are left as they are): stroke, velocity, the two supply currents,
    p_load_w, strain and kinetic energy. The same formulas as ``outputs``, without the power
    flows and the stiffness that the batch does not sum (a third of the cost of ``outputs``)."""
    d = x[F[F_I_D]]
    v = x[F[F_I_V]] if F[F_INERTIA] == InertiaKind.DYNAMIC else quasi_static_velocity(x, u, P, F)
    vol = _membrane_volume(P)
    es = 0.0
    for k in range(2):
        m = membrane(k, x, u, P, F, v)
        es += vol * _ogden_energy_density(m.lam1, P)  # eq (22)
        y[O_CURRENT_TOP_A + k] = (u[k] - m.phi) / P[P_RS] if F[F_I_Q_TOP + k] >= 0 else m.i_leak
    ld = _load(d, v, P, F)
    y[O_STROKE_M] = d
    y[O_VELOCITY_M_PER_S] = v
    y[O_P_LOAD_W] = ld.power_w
    y[O_STRAIN_ENERGY_J] = es
    y[O_KINETIC_ENERGY_J] = 0.5 * ld.mass_kg * v * v if F[F_INERTIA] == InertiaKind.DYNAMIC else 0.0
