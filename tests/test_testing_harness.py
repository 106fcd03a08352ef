"""dcdea_ros.testing: the lockstep controller-in-the-loop harness, and the paper's energy-recovery
claim tested through it (real DDS, separate processes, private domains)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from dcdea_ros.testing import VirtualDevice, dcdea_device, virtual_device  # noqa: F401 - fixture
from sim_core.runs import simulate
from sim_core.scene import load_scene
from sim_core.waveforms import PRESETS, reduced_duty_pair

pytestmark = pytest.mark.ros

SCENE = "leg_energy_recovery"


# (100 Hz, 1 kHz publish): ten samples per handshake in one burst, 15 k msg/s: the Python recorder
# keeps up on an idle machine only (under load 6-8 it lost 214-306 of 2001 states to its reader's
# keep-last 1000), so that case checks the numbers without a recorder; the bag is checked at the others
@pytest.mark.parametrize("controller_hz,publish_hz,record", [(100.0, 1000.0, "off"), (100.0, 100.0, "essential"),
                                                             (1000.0, 1000.0, "essential")])
def test_lockstep_run_equals_the_offline_core_run(tmp_path, controller_hz, publish_hz, record):
    """In lockstep the device computes exactly what sim_core computes offline for the same drive,
    at every handshake and publish rate (a controller period is one compiled call between two
    handshakes), and /clock goes out at the handshake instants only."""
    drive = reduced_duty_pair(3000.0, 0.5, 0.4)  # edges on multiples of the 10 ms controller period
    with virtual_device(SCENE, controller_rate_hz=controller_hz, publish_rate_hz=publish_hz,
                        bag=tmp_path / "bag", record=record) as dev:
        run = dev.drive(drive).run(2.0)
    every = int(round(1000.0 / publish_hz))
    ref = simulate(load_scene(SCENE), "ros2", 1e-3, 2.0, drive=drive, record_every=every)
    np.testing.assert_allclose(run["t_s"], ref.t_s, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run["stroke_m"], ref["stroke_m"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(run["knee_angle_rad"], ref["knee_angle_rad"], rtol=0, atol=1e-12)
    # Currents are algebraic in the input: at a switching instant the device reports the value
    # under the command held over the step just finished, the offline run the one under the new
    # command (it samples at step starts). Everywhere else they agree exactly.
    edge = np.array([drive.value(t)[0] != v for t, v in zip(ref.t_s, run["top_supply_voltage_v"])])
    assert 1 <= edge.sum() <= 3
    np.testing.assert_allclose(run["top_current_a"][~edge], ref["current_top_a"][~edge], rtol=0, atol=1e-15)
    if record == "off":
        assert run.bag is None
        return
    assert run.stats.get("lockstep_timeouts", 0) == 0
    assert (tmp_path / "bag" / "metadata.yaml").exists()
    # the bag holds the same samples, value for value (checked by the harness), every one from t=0
    # (the simulator holds t=0 until the recorder is matched: lockstep_wait_for_subscribers)
    assert run.bag_missing == 0
    _check_bag_starts_at_t0(run.bag)
    from dcdea_ros.bag_io import read_series

    clock_ns = np.round(read_series(run.bag, topics=["/clock"])["/clock"]["clock_s"] * 1e9).astype(np.int64)
    handshake_ns = int(round(1e9 / controller_hz))
    assert np.all(clock_ns % handshake_ns == 0), "/clock between two handshakes"
    assert set(clock_ns.tolist()) >= set(range(0, int(2.0e9), handshake_ns))


def _check_bag_starts_at_t0(bag) -> None:
    from dcdea_ros.bag_io import read_series

    series = read_series(bag, topics=["/dcdea/state", "/clock"])
    assert np.min(series["/dcdea/state"]["t_s"]) == 0.0  # the device's time field
    assert np.min(series["/clock"]["clock_s"]) == 0.0, "no /clock(0) in the bag"


def test_feedback_controller_in_the_loop_is_deterministic(tmp_path):
    """A bang-bang stroke controller closed over DDS: the same arrays on every run."""
    target_m = 4.0e-3

    def bang_bang(t_s, state):
        return (3000.0, 0.0) if state["stroke_m"] < target_m else (0.0, 3000.0)

    runs = []
    for k in range(2):
        with VirtualDevice(SCENE, controller_rate_hz=50.0, bag=tmp_path / f"bag{k}") as dev:
            runs.append(dev.drive(bang_bang).run(3.0))
    a, b = runs
    assert set(a) == set(b)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    late = a["t_s"] > 1.5
    assert abs(np.mean(a["stroke_m"][late]) - target_m) < 0.5e-3  # it regulates
    # commands change only on the 20 ms controller grid; a sample's supply voltage is the one held
    # over the step that ended at it, so a change shows in the first sample after a handshake
    # (published at 250 Hz: 4 ms later)
    switches = np.flatnonzero(np.diff(a["top_supply_voltage_v"]) != 0) + 1
    assert switches.size > 2
    ms = np.round(a["t_s"][switches] * 1e3).astype(int)
    assert np.all((ms - 4) % 20 == 0), ms


def _passive_share(run, damping_n_m_s: float, period_s: float) -> tuple[float, float]:
    """(passive share of the knee's dissipated work, knee travel in the gaps [rad]) over the last cycle."""
    t = run["t_s"]
    last = t >= t[-1] - period_s - 1e-9
    p_load = damping_n_m_s * run["knee_velocity_rad_per_s"] ** 2  # the leg's load: knee friction
    passive = (run["top_supply_voltage_v"] == 0) & (run["bottom_supply_voltage_v"] == 0)
    seg = last[1:] & last[:-1]
    dw = 0.5 * (p_load[1:] + p_load[:-1]) * np.diff(t)
    both = passive[1:] & passive[:-1] & seg
    travel = np.sum(np.abs(np.diff(run["knee_angle_rad"]))[both])
    return float(dw[both].sum() / dw[seg].sum()), float(travel)


def test_paper_claim_passive_gap_recovers_elastic_energy(tmp_path):
    """Fig 21 / Fig 18 for the leg: during the passive gap (both membranes off) the knee keeps
    moving on the stored strain energy, and the share of the cycle's work done in the gaps grows
    as the duty ratio falls (0.5 -> 0.4 -> 0.3)."""
    scene = load_scene(SCENE)
    damping = scene.params.leg.knee_damping_n_m_s
    assert damping > 0
    period = 2.0
    shares, travels = [], []
    for dr in (0.5, 0.4, 0.3):
        with virtual_device(SCENE, controller_rate_hz=125.0, publish_rate_hz=250.0, bag=tmp_path / f"dr{dr}") as dev:
            run = dev.drive(reduced_duty_pair(3000.0, 1.0 / period, dr)).run(2 * period)
        share, travel = _passive_share(run, damping, period)
        shares.append(share)
        travels.append(travel)
    assert shares[0] == 0.0 and travels[0] == 0.0  # duty ratio 0.5: no gap
    assert travels[1] > np.radians(1.0) and travels[2] > np.radians(1.0)  # the knee moves in the gaps
    assert shares[0] < shares[1] < shares[2]

    # the leg's own 2 s cycle (top 0-1 s, gap 1-1.2 s, bottom 1.2-2 s): the knee extends in the gap
    with virtual_device(SCENE, controller_rate_hz=100.0, bag=tmp_path / "preset") as dev:
        run = dev.drive(PRESETS["leg_energy_recovery"]).run(4.0)
    t, q = run["t_s"], run["knee_angle_rad"]
    in_gap = (t >= 3.0) & (t <= 3.2)
    assert q[in_gap][-1] - q[in_gap][0] < -np.radians(3.0)  # the paper: ~6.5 deg of passive travel
    assert np.all(run["top_supply_voltage_v"][(t > 3.0) & (t < 3.2)] == 0)


def test_harness_refuses_bad_rates():
    with pytest.raises(ValueError, match="must divide"):
        VirtualDevice(SCENE, control_rate_hz=1000.0, controller_rate_hz=300.0)
    with pytest.raises(ValueError, match="multiple of controller_rate_hz"):
        VirtualDevice(SCENE, controller_rate_hz=100.0, publish_rate_hz=250.0)


def _controller_runs(tmp_path, rate_hz: float, duration_s: float):
    runs = []
    for k in range(2):
        with virtual_device(SCENE, controller_rate_hz=rate_hz, bag=tmp_path / f"bag{rate_hz:g}_{k}") as dev:
            runs.append(dev.attach_controller(preset="leg_energy_recovery").run(duration_s))
    return runs


def _check_preset_cycle(run, rate_hz: float) -> None:
    wave = PRESETS["leg_energy_recovery"]
    # a sample's supply is the command held over the 1 ms step ending at it, i.e. the preset at the
    # last handshake at or before t - 1 ms
    for tk, top, bottom in zip(run["t_s"][1:], run["top_supply_voltage_v"][1:], run["bottom_supply_voltage_v"][1:]):
        grid = np.floor((tk - 1e-3) * rate_hz + 1e-6) / rate_hz
        assert (top, bottom) == tuple(wave.value(grid)), tk


def test_attached_controller_node_at_1khz_is_deterministic(tmp_path):
    """Our controller_node in the loop (on /clock, lockstep every step): the preset, twice the same."""
    a, b = _controller_runs(tmp_path, 1000.0, 1.5)
    np.testing.assert_array_equal(a["knee_angle_rad"], b["knee_angle_rad"])
    _check_preset_cycle(a, 1000.0)


def test_attached_controller_node_at_100hz_is_deterministic(tmp_path):
    """controller_node at 100 Hz on a 1 kHz device (a handshake every 10th step, nine /clock stamps
    in between): the preset without lag, the offline core run exactly, the same arrays twice, and
    the bags complete from t=0."""
    a, b = _controller_runs(tmp_path, 100.0, 1.5)
    _check_preset_cycle(a, 100.0)
    _check_preset_cycle(b, 100.0)
    ref = simulate(load_scene(SCENE), "ros2", 1e-3, 1.5, drive=PRESETS["leg_energy_recovery"])
    ref_t = np.round(ref.t_s * 1e3).astype(int)
    for run in (a, b):
        assert run.stats.get("lockstep_timeouts", 0) == 0
        assert run.bag_missing == 0
        _check_bag_starts_at_t0(run.bag)
        # the device publishes at 250 Hz: compare at its samples
        idx = np.searchsorted(ref_t, np.round(run["t_s"] * 1e3).astype(int))
        np.testing.assert_array_equal(ref_t[idx], np.round(run["t_s"] * 1e3).astype(int))
        np.testing.assert_allclose(run["stroke_m"], ref["stroke_m"][idx], rtol=0, atol=1e-12)
        np.testing.assert_allclose(run["knee_angle_rad"], ref["knee_angle_rad"][idx], rtol=0, atol=1e-12)
    assert set(a) == set(b)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_any_controller_program_can_be_attached(tmp_path):
    """attach_controller(command=...) runs the user's own ROS program in the device's domain."""
    import sys

    with virtual_device(SCENE, controller_rate_hz=1000.0, bag=tmp_path / "bag") as dev:
        dev.attach_controller([sys.executable, "-m", "dcdea_ros.controller_node"],
                              preset="", waveform="constant", amplitude_v=2500.0, amplitude_bottom_v=0.0,
                              publish_rate_hz=1000.0)
        run = dev.run(0.3)
    assert np.all(run["top_supply_voltage_v"][1:] == 2500.0)
    assert np.all(run["bottom_supply_voltage_v"] == 0.0)
    assert run["stroke_m"][-1] > run["stroke_m"][0]  # the top membrane pulls the rod up


def test_the_pytest_fixture(dcdea_device):  # noqa: F811 - the fixture imported above
    dev = dcdea_device(SCENE, controller_rate_hz=100.0)
    run = dev.drive((0.0, 3000.0)).run(0.2)  # bottom membrane on: the rod goes down
    assert run["t_s"][0] == 0.0 and run["t_s"][-1] == pytest.approx(0.2)
    assert run["stroke_m"][-1] < run["stroke_m"][0]
    assert dev.bag.exists()


@pytest.mark.parametrize("controller_hz", [100.0, 1000.0])
def test_dds_and_inprocess_runs_of_the_same_drive_agree(tmp_path, controller_hz):
    """transport="inprocess" is the same device without DDS: a feedback law closed over each gives
    the same arrays (to 1e-12; the same keys, the same samples)."""
    target_m = 4.0e-3

    def bang_bang(t_s, state):
        return (3000.0, 0.0) if state["stroke_m"] < target_m else (0.0, 3000.0)

    runs = {}
    for transport in ("dds", "inprocess"):
        with virtual_device(SCENE, transport=transport, controller_rate_hz=controller_hz,
                            bag=tmp_path / transport) as dev:
            runs[transport] = dev.drive(bang_bang).run(1.0)
    a, b = runs["dds"], runs["inprocess"]
    assert set(a) == set(b) and len(a["t_s"]) == len(b["t_s"])
    for key in a:
        np.testing.assert_allclose(a[key], b[key], rtol=0, atol=1e-12, err_msg=key)
    assert np.any(a["top_supply_voltage_v"] == 3000.0) and np.any(a["bottom_supply_voltage_v"] == 3000.0)
    assert a.bag_missing == 0 and b.bag_missing == 0


def test_a_nice_ros_process_runs_every_thread_at_that_niceness(tmp_path):
    """RosProcess(nice=10) (the harness's recorder): the program and the threads it starts (Fast
    DDS's, in a recorder) run at nice 10 (os.nice alone would change one thread only)."""
    import shutil
    import sys

    from dcdea_ros.testing import RECORDER_NICE, RosProcess

    if shutil.which("nice") is None:
        pytest.skip("no nice(1) on this machine")
    assert RECORDER_NICE == 10
    code = ("import os, threading\n"
            "def nice_of(tid): return int(open(f'/proc/self/task/{tid}/stat').read().rsplit(')', 1)[1].split()[16])\n"
            "t = threading.Thread(target=lambda: print('thread', nice_of(threading.get_native_id()), flush=True))\n"
            "t.start(); t.join(); print('main', os.nice(0), flush=True)\n")
    base = os.nice(0)
    proc = RosProcess([sys.executable, "-c", code], 0, nice=10)
    assert proc.wait(30) == 0, proc.output
    assert f"thread {min(base + 10, 19)}" in proc.output and f"main {min(base + 10, 19)}" in proc.output, proc.output
    plain = RosProcess([sys.executable, "-c", code], 0)
    assert plain.wait(30) == 0 and f"main {base}" in plain.output, plain.output
