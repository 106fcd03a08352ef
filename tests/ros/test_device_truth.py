"""``DeviceRun.truth`` over DDS: with ``publish_truth`` the harness reads dcdea/truth, and the true
values are the in-process device's (one meaning on both transports): they differ from the measured
ones under noise and equal them without an instrument."""

from __future__ import annotations

import numpy as np
import pytest

from dcdea_ros.testing import VirtualDevice, virtual_device

FAULTS = ("faults:\n"
          "  - {kind: sensor_dropout, signal: stroke, start_s: 0.1, duration_s: 0.05}\n")
NOISE = {"instrument.stroke_noise_m": 1e-5, "instrument.voltage_noise_v": 2.0, "instrument.seed": 7,
         "instrument.sensor_delay_s": 0.002}


def _scene(tmp_path):
    from sim_core.scene import config_dir

    path = tmp_path / "faulty.yaml"
    path.write_text((config_dir() / "scenes" / "mass_dashpot.yaml").read_text() + FAULTS)
    return str(path)


def test_the_truth_reader_exists_only_with_publish_truth():
    assert not VirtualDevice("mass_dashpot")._publishes_truth()
    assert VirtualDevice("mass_dashpot", sim_params={"publish_truth": True})._publishes_truth()
    assert not VirtualDevice("mass_dashpot", sim_params={"publish_truth": False})._publishes_truth()


@pytest.mark.ros
def test_dds_truth_under_noise_and_a_dropout_is_the_inprocess_truth(tmp_path):
    def law(t, state):
        return (3000.0 if t < 0.12 else 1000.0), 0.0

    runs = {}
    for transport in ("dds", "inprocess"):
        with virtual_device(_scene(tmp_path), transport=transport, controller_rate_hz=1000.0, overrides=NOISE,
                            sim_params={"publish_truth": True}, bag=tmp_path / f"bag_{transport}") as dev:
            runs[transport] = dev.drive(law).run(0.2)
    dds, inproc = runs["dds"], runs["inprocess"]
    assert dds.truth is not None and dds.truth_missing == 0
    for key in inproc:
        np.testing.assert_array_equal(dds[key], inproc[key], err_msg=key)  # measured: bit for bit
        np.testing.assert_array_equal(dds.truth[key], inproc.truth[key], err_msg=key)  # true: bit for bit
    t = dds["t_s"]
    np.testing.assert_array_equal(dds.truth["t_s"], t)
    window = (t >= 0.1 - 1e-9) & (t < 0.15 - 1e-9)
    assert np.isnan(dds["stroke_m"][window]).all() and np.isfinite(dds.truth["stroke_m"]).all()
    seen = ~window
    diff = dds["stroke_m"][seen] - dds.truth["stroke_m"][seen]
    assert (diff != 0).mean() > 0.95 and np.abs(diff).max() < 6e-5  # noise + a 2 ms delay


@pytest.mark.ros
def test_dds_truth_without_an_instrument_equals_the_measured_values(tmp_path):
    """controller_node in the loop (the harness takes the samples in batches) and no recorder."""
    with virtual_device("mass_dashpot", controller_rate_hz=100.0, record="off",
                        sim_params={"publish_truth": True}) as dev:
        run = dev.attach_controller(duty_ratio_top=0.4).run(0.5)
    assert run.truth is not None and run.truth_missing == 0 and len(run["t_s"]) == 101
    for key in run:
        np.testing.assert_array_equal(run.truth[key], run[key], err_msg=key)
    assert run["stroke_m"].max() > 1e-4  # it moved
