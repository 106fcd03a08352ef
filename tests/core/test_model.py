"""Model oracles: symmetry, balance, incompressibility, limits, force vs stored energy (eqs 1-16)."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sim_core import energetics, model
from sim_core.scene import load_scene


def _state(scene, d=0.0, v=0.0, q=(0.0, 0.0), relaxed=True):
    x = scene.x0.copy()
    x[scene.index("d_m")] = d
    if "v_m_per_s" in scene.state_labels:
        x[scene.index("v_m_per_s")] = v
    if relaxed and "xi_top" in scene.state_labels:
        P = scene.P
        w = P[model.P_B] - P[model.P_A]
        for label, s in (("xi_top", 1.0), ("xi_bottom", -1.0)):
            x[scene.index(label)] = P[model.P_LAM_P] * math.hypot(0.5 * P[model.P_L] + s * d, w) / w
    if "q_top_c" in scene.state_labels:
        x[scene.index("q_top_c")], x[scene.index("q_bottom_c")] = q
    return x


def _y(scene, x, u=(0.0, 0.0)):
    y = np.empty(model.N_OUT)
    model.outputs(x, np.asarray(u, float), scene.P, scene.F, y)
    return dict(zip(model.OUT_NAMES, y))


@pytest.fixture(scope="module")
def bare():
    return load_scene("bare", {"load.gravity_on": False})


def test_symmetry_at_zero_stroke(bare):
    y = _y(bare, _state(bare, 0.0))
    assert y["stretch_top"] == pytest.approx(y["stretch_bottom"], rel=1e-15)
    assert abs(y["actuator_force_n"]) < 1e-12
    assert bare.x0[0] == pytest.approx(0.0, abs=1e-15)  # rest position without gravity


def test_stretch_at_rest_is_prestretch_times_slant(bare):
    P = bare.P
    w = P[model.P_B] - P[model.P_A]
    expected = P[model.P_LAM_P] * math.hypot(0.5 * P[model.P_L], w) / w  # eq (1) at d = 0
    assert _y(bare, _state(bare))["stretch_top"] == pytest.approx(expected, rel=1e-14)
    flat = load_scene("bare", {"geometry.rod_height_m": 1e-3})  # no extra stretch limit
    assert _y(flat, _state(flat))["stretch_top"] == pytest.approx(3.0, rel=2e-3)


@settings(max_examples=40, deadline=None)
@given(st.floats(-0.008, 0.008), st.floats(0.0, 3000.0))
def test_antisymmetry_swapping_membranes(d, phi):
    scene = load_scene("quasi_static")
    x = np.array([d])
    xm = np.array([-d])
    f = model.static_force(x, np.array([phi, 0.0]), scene.P, scene.F, 0.0)
    fm = model.static_force(xm, np.array([0.0, phi]), scene.P, scene.F, 0.0)
    assert f == pytest.approx(-fm, rel=1e-12, abs=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.floats(-0.009, 0.009))
def test_incompressibility(d):
    scene = load_scene("quasi_static")
    P = scene.P
    for k in range(2):
        m = model.membrane(k, np.array([d]), np.zeros(2), P, scene.F, 0.0)
        lam1, H = m.lam1, m.H
        assert H * lam1 * P[model.P_LAM_P] == pytest.approx(P[model.P_H0], rel=1e-14)  # eq (3)


def test_zero_field_has_no_electrostatic_stress(bare):
    y0 = _y(bare, _state(bare, 1e-3))
    assert y0["field_top_v_per_m"] == 0.0 and y0["p_electrostatic_w"] == 0.0


def test_top_voltage_pushes_up_bottom_pushes_down():
    scene = load_scene("quasi_static")
    up = model.static_force(np.array([0.0]), np.array([3000.0, 0.0]), scene.P, scene.F, 0.0)
    down = model.static_force(np.array([0.0]), np.array([0.0, 3000.0]), scene.P, scene.F, 0.0)
    assert up > 0 > down


def _strain_energy(scene, d):
    x = np.array([d])
    y = np.empty(model.N_OUT)
    model.outputs(x, np.zeros(2), scene.P, scene.F, y)
    return y[model.OUT_NAMES.index("strain_energy_j")]


@pytest.mark.parametrize("d", [-6e-3, -2e-3, 0.0, 1e-3, 5e-3])
def test_eq7_force_is_kappa_times_energy_gradient(d):
    """Documented gap: eq (7) force = kappa * (-dE_s/dd), kappa = 2a/(a+b) = 0.4 (MODEL.md)."""
    h = 1e-7
    for force_model, k_expected in (("eq7", 2 * 0.005 / 0.025), ("virtual_work", 1.0)):
        scene = load_scene("quasi_static", {"fidelity.force_model": force_model})
        grad = (_strain_energy(scene, d + h) - _strain_energy(scene, d - h)) / (2 * h)
        f = model.static_force(np.array([d]), np.zeros(2), scene.P, scene.F, 0.0)
        assert f == pytest.approx(-k_expected * grad, rel=1e-6)
        assert energetics.kappa(scene) == pytest.approx(k_expected)


def test_electrostatic_force_matches_capacitance_gradient_in_virtual_work_mode():
    """Deforming C + virtual work: F_es = 1/2 Phi^2 dC/dd (energy-consistent coupling)."""
    scene = load_scene("quasi_static", {"fidelity.force_model": "virtual_work", "fidelity.capacitance": "deforming"})
    d, phi, h = 1e-3, 2500.0, 1e-7
    u = np.array([phi, 0.0])
    f_es = (model.static_force(np.array([d]), u, scene.P, scene.F, 0.0)
            - model.static_force(np.array([d]), np.zeros(2), scene.P, scene.F, 0.0))

    def cap(dd):
        return _y(scene, np.array([dd]), u)["capacitance_top_f"]

    assert f_es == pytest.approx(0.5 * phi ** 2 * (cap(d + h) - cap(d - h)) / (2 * h), rel=1e-6)


def test_deforming_capacitance_at_rest_vs_paper_value(bare):
    """C = eps A/H of the cone at rest is ~1.5 nF; the flat pre-stretched annulus gives 0.88 nF, the
    paper's measured 0.9 (n)F. MODEL.md explains why the constant 0.9 nF is kept as default."""
    scene = load_scene("bare", {"fidelity.capacitance": "deforming", "load.gravity_on": False})
    c_cone = _y(scene, _state(scene))["capacitance_top_f"]
    P = scene.P
    c_flat = P[model.P_EPS] * math.pi * (P[model.P_B] ** 2 - P[model.P_A] ** 2) / (P[model.P_H0] / 9.0)
    assert c_cone == pytest.approx(1.55e-9, rel=0.02)
    assert c_flat == pytest.approx(0.9e-9, rel=0.03)


def test_leakage_follows_eq15(bare):
    phi = 3000.0
    x = _state(bare, 0.0, q=(phi * 0.9e-9, 0.0))
    y = _y(bare, x, (phi, 0.0))
    E = y["field_top_v_per_m"]
    P = bare.P
    cos_t = (P[model.P_B] - P[model.P_A]) / math.hypot(0.5 * P[model.P_L], P[model.P_B] - P[model.P_A])
    area = math.pi * (P[model.P_B] ** 2 - P[model.P_A] ** 2) / cos_t
    assert y["leakage_top_a"] == pytest.approx(7e-14 * E * math.exp(E / 20e6) * area, rel=1e-12)
    assert y["voltage_top_v"] == pytest.approx(phi, rel=1e-12)


def test_maxwell_relaxes_toward_the_ogden_balance():
    """With the Maxwell spring stretched (xi below lam1) eq (10) grows xi: the branch relaxes."""
    scene = load_scene("bare", {"load.gravity_on": False})
    x = _state(scene, 0.0)
    x[scene.index("xi_top")] *= 0.95
    dx = np.empty_like(x)
    model.rhs(x, np.zeros(2), scene.P, scene.F, dx)
    assert dx[scene.index("xi_top")] > 0
    x2 = _state(scene, 0.0)
    model.rhs(x2, np.zeros(2), scene.P, scene.F, dx)
    assert dx[scene.index("xi_top")] == pytest.approx(0.0, abs=1e-15)


def test_payload_lowers_balance():
    light = load_scene("payload", {"load.mass_kg": 0.0})
    heavy = load_scene("payload", {"load.mass_kg": 0.04})
    assert heavy.x0[0] < light.x0[0] < 0.0
