"""Energetics of a run: eqs (17)-(24) and the first-law audits of each port.

Power flows come from ``model.outputs`` (``p_*_w``); this module integrates them
(trapezoid) over a window and forms the paper's quantities and our audits:

Mechanical port (rod):   W_es = D_visc + D_maxwell + W_load + Delta(kappa E_s + E_mx + E_k + E_pot)
Electrical port (both):  E_supply = D_R + D_leak + Delta(E_cap) + W_conv

W_es is the work of the electrostatic part of the membrane stress on the rod, W_conv the
electrical energy converted by the capacitance change (0 for the paper's constant C).
kappa = 2 r_eff / (a + b): eq (7) takes the stress at the inner radius a, so the potential of
its elastic force is kappa times the strain energy of eqs (22)-(24) (kappa = 0.4 here); with
``force_model: virtual_work`` kappa = 1. Electromechanical consistency asks W_es = W_conv:
``mismatch_j`` reports W_es - W_conv (docs/MODEL.md, 'Energy').
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from . import model
from .runs import Run, simulate
from .scene import Scene
from .waveforms import Waveform

__all__ = ["kappa", "integrate", "CycleEnergetics", "cycle_energetics", "EnergyAudit", "audit"]


def kappa(scene: Scene) -> float:
    """Ratio of the eq (7) force to the virtual-work force of the same stress (2 r_eff/(a+b))."""
    P = scene.P
    return 2.0 * P[model.P_R_EFF] / (P[model.P_A] + P[model.P_B])


def integrate(t: np.ndarray, p: np.ndarray) -> float:
    """Trapezoid integral of a sampled power [W] over time [s] -> energy [J]."""
    return float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(t)))


@dataclass(frozen=True)
class CycleEnergetics:
    """Eqs (17)-(22) over one window (normally the last period)."""

    period_s: float
    w_out_j: float  # eq (17): load work (c v^2; knee friction for the leg)
    e_in_j: float  # eq (18), no recovery: only Phi_in i > 0 counts, per port
    e_in_recovery_j: float  # eq (18) with recovery: net supply energy
    p_out_w: float  # eq (19)
    efficiency: float  # eq (20), no recovery
    efficiency_recovery: float
    w_passive_j: float  # load work while both supplies are at 0 V
    passive_fraction: float
    stroke_pp_m: float
    es_swing_j: float  # max - min of eq (22)
    ek_swing_j: float  # max - min of eq (21)
    peak_current_a: float

    def to_dict(self) -> dict:
        return asdict(self)


def cycle_energetics(run: Run, drive: Waveform, period_s: float | None = None) -> CycleEnergetics:
    """Eqs (17)-(22) over the last period of ``run`` driven by ``drive``."""
    period = period_s or drive.period_s
    m = run.last_cycle(period)
    t = run.t_s[m]
    u = np.array([drive.value(tk) for tk in t])
    i_top, i_bot = run["current_top_a"][m], run["current_bottom_a"][m]
    p_top, p_bot = u[:, 0] * i_top, u[:, 1] * i_bot
    p_load = run["p_load_w"][m]
    w_out = integrate(t, p_load)
    # Samples are right limits (the input of the step that starts there). At a switching edge the
    # interval before it ran on the previous input, so its end point is the left limit
    # u_prev (u_prev - Phi_dea) / R_s of each RC port (Phi_dea is continuous).
    pos_r = np.maximum(p_top, 0.0) + np.maximum(p_bot, 0.0)
    net_r = p_top + p_bot
    pos_l, net_l = pos_r.copy(), net_r.copy()
    rs = run.series_resistance_ohm
    if rs is not None:
        u_prev = np.vstack([u[:1], u[:-1]])
        edge = np.any(u_prev != u, axis=1)
        pl_top = u_prev[:, 0] * (u_prev[:, 0] - run["voltage_top_v"][m]) / rs
        pl_bot = u_prev[:, 1] * (u_prev[:, 1] - run["voltage_bottom_v"][m]) / rs
        pos_l[edge] = (np.maximum(pl_top, 0.0) + np.maximum(pl_bot, 0.0))[edge]
        net_l[edge] = (pl_top + pl_bot)[edge]
    dt = np.diff(t)
    e_in = float(np.sum(0.5 * (pos_r[:-1] + pos_l[1:]) * dt))
    e_rec = float(np.sum(0.5 * (net_r[:-1] + net_l[1:]) * dt))
    passive = (u[:, 0] == 0.0) & (u[:, 1] == 0.0)
    both = passive[1:] & passive[:-1]
    w_pass = float(np.sum((0.5 * (p_load[1:] + p_load[:-1]) * np.diff(t))[both]))
    return CycleEnergetics(
        period_s=period, w_out_j=w_out, e_in_j=e_in, e_in_recovery_j=e_rec, p_out_w=w_out / period,
        efficiency=w_out / e_in if e_in > 0 else float("nan"),
        efficiency_recovery=w_out / e_rec if e_rec > 0 else float("nan"),
        w_passive_j=w_pass, passive_fraction=w_pass / w_out if w_out > 0 else float("nan"),
        stroke_pp_m=float(np.ptp(run["stroke_m"][m])), es_swing_j=float(np.ptp(run["strain_energy_j"][m])),
        ek_swing_j=float(np.ptp(run["kinetic_energy_j"][m])),
        peak_current_a=float(max(np.max(np.abs(i_top)), np.max(np.abs(i_bot)))),
    )


@dataclass(frozen=True)
class EnergyAudit:
    """First-law balance of each port over [t0, t1] (all J) and the relative closures."""

    t0_s: float
    t1_s: float
    kappa: float
    w_electrostatic_j: float
    d_viscous_j: float
    d_maxwell_j: float
    w_load_j: float
    delta_strain_j: float  # kappa * Delta E_s (eq 22 energy times kappa)
    delta_maxwell_spring_j: float
    delta_kinetic_j: float
    delta_potential_j: float
    mechanical_residual_j: float
    mechanical_closure_rel: float  # |residual| / sum of the magnitudes of the terms
    e_supply_j: float
    d_resistive_j: float
    d_leakage_j: float
    delta_capacitor_j: float
    w_conversion_j: float
    electrical_residual_j: float
    electrical_closure_rel: float
    mismatch_j: float  # W_es - W_conv: electromechanical inconsistency of the port model
    mismatch_rel: float  # mismatch / |W_es|

    def to_dict(self) -> dict:
        return asdict(self)


def audit(scene: Scene, drive: Waveform | None = None, duration_s: float = 2.0, window_s: float | None = None,
          dt_s: float = 1e-5, solver: str = "rk4") -> EnergyAudit:
    """Run ``scene`` finely and close both ports' energy balances over the last ``window_s``."""
    drive = drive or scene.drive
    run = simulate(scene, solver, dt_s, duration_s=duration_s, drive=drive)
    window = window_s or (drive.period_s if drive.kind != "constant" else duration_s)
    m = run.t_s >= run.t_s[-1] - window - 1e-12
    t = run.t_s[m]

    def integral(name):
        return integrate(t, run[name][m])

    def change(name):
        v = run[name][m]
        return float(v[-1] - v[0])

    k = kappa(scene)
    w_es = integral("p_electrostatic_w")
    d_v, d_m, w_l = integral("p_viscous_w"), integral("p_maxwell_w"), integral("p_load_w")
    ds, dmx = k * change("strain_energy_j"), change("maxwell_energy_j")
    dk, dp = change("kinetic_energy_j"), change("potential_energy_j")
    mech_terms = [d_v, d_m, w_l, ds, dmx, dk, dp]
    mech_res = w_es - sum(mech_terms)
    mech_scale = abs(w_es) + sum(abs(x) for x in mech_terms)
    e_sup = integral("input_power_w")
    d_r, d_l = integral("p_resistive_w"), integral("p_leakage_w")
    dc, w_c = change("capacitor_energy_j"), integral("p_cap_conversion_w")
    el_terms = [d_r, d_l, dc, w_c]
    el_res = e_sup - sum(el_terms)
    el_scale = abs(e_sup) + sum(abs(x) for x in el_terms)
    return EnergyAudit(
        t0_s=float(t[0]), t1_s=float(t[-1]), kappa=k, w_electrostatic_j=w_es, d_viscous_j=d_v, d_maxwell_j=d_m,
        w_load_j=w_l, delta_strain_j=ds, delta_maxwell_spring_j=dmx, delta_kinetic_j=dk, delta_potential_j=dp,
        mechanical_residual_j=mech_res, mechanical_closure_rel=abs(mech_res) / mech_scale if mech_scale else 0.0,
        e_supply_j=e_sup, d_resistive_j=d_r, d_leakage_j=d_l, delta_capacitor_j=dc, w_conversion_j=w_c,
        electrical_residual_j=el_res, electrical_closure_rel=abs(el_res) / el_scale if el_scale else 0.0,
        mismatch_j=w_es - w_c, mismatch_rel=(w_es - w_c) / abs(w_es) if w_es else 0.0,
    )
