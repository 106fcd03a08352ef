"""First-law audits of both ports over a cycle (each closes to < 0.5 %), and the documented
electromechanical mismatch of the paper's constant-capacitance port."""
import pytest

from sim_core import energetics, runs
from sim_core.scene import load_scene
from sim_core.waveforms import reduced_duty_pair, sine_pair


@pytest.mark.parametrize("name,overrides,drive", [
    ("mass_dashpot", {}, None),
    ("mass_dashpot", {}, sine_pair(3000.0, 1.0)),
    ("mass_dashpot", {"load.damping_n_s_per_m": 100.0}, reduced_duty_pair(3000.0, 1.0, 0.2)),
    ("leg_energy_recovery", {}, None),
    ("payload", {}, None),
])
def test_both_ports_close(name, overrides, drive):
    scene = load_scene(name, overrides)
    drive = drive or scene.drive
    a = energetics.audit(scene, drive, duration_s=1.5 * drive.period_s)
    assert a.mechanical_closure_rel < 5e-3, a
    assert a.electrical_closure_rel < 5e-3, a
    assert a.w_load_j >= 0 and a.d_viscous_j >= 0 and a.d_maxwell_j >= 0
    assert a.d_resistive_j > 0 and a.d_leakage_j > 0
    # the paper's constant C converts no electrical energy, yet its stress does work: the gap is total
    assert a.w_conversion_j == 0.0
    assert a.mismatch_rel == pytest.approx(1.0)


def test_energy_consistent_port_has_no_mismatch():
    scene = load_scene("mass_dashpot", {"fidelity.capacitance": "deforming", "fidelity.force_model": "virtual_work"})
    a = energetics.audit(scene, duration_s=1.5)
    assert a.mechanical_closure_rel < 5e-3 and a.electrical_closure_rel < 5e-3
    assert abs(a.mismatch_rel) < 1e-6


def test_deforming_c_with_eq7_force_mismatch_is_one_minus_kappa():
    scene = load_scene("mass_dashpot", {"fidelity.capacitance": "deforming"})
    a = energetics.audit(scene, duration_s=1.5)
    # W_es = kappa * W_conv exactly (same stress, eq 7 force = kappa * virtual-work force)
    assert a.w_electrostatic_j == pytest.approx(a.kappa * a.w_conversion_j, rel=1e-6)


def test_audit_detects_a_broken_balance():
    """The audit can fail: dropping a term (the viscous loss) breaks the closure."""
    scene = load_scene("mass_dashpot")
    a = energetics.audit(scene, duration_s=1.5)
    broken = abs(a.mechanical_residual_j + a.d_viscous_j) / (abs(a.w_electrostatic_j) + 1e-30)
    assert broken > 5e-3


def test_cycle_energetics_definitions():
    scene = load_scene("mass_dashpot")
    run = runs.simulate(scene, "rk4", 1e-3, duration_s=5.0)
    e = energetics.cycle_energetics(run, scene.drive)
    assert e.w_out_j > 0 and e.e_in_j > e.w_out_j
    assert 0 < e.efficiency < 1
    assert e.p_out_w == pytest.approx(e.w_out_j / 1.0)
    assert e.passive_fraction == 0.0  # 50 % duty pair: no passive gap
    gap = reduced_duty_pair(3000.0, 1.0, 0.2)
    e2 = energetics.cycle_energetics(runs.simulate(scene, "rk4", 1e-3, duration_s=5.0, drive=gap), gap)
    assert 0 < e2.passive_fraction < 1 and e2.w_out_j < e.w_out_j


def test_batch_energetics_agree_with_the_offline_run():
    """The compiled batch reduction (kernels.run_batch) and energetics.cycle_energetics are two
    implementations of eqs 17-22; on the same scenario and grid they must agree."""
    scene = load_scene("mass_dashpot")
    gap = reduced_duty_pair(3000.0, 1.0, 0.3)
    res = runs.run_batch(scene, scene.P[None, :], [gap], "ros2", n_cycles=4, steps_per_cycle=1000)[0]
    from sim_core.kernels import BATCH_NAMES
    col = {n: res[k] for k, n in enumerate(BATCH_NAMES)}
    e = energetics.cycle_energetics(runs.simulate(scene, "ros2", 1e-3, duration_s=4.0, drive=gap), gap)
    assert col["w_out_j"] == pytest.approx(e.w_out_j, rel=1e-9)
    assert col["e_in_j"] == pytest.approx(e.e_in_j, rel=1e-9)
    assert col["e_in_recovery_j"] == pytest.approx(e.e_in_recovery_j, rel=1e-9)
    assert col["w_passive_j"] == pytest.approx(e.w_passive_j, rel=1e-9)
    assert col["stroke_pp_m"] == pytest.approx(e.stroke_pp_m, rel=1e-9)
    assert col["es_swing_j"] == pytest.approx(e.es_swing_j, rel=1e-9)
