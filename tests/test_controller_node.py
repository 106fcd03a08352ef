"""controller_node logic in-process (an rclpy node, no other process): presets, grid sampling,
live parameter validation."""

from __future__ import annotations

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402

from sim_core.waveforms import PRESETS  # noqa: E402


@pytest.fixture
def controller():
    from dcdea_ros.controller_node import ControllerNode
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=101)
    made = []

    def make(*overrides):
        node = ControllerNode(context=ctx, parameter_overrides=list(overrides))
        made.append(node)
        return node

    yield make
    for n in made:
        n.destroy_node()
    rclpy.try_shutdown(context=ctx)


def test_preset_loads_fields_and_explicit_fields_win(controller):
    node = controller(Parameter("preset", value="energetic_1hz"), Parameter("amplitude_v", value=2000.0))
    assert node.get_parameter("frequency_hz").value == PRESETS["energetic_1hz"].frequency_hz
    assert node.waveform.amplitude_v == 2000.0
    assert node.get_parameter("amplitude_v").value == 2000.0


def test_samples_on_the_publish_grid_with_exact_levels(controller):
    node = controller(Parameter("preset", value="leg_energy_recovery"), Parameter("publish_rate_hz", value=100.0))
    w = PRESETS["leg_energy_recovery"]
    for tick in range(0, 400):
        assert node.value_at_tick(tick) == w.value(tick * 0.01)
        assert set(node.value_at_tick(tick)) <= {0.0, 3000.0}
    # the passive gap 1.0-1.2 s: both off
    assert node.value_at_tick(110) == (0.0, 0.0)


def test_live_changes_validate_and_apply(controller):
    node = controller(Parameter("preset", value="energetic_1hz"))
    assert not node.set_parameters([Parameter("duty_ratio_top", value=1.5)])[0].successful  # range
    assert not node.set_parameters([Parameter("waveform", value="triangle")])[0].successful  # choices
    assert node.set_parameters([Parameter("waveform", value="sine_half_wave")])[0].successful
    assert node.waveform.kind == "sine_half_wave"
    assert node.set_parameters([Parameter("preset", value="characterisation_0p25hz")])[0].successful
    assert node.waveform == PRESETS["characterisation_0p25hz"]
    assert node.get_parameter("frequency_hz").value == 0.25
