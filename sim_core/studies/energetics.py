"""The device as a generator of load work (section 4): power, stroke and efficiency over
frequency x damping (Figs 12-15), strain energy over a cycle (Fig 16), reduced duty (Fig 18)."""
from __future__ import annotations

import numpy as np

from ..energetics import cycle_energetics
from ..scene import load_scene
from ..waveforms import reduced_duty_pair, square_pair
from .common import (AMPLITUDE_V, Study, StudyResult, batch_grid, col, cycles_for, parabolic_peak, progress_bar, pyplot,
                     simulate, sine, stroke_and_panel)

__all__ = ["figs12_15", "fig16", "fig18", "compute_figs12_15", "draw_figs12_15", "compute_fig16", "draw_fig16",
           "compute_fig18", "draw_fig18"]

DAMPING = "load.damping_n_s_per_m"
_GRID_TABLES = (("p", "power_w"), ("s", "stroke_pp_m"), ("eta", "efficiency"))


# ------------------------------------------------------------ Figs 12-15: energetics over (f, c)

def compute_figs12_15(quick: bool = False, progress: bool = True) -> StudyResult:
    """Power (Fig 12), stroke (Fig 14), efficiency (Fig 15) over f = 0.1-10 Hz x c = 0.1-100
    N s/m (log-spaced), square and half-wave sine, M = 10 g (mass_dashpot scene), and power vs c
    at 1 Hz (Fig 13). Peak-power frequency per c refined by a parabola in log f; optimal c at
    1 Hz by a parabola in log c over the fine 1 Hz sweep. Efficiency = W_out / E_in without
    recovery (eq 20)."""
    scene = load_scene("mass_dashpot")
    freqs = np.logspace(-1, 1, 5 if quick else 13)
    cs = np.logspace(-1, 2, 4 if quick else 13)
    c_fine = np.logspace(-1, 2, 13 if quick else 31)
    waves = {"square": lambda f: square_pair(AMPLITUDE_V, f), "sine": lambda f: sine(f)}
    iw, ie, istr = col("w_out_j"), col("e_in_j"), col("stroke_pp_m")
    grids = {}
    tables = {}
    summary = {"grid": {"frequency_hz": freqs, "damping_n_s_per_m": cs}, "mass_kg": scene.params.load.mass_kg,
               "sine_mode": "half_wave"}
    items = [(wname, f) for wname in waves for f in freqs]
    for wname in waves:
        grids[wname] = {"p": np.empty((len(cs), len(freqs))), "s": np.empty((len(cs), len(freqs))),
                        "eta": np.empty((len(cs), len(freqs))), "stable": np.empty((len(cs), len(freqs))),
                        "eta_rec": np.empty((len(cs), len(freqs)))}
    for wname, f in progress_bar(items, "figs12-15 (f, waveform)", progress):
        j = int(np.flatnonzero(freqs == f)[0])
        R = batch_grid(scene, [({DAMPING: float(c)}, waves[wname](f)) for c in cs], quick)
        g = grids[wname]
        g["p"][:, j] = R[:, iw] * f
        g["s"][:, j] = R[:, istr]
        g["eta"][:, j] = R[:, iw] / R[:, ie]
        g["stable"][:, j] = R[:, col("stable")]
        g["eta_rec"][:, j] = R[:, iw] / R[:, col("e_in_recovery_j")]
    fine = {}
    waves_1hz = {**waves, "sine_offset": lambda f: sine(f, "offset")}
    for wname in progress_bar(list(waves_1hz), "fig13 (c at 1 Hz)", progress):
        R = batch_grid(scene, [({DAMPING: float(c)}, waves_1hz[wname](1.0)) for c in c_fine], quick)
        fine[wname] = {"p": R[:, iw], "eta": R[:, iw] / R[:, ie], "s": R[:, istr],
                       "es_swing": R[:, col("es_swing_j")], "ek_swing": R[:, col("ek_swing_j")]}
    lf = np.log10(freqs)
    lc = np.log10(c_fine)
    for wname, g in grids.items():
        peak_f = np.array([10 ** parabolic_peak(lf, g["p"][k])[0] for k in range(len(cs))])
        lc_opt, p_opt = parabolic_peak(lc, fine[wname]["p"])
        ke = np.unravel_index(int(np.nanargmax(g["eta"])), g["eta"].shape)
        kp = np.unravel_index(int(np.nanargmax(g["p"])), g["p"].shape)
        summary[wname] = {
            "max_power_mw": float(np.nanmax(g["p"]) * 1e3),
            "max_power_at": {"f_hz": float(freqs[kp[1]]), "c_ns_per_m": float(cs[kp[0]])},
            "max_power_1hz_mw": float(p_opt * 1e3),
            "optimal_damping_1hz_ns_per_m": float(10 ** lc_opt),
            "peak_power_frequency_hz": peak_f,
            "peak_power_frequency_hz_range": [float(peak_f.min()), float(peak_f.max())],
            "max_efficiency_percent": float(np.nanmax(g["eta"]) * 100),
            "max_efficiency_at": {"f_hz": float(freqs[ke[1]]), "c_ns_per_m": float(cs[ke[0]])},
            "stroke_ratio_10hz_to_0p1hz_at_min_c": float(g["s"][0, -1] / g["s"][0, 0]),
            # eq 18 with recovery (net Phi_in i): a square supply sits at 0 V while its membrane discharges, so
            # it recovers nothing under this accounting; the sine supply takes charge back while it falls
            "max_efficiency_recovery_percent": float(np.nanmax(g["eta_rec"]) * 100),
            "all_stable": bool(np.all(g["stable"] == 1.0)),
        }
        for key, tname in _GRID_TABLES:
            tab = {"damping_n_s_per_m": cs}
            for jf, f in enumerate(freqs):
                tab[f"f_{f:.4g}hz"] = g[key][:, jf]
            tables[f"{tname}_{wname}"] = tab
    tables["power_vs_c_1hz"] = {"damping_n_s_per_m": c_fine,
                                **{f"power_w_{w}": fine[w]["p"] for w in fine},
                                **{f"efficiency_{w}": fine[w]["eta"] for w in fine},
                                **{f"stroke_pp_m_{w}": fine[w]["s"] for w in fine}}
    summary["power_ratio_square_to_sine_1hz"] = summary["square"]["max_power_1hz_mw"] / summary["sine"][
        "max_power_1hz_mw"]
    lc_off, p_off = parabolic_peak(lc, fine["sine_offset"]["p"])
    summary["sine_offset_1hz"] = {"max_power_1hz_mw": p_off * 1e3, "optimal_damping_1hz_ns_per_m": 10 ** lc_off}
    summary["power_ratio_square_to_sine_offset_1hz"] = summary["square"]["max_power_1hz_mw"] / (p_off * 1e3)
    summary["fine_1hz_c_grid_n_s_per_m"] = c_fine
    both = summary["square"]["peak_power_frequency_hz_range"] + summary["sine"]["peak_power_frequency_hz_range"]
    summary["peak_power_frequency_hz_range"] = [min(both), max(both)]
    best = max(("square", "sine"), key=lambda w: summary[w]["max_efficiency_percent"])
    summary["max_efficiency_percent"] = summary[best]["max_efficiency_percent"]
    summary["max_efficiency_at"] = {**summary[best]["max_efficiency_at"], "waveform": best}
    summary["square_power_exceeds_sine_everywhere"] = bool(np.all(grids["square"]["p"] > grids["sine"]["p"]))
    # the settle check: W_out at 1 Hz, c = 10 from MIN_CYCLES+2 vs 4x the cycles
    chk = [batch_grid(scene, [({}, square_pair(AMPLITUDE_V, 1.0))], quick, settle_s=0.0, min_cycles=n)[0, iw]
           for n in (cycles_for(1.0, quick), 4 * cycles_for(1.0, quick))]
    summary["settle_check"] = {"cycles": [cycles_for(1.0, quick), 4 * cycles_for(1.0, quick)],
                               "w_out_rel_change": float(abs(chk[1] - chk[0]) / chk[1])}
    return StudyResult("figs12_15", summary, tables, quick=quick)


def _grid(tab: dict) -> np.ndarray:
    """(c, f) array back from a table with one f_<f>hz column per frequency."""
    return np.column_stack([tab[k] for k in tab if k.startswith("f_")])


def draw_figs12_15(res: StudyResult) -> dict:
    s, tables = res.summary, res.tables
    freqs, cs = np.asarray(s["grid"]["frequency_hz"]), np.asarray(s["grid"]["damping_n_s_per_m"])
    plt = pyplot()
    figs = {}
    for tname, label, fname, scale in (("power_w", "P_out [mW]", "fig12", 1e3),
                                       ("stroke_pp_m", "stroke p-p [mm]", "fig14", 1e3),
                                       ("efficiency", "efficiency [%]", "fig15", 100.0)):
        fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
        for ax, wname in zip(axes, ("square", "sine")):
            cf = ax.contourf(freqs, cs, _grid(tables[f"{tname}_{wname}"]) * scale, levels=20)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("frequency [Hz]")
            ax.set_title(f"{fname}: {wname}")
            fig.colorbar(cf, ax=ax, label=label)
            if tname == "power_w":
                ax.plot(s[wname]["peak_power_frequency_hz"], cs, "r.-", label="peak-power f")
                ax.legend(loc="lower left")
        axes[0].set_ylabel("c [N s/m]")
        figs[fname] = fig
    fine = tables["power_vs_c_1hz"]
    fig, ax = plt.subplots(figsize=(6, 4))
    for key in fine:
        if key.startswith("power_w_"):
            ax.semilogx(fine["damping_n_s_per_m"], fine[key] * 1e3, "o-", ms=3, label=key[len("power_w_"):])
    ax.set_xlabel("c [N s/m]")
    ax.set_ylabel("P_out [mW]")
    ax.set_title("Fig 13: f = 1 Hz")
    ax.legend()
    ax.grid(alpha=0.3)
    figs["fig13"] = fig
    return figs


# --------------------------------------------------------------------- Fig 16: strain energy

def compute_fig16(quick: bool = False, progress: bool = True) -> StudyResult:
    """Strain energy (eqs 22-24, Ogden exponents) and displacement over one cycle at f = 1 Hz,
    c = 10 N s/m, M = 10 g, square and sine, after the settling cycles."""
    scene = load_scene("mass_dashpot", {DAMPING: 10.0})
    n = cycles_for(1.0, quick)
    tables = {}
    summary = {}
    for name, w in progress_bar([("square", square_pair(AMPLITUDE_V, 1.0)), ("sine", sine(1.0))], "fig16", progress):
        r = simulate(scene, n / w.frequency_hz, w, quick)
        ce = cycle_energetics(r, w)
        m = r.last_cycle(1.0)
        t = r.t_s[m]
        tables[name] = {"t_s": t - t[0], "stroke_m": r["stroke_m"][m], "strain_energy_j": r["strain_energy_j"][m],
                        "kinetic_energy_j": r["kinetic_energy_j"][m]}
        summary[name] = {"es_swing_mj": ce.es_swing_j * 1e3, "ek_swing_mj": ce.ek_swing_j * 1e3,
                         "kinetic_to_strain_swing_ratio": ce.ek_swing_j / ce.es_swing_j,
                         "stroke_pp_mm": ce.stroke_pp_m * 1e3, "p_out_mw": ce.p_out_w * 1e3,
                         "es_min_at_stroke_mm": float(r["stroke_m"][m][np.argmin(r["strain_energy_j"][m])] * 1e3)}
    summary["kinetic_to_strain_swing_ratio"] = summary["square"]["kinetic_to_strain_swing_ratio"]
    return StudyResult("fig16", summary, tables, quick=quick)


def draw_fig16(res: StudyResult) -> dict:
    return {"fig16": stroke_and_panel(res.tables, ("square", "sine"), "Fig 16: {}, 1 Hz, c = 10 N s/m",
                                      "strain_energy_j", 1e3, "E_s [mJ]", "t in cycle [s]", sharex=True)}


# -------------------------------------------------------------------- Fig 18: reduced duty

def compute_fig18(quick: bool = False, progress: bool = True) -> StudyResult:
    """Share of the cycle's load work done while both membranes are off, and the total work, vs
    duty ratio 0.5 -> 0.2 (``reduced_duty_pair``), f = 1 Hz, c = 10 N s/m, M = 10 g."""
    scene = load_scene("mass_dashpot", {DAMPING: 10.0})
    drs = np.round(np.arange(0.5, 0.2 - 1e-9, -0.1 if quick else -0.025), 4)
    R = None
    for _ in progress_bar([0], "fig18", progress):
        R = batch_grid(scene, [({}, reduced_duty_pair(AMPLITUDE_V, 1.0, dr)) for dr in drs], quick)
    w_out = R[:, col("w_out_j")]
    w_pass = R[:, col("w_passive_j")]
    frac = w_pass / w_out
    j2 = int(np.argmin(np.abs(drs - 0.2)))
    summary = {
        "passive_work_fraction_dr0p2": float(frac[j2]),
        "total_work_dr0p5_mj": float(w_out[0] * 1e3),
        "total_work_dr0p2_mj": float(w_out[j2] * 1e3),
        "fraction_grows_as_dr_falls": bool(np.all(np.diff(frac) > 0)),
        "work_falls_as_dr_falls": bool(np.all(np.diff(w_out) < 0)),
        "efficiency_percent": {f"dr{dr:g}": float(w / e * 100) for dr, w, e in zip(drs, w_out, R[:, col("e_in_j")])},
    }
    tables = {"duty": {"duty_ratio": drs, "w_out_j": w_out, "w_passive_j": w_pass, "passive_fraction": frac,
                       "e_in_j": R[:, col("e_in_j")]}}
    return StudyResult("fig18", summary, tables, quick=quick)


def draw_fig18(res: StudyResult) -> dict:
    tb = res.tables["duty"]
    plt = pyplot()
    fig, a1 = plt.subplots(figsize=(6, 4))
    a1.plot(tb["duty_ratio"], tb["passive_fraction"] * 100, "b-o", ms=3)
    a1.set_xlabel("duty ratio")
    a1.set_ylabel("passive share of W_out [%]", color="b")
    a1.invert_xaxis()
    a2 = a1.twinx()
    a2.plot(tb["duty_ratio"], tb["w_out_j"] * 1e3, "r-s", ms=3)
    a2.set_ylabel("W_out per cycle [mJ]", color="r")
    a1.set_title("Fig 18: f = 1 Hz, c = 10 N s/m")
    a1.grid(alpha=0.3)
    return {"fig18": fig}


figs12_15 = Study("figs12_15", compute_figs12_15, draw_figs12_15)
fig16 = Study("fig16", compute_fig16, draw_fig16)
fig18 = Study("fig18", compute_fig18, draw_fig18)
