"""Quasi-static mechanics of the cones: Fig 5 (one cone's force-displacement) and Fig 6 (work
against rod height)."""
from __future__ import annotations

import math

import numpy as np
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq, minimize_scalar

from .. import model
from ..scenarios import variant
from ..scene import Scene, load_scene
from .common import Study, StudyResult, progress_bar, pyplot

__all__ = ["fig5", "fig6", "compute_fig5", "draw_fig5", "compute_fig6", "draw_fig6"]


# ------------------------------------------------------------------------------- Fig 5: one cone

def _single_cone_P(scene: Scene) -> np.ndarray:
    """Packed parameters for ONE cone loaded from flat: L/2 = 0, so the cone height z = d. The
    one packed edit left in the studies: L = 0 is outside the double cone's schema range
    (geometry.rod_height_m >= 1 mm), and a single cone is not a scene."""
    P = scene.P.copy()
    P[model.P_L] = 0.0
    return P


def compute_fig5(quick: bool = False, progress: bool = True) -> StudyResult:
    """Single cone force-displacement (Fig 5): one membrane pushed out of plane by 20 mm at
    0.01 mm/s, then released at the same speed, with no voltage.

    One cone from flat: the rod-height offset of the double cone does not exist, so L = 0 and
    the disk displacement d is the cone height z (eq 1 with L/2 = 0: lambda1 = lambda_p
    sqrt(d^2 + (b-a)^2)/(b-a)). The force is the top membrane's eq (7) force (downward, reported
    as a positive magnitude); the paper plots the downward displacement as negative, so the
    CSV/plot carry ``displacement_mm = -z``. Curves: elastic (Ogden only, the branch the paper fitted
    to Fig 5), and the full three-branch material along the prescribed path (Maxwell state from
    the model's own eq 10 rate, viscous term at 0.01 mm/s), eq 7 (r_eff = a) and, for
    reference, the virtual-work force (r_eff = (a+b)/2)."""
    scene = load_scene("bare")
    P = _single_cone_P(scene)
    F = scene.F
    speed = 1e-5  # 0.01 mm/s
    z_max = 0.020
    n = 201 if quick else 401
    z = np.linspace(0.0, z_max, n)
    u0 = np.zeros(2)
    w_ring = P[model.P_B] - P[model.P_A]

    def stretch(d):
        return P[model.P_LAM_P] * math.hypot(d, w_ring) / w_ring

    def state(sc: Scene, d, v=0.0, xi=None):
        """A state of ``sc``'s layout at stroke d, velocity v, top Maxwell stretch xi (relaxed)."""
        x = np.zeros(sc.n_states)
        x[sc.F[model.F_I_D]] = d
        x[sc.F[model.F_I_V]] = v
        lam = stretch(d)
        for k, value in ((model.F_I_XI_TOP, lam if xi is None else xi), (model.F_I_XI_BOTTOM, lam)):
            if sc.F[k] >= 0:
                x[sc.F[k]] = value
        return x

    def force_top(x, Pv, Fv):
        return -model.membrane(0, x, u0, Pv, Fv, x[Fv[model.F_I_V]])[0]  # membrane pulls the disk down

    elastic_scene = variant(scene, {"fidelity.material": "elastic"})
    P_vw = _single_cone_P(variant(scene, {"fidelity.force_model": "virtual_work"}))
    elastic = np.array([force_top(state(elastic_scene, d), P, elastic_scene.F) for d in z])
    elastic_vw = np.array([force_top(state(elastic_scene, d), P_vw, elastic_scene.F) for d in z])

    # full material along the prescribed path: out at +speed, back at -speed
    t_out = z_max / speed
    dx = np.empty(scene.n_states)
    i_xi = F[model.F_I_XI_TOP]

    def xi_rate(t, y):
        d, v = (speed * t, speed) if t <= t_out else (z_max - speed * (t - t_out), -speed)
        x = state(scene, max(d, 0.0), v, y[0])
        model.rhs(x, u0, P, F, dx)
        return [dx[i_xi]]

    t_eval = np.concatenate([z / speed, t_out + (z_max - z[::-1])[1:] / speed])
    t_eval[-1] = 2 * t_out
    sol = solve_ivp(xi_rate, (0.0, 2 * t_out), [P[model.P_LAM_P]], method="LSODA", t_eval=t_eval,
                    rtol=1e-8, atol=1e-10, max_step=5.0)
    d_path = np.where(sol.t <= t_out, speed * sol.t, z_max - speed * (sol.t - t_out))
    v_path = np.where(sol.t <= t_out, speed, -speed)
    full = np.array([force_top(state(scene, max(d, 0.0), v, xi), P, F)
                     for d, v, xi in zip(d_path, v_path, sol.y[0])])
    loading = sol.t <= t_out
    unloading = sol.t >= t_out  # both branches include the turning point
    hyst = float(np.trapezoid(full[loading], d_path[loading]) + np.trapezoid(full[unloading], d_path[unloading]))
    w_load = float(np.trapezoid(full[loading], d_path[loading]))
    slope = np.polyfit(z, elastic, 1)
    lin_resid = float(np.max(np.abs(np.polyval(slope, z) - elastic)) / np.max(elastic))
    summary = {
        "convention": "one cone from flat: L = 0, d = cone height z; displacement_mm = -z (paper's sign)",
        "max_displacement_mm": -z_max * 1e3,
        "force_at_20mm_elastic_eq7_n": float(elastic[-1]),
        "force_at_20mm_elastic_virtual_work_n": float(elastic_vw[-1]),
        "force_at_20mm_full_loading_n": float(full[loading][-1]),
        "secant_stiffness_n_per_m": float(elastic[-1] / z_max),
        "linearity_max_residual_fraction": lin_resid,
        "hysteresis_loop_work_j": hyst,
        "loading_work_j": w_load,
        "speed_mm_per_s": speed * 1e3,
    }
    tables = {
        "elastic": {"displacement_mm": -z * 1e3, "force_eq7_n": elastic, "force_virtual_work_n": elastic_vw},
        "full_path": {"t_s": sol.t, "displacement_mm": -d_path * 1e3, "force_n": full, "xi_top": sol.y[0]},
    }
    return StudyResult("fig5", summary, tables, quick=quick)


def draw_fig5(res: StudyResult) -> dict:
    el, fp = res.tables["elastic"], res.tables["full_path"]
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(el["displacement_mm"], el["force_eq7_n"], label="elastic, eq 7 (r = a)")
    ax.plot(el["displacement_mm"], el["force_virtual_work_n"], "--", label="elastic, virtual work (r = (a+b)/2)")
    ax.plot(fp["displacement_mm"], fp["force_n"], ":", label="three-branch, 0.01 mm/s out and back")
    ax.set_xlabel("displacement [mm]")
    ax.set_ylabel("force [N]")
    ax.set_title("Fig 5: single cone force-displacement")
    ax.legend()
    ax.grid(alpha=0.3)
    return {"fig5": fig}


# ------------------------------------------------------------------------ Fig 6: rod height sweep

def _force_at_field(scene: Scene, d: float, field_v_per_m: float) -> float:
    """Net upward quasi-static force on the rod with the TOP membrane at a fixed field [V/m]
    (its voltage follows its thickness, Phi = E H(d)) and the bottom one passive."""
    x = np.zeros(scene.n_states)
    x[scene.F[model.F_I_D]] = d
    u = np.zeros(2)
    H_top = model.membrane(0, x, u, scene.P, scene.F, 0.0)[5]
    u[0] = field_v_per_m * H_top
    return model.static_force(x, u, scene.P, scene.F, 0.0)


def _work_for_rod_height(scene: Scene, L: float, field_v_per_m: float, n_curve: int = 0):
    """W_max = int_0^d_max F_out dd (section 3.3) for rod height L; optionally the curve."""
    sc = variant(scene, {"geometry.rod_height_m": float(L)})
    f = lambda d: _force_at_field(sc, d, field_v_per_m)  # noqa: E731
    hi = 0.95 * 0.5 * L
    if f(hi) > 0:  # never balances inside the cone's range: report the range end (flagged)
        d_max, inside = hi, False
    else:
        d_max, inside = brentq(f, 0.0, hi, xtol=1e-12), True
    W = quad(f, 0.0, d_max, epsabs=1e-12, limit=200)[0]
    curve = None
    if n_curve:
        dd = np.linspace(0.0, d_max, n_curve)
        curve = (dd, np.array([f(d) for d in dd]))
    return W, d_max, f(0.0), inside, curve


def compute_fig6(quick: bool = False, progress: bool = True, field_v_per_m: float = 80e6) -> StudyResult:
    """W_max vs rod height L = 10-40 mm at a fixed 80 MV/m on one membrane (elastic, quasi-static,
    ideal electrical port: the ``quasi_static`` scene), and force-stroke curves for L = 20, 25, 30
    mm. F_out(d) is the net upward force on the rod at stroke d with the top membrane actuated (the
    blocked force at d = 0 down to zero at the free stroke d_max)."""
    scene = load_scene("quasi_static")
    Ls = np.arange(10e-3, 40e-3 + 1e-9, 2e-3 if quick else 0.5e-3)
    W = np.empty(len(Ls))
    dmax = np.empty(len(Ls))
    f0 = np.empty(len(Ls))
    inside = np.empty(len(Ls), dtype=bool)
    for j, L in enumerate(progress_bar(Ls, "fig6 L", progress)):
        W[j], dmax[j], f0[j], inside[j], _ = _work_for_rod_height(scene, L, field_v_per_m)
    j = int(np.argmax(W))
    lo, hi = Ls[max(j - 1, 0)], Ls[min(j + 1, len(Ls) - 1)]
    opt = minimize_scalar(lambda L: -_work_for_rod_height(scene, L, field_v_per_m)[0], bounds=(lo, hi),
                          method="bounded", options={"xatol": 1e-6})
    L_opt = float(opt.x)
    W_opt = float(-opt.fun)
    band = Ls[W >= 0.9 * W_opt]
    curves = {}
    for Lc in (20e-3, 25e-3, 30e-3):
        curves[Lc] = _work_for_rod_height(scene, Lc, field_v_per_m, n_curve=101)
    summary = {
        "field_v_per_m": field_v_per_m,
        "optimal_rod_height_mm": L_opt * 1e3,
        "w_max_at_optimum_mj": W_opt * 1e3,
        "optimal_height_to_radius_ratio": L_opt / scene.params.geometry.outer_radius_m,
        "rod_height_band_90pct_mm": [float(band.min() * 1e3), float(band.max() * 1e3)],
        "all_balanced_inside_range": bool(inside.all()),
        "curves": {f"L{int(round(Lc * 1e3))}mm": {"blocked_force_n": c[2], "free_stroke_mm": c[1] * 1e3,
                                                  "w_max_mj": c[0] * 1e3} for Lc, c in curves.items()},
    }
    tables = {
        "work": {"rod_height_mm": Ls * 1e3, "w_max_j": W, "free_stroke_m": dmax, "blocked_force_n": f0},
        "force_stroke": {},
    }
    for Lc, c in curves.items():
        tag = f"rod{int(round(Lc * 1e3))}mm"
        tables["force_stroke"][f"stroke_m_{tag}"] = c[4][0]
        tables["force_stroke"][f"force_n_{tag}"] = c[4][1]
    return StudyResult("fig6", summary, tables, quick=quick)


def draw_fig6(res: StudyResult) -> dict:
    s, work, fs = res.summary, res.tables["work"], res.tables["force_stroke"]
    L_opt_mm = s["optimal_rod_height_mm"]
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    a1.plot(work["rod_height_mm"], work["w_max_j"] * 1e3, "o-", ms=3)
    a1.axvline(L_opt_mm, color="k", ls=":", label=f"optimum {L_opt_mm:.1f} mm (paper 26)")
    a1.set_xlabel("rod height L [mm]")
    a1.set_ylabel("W_max [mJ]")
    a1.set_title(f"Fig 6a: one membrane at {s['field_v_per_m'] / 1e6:.0f} MV/m")
    a1.legend()
    for key in fs:
        if key.startswith("stroke_m_"):
            tag = key[len("stroke_m_"):]
            a2.plot(fs[key] * 1e3, fs[f"force_n_{tag}"], label=f"L = {tag[3:-2]} mm")
    a2.set_xlabel("stroke d [mm]")
    a2.set_ylabel("F_out [N]")
    a2.set_title("Fig 6b: force-stroke")
    a2.legend()
    for a in (a1, a2):
        a.grid(alpha=0.3)
    return {"fig6": fig}


fig5 = Study("fig5", compute_fig5, draw_fig5)
fig6 = Study("fig6", compute_fig6, draw_fig6)
