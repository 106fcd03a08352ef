"""The paper's studies (sim_core.studies) in quick mode: the files and structure they claim, and
physically grounded checks on what they find (each can fail on a wrong model or a wrong study)."""
import csv
import json
import math

import numpy as np
import pytest

from sim_core import model, studies
from sim_core.scene import load_scene


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    return tmp_path_factory.mktemp("studies")


@pytest.fixture(scope="module")
def results(out):
    return studies.run_all(out, quick=True, progress=False)


def _csv(path):
    with open(path) as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array([[float(v) if v else np.nan for v in r] for r in rows[1:]])


def test_every_study_writes_png_csv_json(results, out):
    assert set(results) == set(studies.STUDIES)
    for name, res in results.items():
        pngs = [f for f in res.files if f.suffix == ".png"]
        csvs = [f for f in res.files if f.suffix == ".csv"]
        assert pngs and csvs, name
        for f in res.files:
            assert f.exists() and f.stat().st_size > 0, f
        data = json.loads((out / f"{name}.json").read_text())
        assert data["study"] == name and data["quick"] is True and data["wall_s"] > 0
        for f in csvs:
            header, body = _csv(f)
            assert len(header) == len(set(header)) and body.shape[0] > 0
            assert all(h == h.lower() and " " not in h for h in header), header  # labelled snake_case columns
    costs = json.loads((out / "costs.json").read_text())
    assert set(costs["wall_s"]) == set(studies.STUDIES)


def test_compute_returns_data_and_draw_makes_the_figures(tmp_path):
    """A study's compute step writes nothing; its draw step makes the figures from the result alone."""
    study = studies.STUDIES["fig18"]
    res = study.compute(quick=True, progress=False)
    assert res.files == [] and res.tables["duty"]["w_out_j"].size > 1
    figs = study.draw(res)
    assert set(figs) == {"fig18"} and figs["fig18"].axes
    studies.write(res, figs, tmp_path, 0.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig18.json", "fig18.png", "fig18_duty.csv"]
    assert studies.fig18(None, quick=True, progress=False).summary == res.summary  # no out_dir: data only


def test_study_aliases():
    assert studies.resolve("fig13") == "figs12_15"
    assert studies.resolve("fig21") == "figs20_21"
    with pytest.raises(KeyError):
        studies.resolve("fig99")


# ------------------------------------------------------------------------------ Fig 5, Fig 6

def test_fig5_single_cone(results):
    s = results["fig5"].summary
    el = results["fig5"].tables["elastic"]
    f = el["force_eq7_n"]
    assert f[0] == pytest.approx(0.0, abs=1e-12)  # flat cone: sin(theta) = 0, no axial force
    assert np.all(np.diff(f) > 0)  # a stretched membrane resists more the further it is pushed
    assert s["linearity_max_residual_fraction"] < 0.05  # the paper: 'close to a linear relationship'
    # eq 7 takes the stress at r = a, virtual work at the mean radius: ratio exactly (a+b)/(2a) = 2.5
    np.testing.assert_allclose(el["force_virtual_work_n"][1:] / f[1:], 2.5, rtol=1e-9)
    # the viscous branches only dissipate over a closed loop; at 0.01 mm/s their stresses are ~1e-4 of the
    # elastic stress (eta2 lam_dot/lam ~ 60 Pa, Maxwell ~ 4 mu3 (eta1/mu3) lam_dot/lam ~ 100 Pa vs ~1 MPa)
    assert 0 < s["hysteresis_loop_work_j"] < 2e-3 * s["loading_work_j"]
    assert s["max_displacement_mm"] == -20.0


def test_fig6_optimal_rod_height_inside_range(results):
    s = results["fig6"].summary
    work = results["fig6"].tables["work"]
    L = work["rod_height_mm"]
    assert L.min() == pytest.approx(10.0) and L.max() == pytest.approx(40.0)
    assert L.min() + 2 < s["optimal_rod_height_mm"] < L.max() - 2  # an interior optimum, not a range end
    assert s["w_max_at_optimum_mj"] * 1e-3 >= work["w_max_j"].max() * (1 - 1e-9)  # refinement never loses
    assert s["all_balanced_inside_range"]
    # the force-stroke curves are nearly straight: W = int F dd close to the triangle F0 d_max / 2
    for c in s["curves"].values():
        ratio = c["w_max_mj"] * 1e-3 / (c["blocked_force_n"] * c["free_stroke_mm"] * 1e-3)
        assert 0.4 < ratio < 0.6
    # paper: higher rod, larger force, shorter stroke
    c = s["curves"]
    assert c["L20mm"]["blocked_force_n"] < c["L25mm"]["blocked_force_n"] < c["L30mm"]["blocked_force_n"]
    assert c["L30mm"]["free_stroke_mm"] < c["L20mm"]["free_stroke_mm"]


def test_fig6_work_scales_with_field_squared():
    """At small actuation the output work goes as (eps E^2)^2: halving E divides W by about 16."""
    a = studies.fig6(None, quick=True, progress=False, field_v_per_m=40e6).summary["w_max_at_optimum_mj"]
    b = studies.fig6(None, quick=True, progress=False, field_v_per_m=20e6).summary["w_max_at_optimum_mj"]
    assert 12 < a / b < 20


# ------------------------------------------------------------------------------ Figs 7, 8, 9

def test_fig7_stroke_vs_voltage_and_frequency(results):
    amp = results["fig7"].tables["vs_amplitude"]
    fr = results["fig7"].tables["vs_frequency"]
    s = results["fig7"].summary
    A = amp["amplitude_v"]
    sq = amp["stroke_pp_m_square"]
    assert np.all(np.diff(sq) > 0)
    j1, j2 = int(np.argmin(abs(A - 1000))), int(np.argmin(abs(A - 2000)))
    assert 3.5 < sq[j2] / sq[j1] < 4.8  # electrostatic pressure ~ V^2 at small strain
    assert s["square_exceeds_sine_everywhere"] and s["stroke_decreases_with_frequency"]
    assert fr["stroke_pp_m_square"][-1] < 0.2 * fr["stroke_pp_m_square"][0]  # VHB viscosity: small at 10 Hz


def test_fig8_overdamped_and_current_peaks(results):
    s = results["fig8"].summary
    scene = load_scene("bare")
    assert s["overshoot_square_mm"] < 1e-3  # paper: 'clearly an overdamped system'
    # a square edge puts the full supply across R_s: i = Phi / R_s
    assert s["peak_current_a"]["square"] == pytest.approx(3000.0 / scene.P[model.P_RS], rel=1e-3)
    # the half-wave sine charges C at dPhi/dt <= 2 pi f Phi (+ leakage): peak close to 2 pi f C Phi
    i_sine = 2 * math.pi * 0.25 * scene.P[model.P_C0] * 3000.0
    assert s["peak_current_a"]["sine_half_wave"] == pytest.approx(i_sine, rel=0.1)
    assert s["peak_current_ratio_square_to_sine"] > 10


def test_fig9_leakage_floor_and_time_constant(results):
    s = results["fig9"].summary
    assert s["current_positive_after_charge"]
    # after 2 s (60 time constants) the supply current is the leakage current of eqs 15-16
    assert s["steady_current_after_charge_a"] == pytest.approx(s["leakage_current_model_a"], rel=1e-2)
    assert s["tau_fit_ms"] == pytest.approx(s["rs_times_c_ms"], rel=0.1)
    assert s["tau_fit_ms"] < s["rs_times_c_ms"]  # leakage conducts in parallel: faster, never slower


# ------------------------------------------------------------------------------ Fig 10

def test_fig10_payload(results):
    pos = results["fig10"].tables["positions"]
    s = results["fig10"].summary
    bal = pos["balance_m"]
    assert np.all(np.diff(bal) < 0)  # heavier, lower
    assert np.all(pos["top_m"] > bal) and np.all(pos["bottom_m"] < bal)
    drop = bal[0] - bal
    np.testing.assert_allclose(drop[1:] / pos["payload_kg"][1:], drop[-1] / pos["payload_kg"][-1], rtol=0.05)
    assert abs(s["payload_total_stroke_change_percent_0_to_40g"]) < 5  # 'approximately unchanged'
    assert s["upstroke_shrinks_downstroke_grows"]


# ------------------------------------------------------------------------------ Figs 12-15

def test_figs12_15_structure_and_physics(results):
    r = results["figs12_15"]
    s = r.summary
    nf, nc = len(s["grid"]["frequency_hz"]), len(s["grid"]["damping_n_s_per_m"])
    for w in ("square", "sine"):
        assert s[w]["all_stable"]
        for key in ("power_w", "stroke_pp_m", "efficiency"):
            tab = r.tables[f"{key}_{w}"]
            arr = np.array([tab[k] for k in tab if k.startswith("f_")])
            assert arr.shape == (nf, nc)
            assert np.all(np.isfinite(arr)) and np.all(arr > 0)
        eta = np.array([v for k, v in r.tables[f"efficiency_{w}"].items() if k.startswith("f_")])
        assert np.all(eta < 0.5)  # far below 1: the capacitor's CV^2 per charge dominates E_in
        pf = np.asarray(s[w]["peak_power_frequency_hz"])
        assert np.all(np.diff(pf) <= 1e-9)  # the more damping, the lower the best frequency
        assert 0.1 <= pf.min() and pf.max() <= 10
        stroke = np.array([v for k, v in r.tables[f"stroke_pp_m_{w}"].items() if k.startswith("f_")])
        assert np.all(np.diff(stroke, axis=0) < 0)  # stroke falls with frequency at every c
        assert np.all(np.diff(stroke, axis=1) < 0)  # and with damping at every f
    assert s["square_power_exceeds_sine_everywhere"]
    assert 0.1 < s["square"]["optimal_damping_1hz_ns_per_m"] < 100  # an interior optimum
    assert s["settle_check"]["w_out_rel_change"] < 5e-3  # the reported cycle is in steady state


def test_figs12_15_power_matches_direct_simulation():
    """The compiled batch's W_out equals the time-series W_out of the same scenario (eq 17)."""
    from sim_core import runs
    from sim_core.energetics import cycle_energetics
    from sim_core.waveforms import square_pair

    scene = load_scene("mass_dashpot", {"load.damping_n_s_per_m": 20.0})
    w = square_pair(3000.0, 2.0)
    row = studies.batch_grid(scene, [({}, w)], quick=True)[0]
    n = studies.cycles_for(2.0, quick=True)
    run = runs.simulate(scene, studies.SOLVER, 1.0 / (2.0 * studies.steps_for(2.0, True)), n / 2.0, drive=w)
    ce = cycle_energetics(run, w)
    assert row[studies.col("w_out_j")] == pytest.approx(ce.w_out_j, rel=1e-3)
    assert row[studies.col("stroke_pp_m")] == pytest.approx(ce.stroke_pp_m, rel=1e-3)


# ------------------------------------------------------------------------------ Figs 16, 18, 20-21

def test_fig16_strain_energy(results):
    s = results["fig16"].summary
    for w in ("square", "sine"):
        assert s[w]["ek_swing_mj"] < 1e-2 * s[w]["es_swing_mj"]
        # E_s is symmetric in d about the balance, so its minimum sits near d = 0
        assert abs(s[w]["es_min_at_stroke_mm"]) < 0.1 * s[w]["stroke_pp_mm"]


def test_fig18_duty_ratio(results):
    tab = results["fig18"].tables["duty"]
    s = results["fig18"].summary
    assert tab["duty_ratio"][0] == pytest.approx(0.5) and tab["duty_ratio"][-1] == pytest.approx(0.2)
    assert tab["w_passive_j"][0] == 0.0  # DR 0.5 leaves no passive gap
    assert np.all(tab["w_passive_j"][1:] > 0)
    assert np.all(tab["w_passive_j"] <= tab["w_out_j"])
    assert s["work_falls_as_dr_falls"]
    assert 0.1 < s["passive_work_fraction_dr0p2"] < 0.5


def test_figs20_21_leg(results):
    s = results["figs20_21"].summary
    assert s["passive_gap_lifts_leg"]
    # the extremes of the cycle sit at the switching instants: total = passive + active
    assert s["knee_total_deg"] == pytest.approx(s["knee_passive_deg"] + s["knee_active_deg"], abs=0.5)
    assert s["delta_es_released_in_gap_mj"] > 0  # the gap is powered by released strain energy
    assert s["fig20"]["payload_lowers_stance"] and s["fig20"]["squat_still_works_5g"]
    assert not s["events"]


# ------------------------------------------------------------------------------ CLI

def test_cli_study_and_simulate(tmp_path, capsys):
    from dcdea_ros.cli import main

    assert main(["study", "fig6", "--quick", "--out", str(tmp_path), "--no-progress"]) == 0
    assert (tmp_path / "fig6.png").exists() and (tmp_path / "fig6_work.csv").exists()
    csv_leg = tmp_path / "leg.csv"
    assert main(["simulate", "--scene", "leg_squat", "--duration-s", "0.2", "--dt-s", "1e-3",
                 "--set", "load.mass_kg=0.005", "--csv", str(csv_leg)]) == 0
    header, body = _csv(csv_leg)
    for col in ("t_s", "stroke_m", "velocity_m_per_s", "voltage_top_v", "voltage_bottom_v", "current_top_a",
                "current_bottom_a", "strain_energy_j", "knee_angle_rad"):
        assert col in header
    assert body.shape == (201, len(header))
    np.testing.assert_allclose(body[:, header.index("t_s")], np.arange(201) * 1e-3, atol=1e-12)
    csv_bare = tmp_path / "bare.csv"
    assert main(["simulate", "--scene", "bare", "--duration-s", "0.05", "--csv", str(csv_bare)]) == 0
    assert "knee_angle_rad" not in _csv(csv_bare)[0]
    capsys.readouterr()
    assert main(["simulate", "--scene", "bare", "--duration-s", "0.1", "--set", "material.mu1_pa=-5"]) != 0
    assert "material.mu1_pa" in capsys.readouterr().err
    assert main(["simulate", "--scene", "bare", "--duration-s", "0.1", "--set", "geometry.bogus=1"]) != 0
    assert "geometry.bogus" in capsys.readouterr().err
    assert main(["simulate", "--scene", "no_such_scene", "--duration-s", "0.1"]) != 0
    assert "no_such_scene" in capsys.readouterr().err
