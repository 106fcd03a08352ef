"""The vertical device's characterisation (section 3.4): stroke against voltage and frequency
(Fig 7), time series and currents (Fig 8), the charging transient and leakage (Fig 9), payload
(Fig 10)."""
from __future__ import annotations

import numpy as np

from .. import model
from ..scenarios import variant
from ..scene import load_scene
from ..waveforms import Waveform, constant_pair, sine_pair, square_pair
from .common import (AMPLITUDE_V, Study, StudyResult, batch_grid, col, dt_for, progress_bar, pyplot, simulate, sine,
                     stroke_and_panel)

__all__ = ["fig7", "fig8", "fig9", "fig10", "compute_fig7", "draw_fig7", "compute_fig8", "draw_fig8",
           "compute_fig9", "draw_fig9", "compute_fig10", "draw_fig10"]


# ------------------------------------------------------------- Fig 7: stroke vs voltage, frequency

def _waves(kind: str, amplitude_v: float, f: float) -> Waveform:
    if kind == "square":
        return square_pair(amplitude_v, f)
    return sine_pair(amplitude_v, f, kind.split(":")[1])


def compute_fig7(quick: bool = False, progress: bool = True) -> StudyResult:
    """Peak-to-peak stroke of the bare (vertical, unloaded) DCDEA vs voltage amplitude at
    0.25 Hz and vs frequency at 3 kV; square and sine (half-wave; offset for comparison)."""
    scene = load_scene("bare")
    amps = np.arange(1.0e3 if quick else 0.5e3, 4.0e3 + 1, 1.0e3 if quick else 0.5e3)
    freqs = np.logspace(-1, 1, 5 if quick else 11)
    kinds = ["square", "sine:half_wave", "sine:offset"]
    ia = col("stroke_pp_m")
    amp_tab = {"amplitude_v": amps}
    freq_tab = {"frequency_hz": freqs}
    for kind in progress_bar(kinds, "fig7", progress):
        ra = batch_grid(scene, [({}, _waves(kind, A, 0.25)) for A in amps], quick)
        rf = batch_grid(scene, [({}, _waves(kind, AMPLITUDE_V, f)) for f in freqs], quick)
        tag = kind.replace("sine:", "sine_")
        amp_tab[f"stroke_pp_m_{tag}"] = ra[:, ia]
        freq_tab[f"stroke_pp_m_{tag}"] = rf[:, ia]
    j3 = int(np.argmin(np.abs(amps - 3000.0)))
    summary = {
        "stroke_pp_3kv_0p25hz_mm": {k.replace("stroke_pp_m_", ""): float(v[j3] * 1e3) for k, v in amp_tab.items()
                                    if k.startswith("stroke")},
        "square_exceeds_sine_everywhere": bool(np.all(amp_tab["stroke_pp_m_square"][1:] >
                                                      amp_tab["stroke_pp_m_sine_half_wave"][1:]) and
                                               np.all(freq_tab["stroke_pp_m_square"] >
                                                      freq_tab["stroke_pp_m_sine_half_wave"])),
        "stroke_ratio_10hz_to_0p1hz_square": float(freq_tab["stroke_pp_m_square"][-1] /
                                                   freq_tab["stroke_pp_m_square"][0]),
        "stroke_decreases_with_frequency": bool(np.all(np.diff(freq_tab["stroke_pp_m_square"]) < 0)),
    }
    return StudyResult("fig7", summary, {"vs_amplitude": amp_tab, "vs_frequency": freq_tab}, quick=quick)


def draw_fig7(res: StudyResult) -> dict:
    amp_tab, freq_tab = res.tables["vs_amplitude"], res.tables["vs_frequency"]
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for k in amp_tab:
        if k.startswith("stroke"):
            lab = k.replace("stroke_pp_m_", "")
            a1.plot(amp_tab["amplitude_v"] / 1e3, amp_tab[k] * 1e3, "o-", ms=3, label=lab)
            a2.semilogx(freq_tab["frequency_hz"], freq_tab[k] * 1e3, "o-", ms=3, label=lab)
    a1.set_xlabel("amplitude [kV]")
    a1.set_title("Fig 7a-b: f = 0.25 Hz")
    a2.set_xlabel("frequency [Hz]")
    a2.set_title("Fig 7c-d: 3 kV")
    for a in (a1, a2):
        a.set_ylabel("peak-to-peak stroke [mm]")
        a.grid(alpha=0.3)
        a.legend()
    return {"fig7": fig}


# -------------------------------------------------------------------- Fig 8: time series, current

def _overshoot(tb: dict) -> float:
    """How far the square-wave stroke exceeds its end-of-half-period value (0: overdamped)."""
    d = tb["stroke_m"]
    top = tb["supply_top_v"] > 0
    best = 0.0
    # each contiguous top-on segment: max minus the value at its end
    edges = np.flatnonzero(np.diff(top.astype(int)))
    starts = [0] + list(edges + 1)
    ends = list(edges + 1) + [len(d)]
    for s, e in zip(starts, ends):
        if e - s > 2 and top[s]:
            best = max(best, float(d[s:e].max() - d[e - 1]))
    return best


def compute_fig8(quick: bool = False, progress: bool = True) -> StudyResult:
    """Displacement and top-membrane current of the bare DCDEA at 3 kV, 0.25 Hz (the scene's
    drive), square and sine; the last two periods after 2 settling periods are shown."""
    scene = load_scene("bare")
    f = 0.25
    dt = dt_for(quick)
    n_per = 2 if quick else 4
    waves = {"square": square_pair(AMPLITUDE_V, f), "sine_half_wave": sine(f), "sine_offset": sine(f, "offset")}
    tables = {}
    peak = {}
    for name, w in progress_bar(list(waves.items()), "fig8", progress):
        r = simulate(scene, n_per / f, w, quick, record_every=max(1, int(round(1e-3 / dt))))
        m = r.t_s >= r.t_s[-1] - 2.0 / f - 1e-9
        last = r.last_cycle(1.0 / f)
        peak[name] = float(np.max(np.abs(r["current_top_a"][last])))
        tables[name] = {"t_s": r.t_s[m] - r.t_s[m][0], "supply_top_v": np.array([w.value(t)[0] for t in r.t_s[m]]),
                        "supply_bottom_v": np.array([w.value(t)[1] for t in r.t_s[m]]),
                        "stroke_m": r["stroke_m"][m], "current_top_a": r["current_top_a"][m],
                        "current_bottom_a": r["current_bottom_a"][m]}
    summary = {
        "peak_current_a": peak,
        "peak_current_ratio_square_to_sine": peak["square"] / peak["sine_half_wave"],
        "peak_current_ratio_square_to_sine_offset": peak["square"] / peak["sine_offset"],
        "stroke_pp_mm": {k: float(np.ptp(v["stroke_m"]) * 1e3) for k, v in tables.items()},
        "overshoot_square_mm": float(_overshoot(tables["square"]) * 1e3),
        "dt_s": dt,
    }
    return StudyResult("fig8", summary, tables, quick=quick)


def draw_fig8(res: StudyResult) -> dict:
    return {"fig8": stroke_and_panel(res.tables, ("square", "sine_half_wave"), "Fig 8: {}", "current_top_a", 1e6,
                                     "top current [uA]", "t [s]", sharex="col")}


# ----------------------------------------------------------------------------- Fig 9: leakage

def compute_fig9(quick: bool = False, progress: bool = True) -> StudyResult:
    """Charging current of the top membrane after a 3 kV step (the first on-half of the 0.25 Hz
    square: 2 s): the RC transient decays to the field-dependent leakage floor of eqs (15)-(16).
    The electrical time constant is fitted to the transient (log-linear, leakage subtracted)."""
    scene = load_scene("bare")
    dt = 2e-5 if not quick else 1e-4
    hold = 2.0
    r = simulate(scene, hold, constant_pair(AMPLITUDE_V, 0.0), quick, dt_s=dt,
                 record_every=max(1, int(round(1e-4 / dt))))
    t = r.t_s
    i = r["current_top_a"]
    i_leak = r["leakage_top_a"]
    floor = float(i[-1])
    electrical = scene.params.electrical
    rs_c = float(electrical.series_resistance_ohm * electrical.capacitance_f)
    win = (t > 0.2 * rs_c) & (t < 5.0 * rs_c) & (i - floor > 0)
    slope = np.polyfit(t[win], np.log(i[win] - floor), 1)[0]
    tau = -1.0 / slope
    summary = {
        "step_v": AMPLITUDE_V,
        "steady_current_after_charge_a": floor,
        "leakage_current_model_a": float(i_leak[-1]),
        "leakage_power_w": float(floor * AMPLITUDE_V),
        "field_after_charge_v_per_m": float(r["field_top_v_per_m"][-1]),
        "tau_fit_ms": tau * 1e3,
        "rs_times_c_ms": rs_c * 1e3,
        "rs_times_c_printed_0p9pf_ms": float(electrical.series_resistance_ohm * 0.9e-12 * 1e3),
        "current_positive_after_charge": bool(floor > 0),
    }
    keep = np.unique(np.concatenate([np.flatnonzero(t < 0.3), np.arange(0, len(t), 50)]))
    tables = {"charging": {"t_s": t[keep], "current_top_a": i[keep], "leakage_top_a": i_leak[keep],
                           "voltage_top_v": r["voltage_top_v"][keep]}}
    return StudyResult("fig9", summary, tables, quick=quick)


def draw_fig9(res: StudyResult) -> dict:
    tb = res.tables["charging"]
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.semilogy(tb["t_s"], np.abs(tb["current_top_a"]), label="supply current")
    ax.semilogy(tb["t_s"], tb["leakage_top_a"], "--", label="leakage (eqs 15-16)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("current [A]")
    ax.set_title(f"Fig 9: charging, tau = {res.summary['tau_fit_ms']:.1f} ms")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    return {"fig9": fig}


# -------------------------------------------------------------------------- Fig 10: payload

def compute_fig10(quick: bool = False, progress: bool = True) -> StudyResult:
    """Top, balance and bottom positions of the vertical DCDEA vs payload 0-40 g (payload scene,
    3 kV 0.25 Hz square). Balance = the passive static balance (each payload's rest state);
    top/bottom = max/min stroke over the last period in steady state."""
    masses = np.arange(0.0, 0.0401, 0.01 if quick else 0.005)
    base = load_scene("payload", {"load.mass_kg": float(masses[0])})
    w = base.drive
    rows = [({"load.mass_kg": float(mk)}, w) for mk in masses]
    R = None
    for _ in progress_bar([0], "fig10", progress):
        R = batch_grid(base, rows, quick)
    top = R[:, col("d_max_m")]
    bottom = R[:, col("d_min_m")]
    balance = np.array([variant(base, overrides).x0[base.F[model.F_I_D]] for overrides, _ in rows])
    total = top - bottom
    summary = {
        "drive": "square 3 kV 0.25 Hz",
        "total_stroke_mm": {f"{mk * 1e3:.0f}g": float(s * 1e3) for mk, s in zip(masses, total)},
        "balance_mm": {f"{mk * 1e3:.0f}g": float(b * 1e3) for mk, b in zip(masses, balance)},
        "payload_total_stroke_change_percent_0_to_40g": float((total[-1] - total[0]) / total[0] * 100.0),
        "balance_drop_0_to_40g_mm": float((balance[0] - balance[-1]) * 1e3),
        "upstroke_shrinks_downstroke_grows": bool(np.all(np.diff(top - balance) < 0) and
                                                  np.all(np.diff(balance - bottom) > 0)),
    }
    tables = {"positions": {"payload_kg": masses, "top_m": top, "balance_m": balance, "bottom_m": bottom,
                            "total_stroke_m": total}}
    return StudyResult("fig10", summary, tables, quick=quick)


def draw_fig10(res: StudyResult) -> dict:
    tb = res.tables["positions"]
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(tb["payload_kg"] * 1e3, tb["top_m"] * 1e3, "r-o", ms=3, label="top")
    ax.plot(tb["payload_kg"] * 1e3, tb["balance_m"] * 1e3, "k-o", ms=3, label="balance")
    ax.plot(tb["payload_kg"] * 1e3, tb["bottom_m"] * 1e3, "g-o", ms=3, label="bottom")
    ax.set_xlabel("payload [g]")
    ax.set_ylabel("position d [mm]")
    ax.set_title("Fig 10: positions vs payload (3 kV, 0.25 Hz)")
    ax.legend()
    ax.grid(alpha=0.3)
    return {"fig10": fig}


fig7 = Study("fig7", compute_fig7, draw_fig7)
fig8 = Study("fig8", compute_fig8, draw_fig8)
fig9 = Study("fig9", compute_fig9, draw_fig9)
fig10 = Study("fig10", compute_fig10, draw_fig10)
