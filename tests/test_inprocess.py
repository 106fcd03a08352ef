"""The in-process lockstep device (dcdea_ros.inprocess; virtual_device(transport="inprocess")):
the offline core run to 1e-12, the command rules, a bag when asked. The DDS twin of these runs is
compared in tests/test_testing_harness.py."""

from __future__ import annotations

import numpy as np
import pytest

from dcdea_ros.inprocess import InProcessDevice
from dcdea_ros.testing import virtual_device
from sim_core.runs import simulate
from sim_core.scene import load_scene
from sim_core.waveforms import PRESETS, reduced_duty_pair

SCENE = "leg_energy_recovery"


@pytest.mark.parametrize("controller_hz,publish_hz", [(100.0, 100.0), (100.0, 1000.0), (1000.0, 1000.0)])
def test_inprocess_run_equals_the_offline_core_run(controller_hz, publish_hz):
    drive = reduced_duty_pair(3000.0, 0.5, 0.4)
    with virtual_device(SCENE, transport="inprocess", controller_rate_hz=controller_hz,
                        publish_rate_hz=publish_hz) as dev:
        run = dev.drive(drive).run(2.0)
    ref = simulate(load_scene(SCENE), "ros2", 1e-3, 2.0, drive=drive, record_every=int(round(1000.0 / publish_hz)))
    np.testing.assert_allclose(run["t_s"], ref.t_s, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run["stroke_m"], ref["stroke_m"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(run["knee_angle_rad"], ref["knee_angle_rad"], rtol=0, atol=1e-12)
    assert run.bag is None and run.bag_missing == 0 and run.wall_s > 0
    assert run.stats["lockstep_handshakes"] == 2.0 * controller_hz
    # one compiled call per publish period (the drive's value is held between handshakes)
    assert run.stats["simulator_calls"] == 2.0 * publish_hz


def test_inprocess_runs_repeat_exactly_and_attach_controller_matches_drive():
    with virtual_device(SCENE, transport="inprocess", controller_rate_hz=100.0) as dev:
        a = dev.attach_controller(preset="leg_energy_recovery").run(1.5)
    with virtual_device(SCENE, transport="inprocess", controller_rate_hz=100.0) as dev:
        b = dev.drive(PRESETS["leg_energy_recovery"]).run(1.5)
    assert set(a) == set(b)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    with virtual_device(SCENE, transport="inprocess") as dev:
        dev.attach_controller(["my_controller"])
        with pytest.raises(ValueError, match="transport='dds'"):
            dev.run(0.1)


def test_inprocess_applies_the_command_rules():
    """Clamp, NaN hold and the watchdog ramp: the same rules as sim_node's (dcdea_ros.command_rules)."""
    dev = InProcessDevice("mass_dashpot", period_steps=10, params={"max_voltage_v": 3000.0,
                                                                   "command_timeout_s": 0.05,
                                                                   "timeout_ramp_v_per_s": 10000.0})
    answers = iter([(5000.0, -1.0), (float("nan"), 2000.0)])

    def driver(t_s, state):
        return next(answers, (None, None))

    def law(t_s, state):
        top, bottom = driver(t_s, state)
        if top is None:  # the controller stops answering: emulate with the last value held by the rules
            return float("nan"), float("nan")
        return top, bottom

    res = dev.run(law, 0.5)
    tops = {t: v[3] for t, v in res.samples.items()}
    bottoms = {t: v[4] for t, v in res.samples.items()}
    assert tops[10_000_000] == 3000.0 and bottoms[10_000_000] == 0.0  # clamped to [0, max]
    assert tops[20_000_000] == 3000.0 and bottoms[20_000_000] == 2000.0  # NaN: the last good value held
    # NaN only from then on: 0.05 s after the last good command (top: t=0) the watchdog ramps the
    # held value down at 10 kV/s, step by step (a sample shows the value of the step ending at it)
    assert tops[50_000_000] == 3000.0
    assert tops[60_000_000] == pytest.approx(3000.0 - 10000.0 * 0.009, abs=1e-6)
    assert tops[400_000_000] == 0.0 and bottoms[400_000_000] == 0.0
    assert dev.guard.channels[0].rejected_non_finite > 0 and dev.guard.channels[0].clamped_over_limit == 1


def test_inprocess_writes_a_bag_when_asked(tmp_path):
    from dcdea_ros.bag_io import read_series

    with virtual_device(SCENE, transport="inprocess", controller_rate_hz=100.0, bag=tmp_path / "bag") as dev:
        run = dev.drive(PRESETS["leg_energy_recovery"]).run(0.5)
    assert run.bag == tmp_path / "bag" and run.bag_missing == 0  # value-checked by the harness
    series = read_series(run.bag)
    assert np.min(series["/dcdea/state"]["t_s"]) == 0.0
    assert len(series["/clock"]["clock_s"]) == 51
    assert len(series["/dcdea/top/voltage_cmd"]["data"]) == 50
    assert "/joint_states" in series and "/dcdea/rod_state" in series


def test_state_rows_are_msg_defs_output_values():
    """The in-process sample gather equals msg_defs.output_values of the Simulator's outputs."""
    from msg_defs import interface as api

    for scene in (SCENE, "mass_dashpot"):
        dev = InProcessDevice(scene, period_steps=5)
        dev.guard.submit(0, 2500.0, 0.0)
        dev.stepper.advance(37)
        values = api.output_values(dev.sim.outputs())
        values["t_s"] = dev.stepper.t_s
        assert dev.current_state() == tuple(values.values())
        assert list(values) == [label for label, _ in api.STATE_FIELDS]


def test_a_non_finite_instant_publishes_the_last_good_sample():
    """The last-good rule, as sim_node's: an instant whose outputs are non-finite publishes (and
    hands the driver) the last good sample again, whether that was a handshake or a publish in
    between; the other rows are the run's own. Oracle: the same run with finite outputs."""
    from sim_core import model

    def run(poison):
        dev = InProcessDevice(SCENE, period_steps=4, publish_every=2, params={"command_timeout_s": 0.0})
        real = dev.sim.output_vector

        def output_vector(out=None):
            y = real(out)
            if dev.stepper.k in poison:
                y[model.OUT_NAMES.index("stroke_m")] = np.nan
            return y

        real_step = dev.sim.step

        def step(u, dt_s, n_steps=1, row=-1):  # the outputs a step writes into its row
            events = real_step(u, dt_s, n_steps, row)
            if row >= 0 and dev.stepper.k + n_steps in poison:
                dev.sim.rows[row, model.OUT_NAMES.index("stroke_m")] = np.nan
                dev.sim.row_finite = False  # what the step reports of a row it wrote non-finite
            return events

        dev.sim.output_vector = output_vector
        dev.sim.step = step
        seen = []
        res = dev.run(lambda t, state: (seen.append(dict(state)), (2500.0, 0.0))[1], 0.05)
        return res, seen

    clean, clean_seen = run(set())
    res, seen = run({8, 9, 10, 20})  # rows at k = 8 and 10 (a handshake and a publish); 9 is not published
    assert list(res.t_ns) == list(clean.t_ns) and len(seen) == len(clean_seen)
    rows, ref = res.rows, clean.rows
    at = {int(t) // 1_000_000: i for i, t in enumerate(res.t_ns)}
    for k in (8, 10):
        np.testing.assert_array_equal(rows[at[k]], ref[at[6]])  # k=6: the last good publish
    np.testing.assert_array_equal(rows[at[20]], ref[at[18]])
    others = [i for k, i in at.items() if k not in (8, 10, 20)]
    np.testing.assert_array_equal(rows[others], ref[others])
    # the driver at the handshakes k = 8 and k = 20 got those samples (t_s of k = 6 and 18)
    assert seen[2]["t_s"] == pytest.approx(0.006) and seen[5]["t_s"] == pytest.approx(0.018)
    assert seen[3] == clean_seen[3]
    assert res.samples[8_000_000] == tuple(ref[at[6]].tolist())


def test_the_driver_gets_a_read_only_mapping_of_the_state():
    from msg_defs import interface as api

    from dcdea_ros.testing import StateSample

    got = []
    with virtual_device(SCENE, transport="inprocess", controller_rate_hz=100.0) as dev:
        run = dev.drive(lambda t, state: (got.append(state), (1000.0, 0.0))[1]).run(0.05)
    labels = [label for label, _ in api.STATE_FIELDS]
    assert len(got) == 5 and all(isinstance(s, StateSample) for s in got)
    # kept samples stay what they were: each is the run's row at its handshake (t = 10 ms * j)
    for j, state in enumerate(got):
        assert list(state) == labels and len(state) == len(labels)
        i = int(np.flatnonzero(np.abs(run["t_s"] - 0.01 * j) < 1e-9)[0])
        assert dict(state) == {label: run[label][i] for label in labels}
        assert state["t_s"] == run["t_s"][i] and "stroke_m" in state and "nope" not in state
    assert got[1]["stroke_m"] != got[4]["stroke_m"]
    with pytest.raises(TypeError):
        got[0]["stroke_m"] = 0.0
    view = StateSample(tuple(range(len(labels))))
    assert view["t_s"] == 0 and view.get("nope") is None and dict(view) == dict(zip(labels, range(len(labels))))
