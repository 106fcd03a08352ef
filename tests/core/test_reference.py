"""``runs.reference``: solve_ivp restarted at every drive edge. A sample at a segment's start is that
segment's start state and a sample at the run's end its end state; solve_ivp builds its interpolant
only for a segment with a sample inside it (the bench times LSODA on runs that sample nothing inside)."""
from __future__ import annotations

import numpy as np
import pytest

from sim_core import model, runs
from sim_core.scene import load_scene

T_END = 1.3  # mass_dashpot's 1 Hz drive switches inside this


@pytest.fixture(scope="module")
def scene():
    return load_scene("mass_dashpot")


def _dense_requests(monkeypatch):
    asked = []
    real = runs.solve_ivp

    def spy(*args, **kwargs):
        asked.append((args[1], kwargs["dense_output"]))
        return real(*args, **kwargs)

    monkeypatch.setattr(runs, "solve_ivp", spy)
    return asked


def test_end_points_only_build_no_interpolant(scene, monkeypatch):
    asked = _dense_requests(monkeypatch)
    runs.reference(scene, np.array([0.0, T_END]), method="LSODA", rtol=1e-6)
    assert len(asked) >= 3  # the drive's edges cut the run
    assert not any(dense for _, dense in asked)


def test_interpolant_only_where_a_sample_lies_inside(scene, monkeypatch):
    asked = _dense_requests(monkeypatch)
    t_in = 0.3 * T_END
    runs.reference(scene, np.array([0.0, t_in, T_END]), method="LSODA", rtol=1e-6)
    dense = [span for span, d in asked if d]
    assert len(dense) == 1 and dense[0][0] < t_in < dense[0][1]


def test_start_and_end_samples_are_the_states_there(scene):
    t_in = 0.3 * T_END
    ends = runs.reference(scene, np.array([0.0, T_END]), method="LSODA", rtol=1e-6)
    inner = runs.reference(scene, np.array([0.0, t_in, T_END]), method="LSODA", rtol=1e-6)
    # the interpolant does not change the integration: the same end state, bit for bit
    np.testing.assert_array_equal(ends.x_final, inner.x_final)
    for k, t, x in ((0, 0.0, scene.x0), (-1, T_END, ends.x_final)):
        y = np.empty(model.N_OUT)
        model.outputs(np.asarray(x, dtype=float), np.array(scene.drive.value(t)), scene.P, scene.F, y)
        for j, name in enumerate(model.OUT_NAMES):
            assert ends[name][k] == y[j], (name, t)
            assert inner[name][k] == y[j], (name, t)
    # the inside sample is the interpolant's, between the states the run passed through
    assert np.isfinite(inner["stroke_m"][1]) and inner["stroke_m"][1] != inner["stroke_m"][0]
