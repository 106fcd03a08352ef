"""sim_core.scenarios: one override vocabulary (schema paths, drive paths) and the batch compute path."""
import numpy as np
import pytest

from sim_core import runs, scenarios
from sim_core.params import ConfigError
from sim_core.scene import load_scene
from sim_core.waveforms import square_pair


def test_variant_equals_the_scene_loaded_with_the_same_overrides():
    base = load_scene("payload")
    over = {"load.mass_kg": 0.025, "material.eta2_pa_s": 150e3}
    v = scenarios.variant(base, over)
    ref = load_scene("payload", over)
    np.testing.assert_array_equal(v.P, ref.P)
    np.testing.assert_array_equal(v.F, ref.F)
    np.testing.assert_array_equal(v.x0, ref.x0)  # the heavier payload's own rest state
    assert not np.array_equal(v.x0, base.x0)
    assert scenarios.variant(base, {}) is base


def test_drive_paths_replace_drive_fields():
    base = load_scene("mass_dashpot")
    v = scenarios.variant(base, {"drive.frequency_hz": 2, "drive.duty_ratio_top": 0.3})
    assert v.drive.frequency_hz == 2.0 and v.drive.duty_ratio_top == 0.3
    assert v.drive.amplitude_v == base.drive.amplitude_v and v.P is base.P
    with pytest.raises(ConfigError, match="drive.nope"):
        scenarios.variant(base, {"drive.nope": 1})
    with pytest.raises(ConfigError, match="duty_ratio_top"):
        scenarios.variant(base, {"drive.duty_ratio_top": 1.5})
    with pytest.raises(ConfigError, match="load.nope"):
        scenarios.variant(base, {"load.nope": 1})


def test_batch_rows_equal_one_run_per_scenario():
    """Each row of the batch is the run of its own variant: mixing frequencies and masses in one call
    changes nothing, and the row order is kept."""
    base = load_scene("mass_dashpot")
    w = square_pair(3000.0, 1.0)
    rows = [({"load.damping_n_s_per_m": 5.0}, w), ({"drive.frequency_hz": 2.0}, w),
            ({"load.mass_kg": 0.02, "load.damping_n_s_per_m": 30.0}, w)]
    R = scenarios.last_cycle_energetics(base, rows, "ros2", 1e-3, 3.0, 3)
    for j, (over, drive) in enumerate(rows):
        v = scenarios.variant(base, over, drive)
        f = v.drive.frequency_hz
        one = runs.run_batch(v, v.P[None, :], [v.drive], "ros2", scenarios.cycles_for(f, 3.0, 3),
                             scenarios.steps_per_cycle(f, 1e-3), x0_rows=v.x0[None, :])[0]
        np.testing.assert_array_equal(R[j], one)
    assert R[0, 0] != R[2, 0]


def test_batch_refuses_a_fidelity_change():
    base = load_scene("mass_dashpot")
    with pytest.raises(ConfigError, match="fidelity"):
        scenarios.last_cycle_energetics(base, [({"fidelity.material": "elastic"}, None)], "ros2", 1e-3, 3.0, 3)
