"""The leg (section 5): the squat with and without payload (Fig 20) and the energy-recovery
cycle (Fig 21)."""
from __future__ import annotations

import numpy as np

from .. import model
from ..scene import load_scene
from .common import Study, StudyResult, cycles_for, dt_for, progress_bar, pyplot, simulate

__all__ = ["figs20_21", "compute_figs20_21", "draw_figs20_21"]


def _deg(x):
    return np.degrees(x)


def compute_figs20_21(quick: bool = False, progress: bool = True) -> StudyResult:
    """The leg. Fig 20: knee flexion under the 1 Hz square squat (``leg_squat``) without and with
    a 5 g payload. Fig 21: the 2 s energy-recovery cycle (``leg_energy_recovery``: Phi_I on 0-1 s,
    both off 1-1.2 s, Phi_II on 1.2-2 s) in steady state: knee stroke in the passive gap
    |q(1.2) - q(1.0)|, active |q(2.0) - q(1.2)|, total max - min over the cycle, and Delta E_s =
    strain energy minus its value in the passive rest state."""
    dt = dt_for(quick)
    tables = {}
    summary = {"fig20": {}}
    jobs = [("squat_0g", "leg_squat", 0.0), ("squat_5g", "leg_squat", 0.005), ("recovery", "leg_energy_recovery", 0.0)]
    for tag, sname, mass in progress_bar(jobs, "figs20-21", progress):
        scene = load_scene(sname, {"load.mass_kg": mass})
        w = scene.drive
        period = w.period_s
        n = cycles_for(w.frequency_hz, quick)
        r = simulate(scene, n * period, w, quick, record_every=max(1, int(round(1e-3 / dt))))
        m = r.last_cycle(period)
        t = r.t_s[m] - r.t_s[m][0]
        q = r["knee_angle_rad"][m]
        rest = np.empty(model.N_OUT)  # the observables at rest: discharged, at balance
        model.outputs(scene.x0, np.zeros(2), scene.P, scene.F, rest)
        es_rest = float(rest[model.O_STRAIN_ENERGY_J])
        tables[tag] = {"t_s": t, "supply_top_v": np.array([w.value(tk)[0] for tk in r.t_s[m]]),
                       "supply_bottom_v": np.array([w.value(tk)[1] for tk in r.t_s[m]]),
                       "knee_angle_rad": q, "stroke_m": r["stroke_m"][m],
                       "delta_strain_energy_j": r["strain_energy_j"][m] - es_rest}
        if tag.startswith("squat"):
            q_rest = float(rest[model.O_KNEE_ANGLE_RAD])
            summary["fig20"][tag] = {"knee_stroke_deg": float(_deg(np.ptp(q))), "knee_min_deg": float(_deg(q.min())),
                                     "knee_max_deg": float(_deg(q.max())), "rest_knee_deg": float(_deg(q_rest)),
                                     "events": [e for e, _ in r.events]}
        else:
            def at(ts):
                return float(np.interp(ts, t, q))
            q10, q12, q20 = at(1.0), at(1.2), at(t[-1])
            summary["knee_passive_deg"] = float(_deg(abs(q12 - q10)))
            summary["knee_active_deg"] = float(_deg(abs(q20 - q12)))
            summary["knee_total_deg"] = float(_deg(np.ptp(q)))
            summary["delta_es_peak_mj"] = float(np.max(tables[tag]["delta_strain_energy_j"]) * 1e3)
            summary["delta_es_released_in_gap_mj"] = float(
                (np.interp(1.0, t, tables[tag]["delta_strain_energy_j"]) -
                 np.interp(1.2, t, tables[tag]["delta_strain_energy_j"])) * 1e3)
            summary["passive_gap_lifts_leg"] = bool(q12 < q10)
            summary["events"] = [e for e, _ in r.events]
    f20 = summary["fig20"]
    f20["payload_lowers_stance"] = bool(f20["squat_5g"]["rest_knee_deg"] > f20["squat_0g"]["rest_knee_deg"])
    f20["squat_still_works_5g"] = bool(f20["squat_5g"]["knee_stroke_deg"] > 0.5 * f20["squat_0g"]["knee_stroke_deg"])
    return StudyResult("figs20_21", summary, tables, quick=quick)


def draw_figs20_21(res: StudyResult) -> dict:
    summary, tables = res.summary, res.tables
    plt = pyplot()
    fig20, ax = plt.subplots(figsize=(6, 4))
    for tag in ("squat_0g", "squat_5g"):
        ax.plot(tables[tag]["t_s"], _deg(tables[tag]["knee_angle_rad"]), label=tag.replace("squat_", "payload "))
    ax.set_xlabel("t in cycle [s]")
    ax.set_ylabel("knee flexion [deg]")
    ax.set_title("Fig 20: squat, 1 Hz square")
    ax.legend()
    ax.grid(alpha=0.3)
    fig21, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    tb = tables["recovery"]
    axes[0].plot(tb["t_s"], tb["supply_top_v"] / 1e3, label="Phi_I")
    axes[0].plot(tb["t_s"], tb["supply_bottom_v"] / 1e3, label="Phi_II")
    axes[0].set_ylabel("[kV]")
    axes[0].legend()
    axes[1].plot(tb["t_s"], _deg(tb["knee_angle_rad"]))
    axes[1].set_ylabel("knee flexion [deg]")
    axes[1].set_title(f"passive {summary['knee_passive_deg']:.1f} deg, active {summary['knee_active_deg']:.1f} deg, "
                      f"total {summary['knee_total_deg']:.1f} deg")
    axes[2].plot(tb["t_s"], tb["delta_strain_energy_j"] * 1e3)
    axes[2].set_ylabel("Delta E_s [mJ]")
    axes[2].set_xlabel("t in cycle [s]")
    for a in axes:
        a.axvspan(1.0, 1.2, color="0.9")
        a.grid(alpha=0.3)
    return {"fig20": fig20, "fig21": fig21}


figs20_21 = Study("figs20_21", compute_figs20_21, draw_figs20_21)
