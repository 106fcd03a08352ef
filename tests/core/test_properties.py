"""Property tests over parameter ranges: the balance laws hold for any plausible actuator."""
import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as st

from sim_core import energetics, model
from sim_core.scene import load_scene
from sim_core.waveforms import square_pair

actuators = st.fixed_dictionaries({
    "geometry.rod_height_m": st.floats(0.010, 0.040),
    "geometry.prestretch": st.floats(2.0, 4.5),
    "geometry.outer_radius_m": st.floats(0.015, 0.030),
    "material.mu1_pa": st.floats(20e3, 100e3),
    "material.eta2_pa_s": st.floats(1e3, 4e5),
    "material.mu3_pa": st.floats(0.0, 1.5e5),
    "electrical.series_resistance_ohm": st.floats(5e6, 1e8),
    "load.mass_kg": st.floats(0.001, 0.05),
    "load.damping_n_s_per_m": st.floats(0.1, 100.0),
    "fidelity.capacitance": st.sampled_from(["constant", "deforming"]),
    "fidelity.force_model": st.sampled_from(["eq7", "virtual_work"]),
})


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(actuators, st.floats(500.0, 3500.0))
def test_energy_balances_close_for_any_actuator(overrides, amplitude):
    scene = load_scene("mass_dashpot", overrides)
    drive = square_pair(amplitude, 4.0)
    a = energetics.audit(scene, drive, duration_s=0.3, window_s=0.25, dt_s=2e-5)
    assert a.mechanical_closure_rel < 5e-3, a
    assert a.electrical_closure_rel < 5e-3, a


@settings(max_examples=40, deadline=None)
@given(actuators)
def test_rest_is_balanced_and_top_voltage_lifts(overrides):
    scene = load_scene("mass_dashpot", overrides)
    x = scene.x0
    assert abs(model.static_force(x, np.zeros(2), scene.P, scene.F, 0.0)) < 1e-9
    up = model.static_force(x, np.array([2000.0, 0.0]), scene.P, scene.F, 0.0)
    if "q_top_c" in scene.state_labels:  # the supply acts through the charge: put some on
        x = x.copy()
        x[scene.index("q_top_c")] = 1e-6
        up = model.static_force(x, np.zeros(2), scene.P, scene.F, 0.0)
    assert up > 0
