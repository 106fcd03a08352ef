"""``dcdea simulate --bag`` with an instrument and faults (dcdea_ros.offline, bag_io.write_device_bag):
the bag is the in-process device's, message for message, at the bag's instants; it agrees with the
run's CSV; the seed changes the measured values only; dropouts leave their topics without
messages; the true values are on dcdea/truth."""

from __future__ import annotations

import csv

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.rosbag2 import Reader  # noqa: E402

from dcdea_ros.cli import main as dcdea  # noqa: E402
from msg_defs import interface as api  # noqa: E402
from sim_core.scene import config_dir, load_scene  # noqa: E402

DT = 5e-4  # dcdea simulate's default step
DT_NS = 500_000
BAG_EVERY = 8  # dcdea simulate's bag: the live device's 250 Hz, every 8th step of 0.5 ms
DURATION = 0.3
DROPOUT = (0.1, 0.15)  # the stroke's dropout window [s]
SETS = {"instrument.stroke_noise_m": 1e-5, "instrument.current_noise_a": 1e-7, "instrument.voltage_noise_v": 2.0,
        "instrument.sensor_delay_s": 0.002, "instrument.seed": 7}
LABELS = [label for label, _ in api.STATE_FIELDS]


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("scene") / "faulty.yaml"
    path.write_text((config_dir() / "scenes" / "mass_dashpot.yaml").read_text() + (
        "faults:\n"
        f"  - {{kind: sensor_dropout, signal: stroke, start_s: {DROPOUT[0]}, "
        f"duration_s: {DROPOUT[1] - DROPOUT[0]}}}\n"))
    return path


def _simulate(scene, sets, *extra):
    argv = ["simulate", "--scene", str(scene), "--duration-s", str(DURATION), *extra]
    for k, v in sets.items():
        argv += ["--set", f"{k}={v}"]
    assert dcdea(argv) == 0


def _raw(bag) -> dict[str, list[tuple[int, bytes]]]:
    """topic -> [(log time, CDR bytes)] in log order."""
    out: dict[str, list[tuple[int, bytes]]] = {}
    with Reader(bag) as reader:
        for conn, t_ns, data in reader.messages():
            out.setdefault(conn.topic, []).append((t_ns, bytes(data)))
    return out


def _csv(path):
    with open(path) as f:
        rows = csv.reader(f)
        header = next(rows)
        data = np.array([[float(x) for x in row] for row in rows])
    return {k: data[:, i] for i, k in enumerate(header)}


def _state_rows(msgs) -> np.ndarray:
    from msg_defs import wire

    return np.array([wire.read_float64_array(d) for _, d in msgs])


@pytest.fixture(scope="module")
def offline(tmp_path_factory, scene_file):
    tmp = tmp_path_factory.mktemp("offline")
    _simulate(scene_file, SETS, "--bag", str(tmp / "bag"), "--csv", str(tmp / "run.csv"))
    return _raw(tmp / "bag"), _csv(tmp / "run.csv")


@pytest.fixture(scope="module")
def inprocess(tmp_path_factory, scene_file):
    """The in-process device on the same scene, seed and drive, publishing (and answering) every step."""
    from dcdea_ros.inprocess import InProcessDevice

    bag = tmp_path_factory.mktemp("inprocess") / "bag"
    drive = load_scene(str(scene_file), SETS).drive
    dev = InProcessDevice(str(scene_file), overrides=SETS, control_rate_hz=1.0 / DT, period_steps=1,
                          publish_every=1, params={"command_timeout_s": 0.0, "max_voltage_v": 20000.0})
    record = [t.key for t in api.TOPICS if t.direction == "out" and t.key != "diagnostics"]
    res = dev.run(lambda t, _s: tuple(drive.value(t)), DURATION, bag=bag, record=record)
    return _raw(bag), res


def test_the_bag_is_the_inprocess_devices_message_for_message(offline, inprocess):
    ours, _ = offline
    theirs, res = inprocess
    truth_topic = api.absolute_name("/", api.topic("truth").name)
    assert set(ours) == set(theirs) | {truth_topic}
    for topic, msgs in theirs.items():  # the in-process bag at the offline bag's instants (every 8th step)
        assert ours[topic] == [(t, d) for t, d in msgs if (t // DT_NS) % BAG_EVERY == 0], topic
    n = int(round(DURATION / DT)) // BAG_EVERY + 1
    assert len(ours["/dcdea/state"]) == n and len(ours[truth_topic]) == n
    # the true rows: the in-process device's, at the same instants
    at = (res.t_ns // DT_NS) % BAG_EVERY == 0
    np.testing.assert_array_equal(_state_rows(ours[truth_topic]), res.truth[at])
    assert [t for t, _ in ours[truth_topic]] == res.t_ns[at].tolist()


def test_the_bag_carries_the_csvs_measured_values_and_its_truth(offline):
    ours, cols = offline
    measured, true = _state_rows(ours["/dcdea/state"]), _state_rows(ours["/dcdea/truth"])
    rows = slice(None, None, BAG_EVERY)  # the CSV has a row per step from t = 0

    def as_csv(values):  # the CSV's text: 10 significant digits (cli._write_csv_rows)
        return np.array([float(f"{v:.10g}") for v in values])

    np.testing.assert_array_equal(as_csv(measured[:, 0]), cols["t_s"][rows])
    from msg_defs import signals

    names = [n for n in cols if not n.endswith("_true") and n not in ("t_s", "load_power_w")]
    for name in names:
        j = LABELS.index(signals.signal(name).state_field)
        np.testing.assert_array_equal(as_csv(measured[:, j]), cols[name][rows], err_msg=name)  # NaN equals NaN
        np.testing.assert_array_equal(as_csv(true[:, j]), cols[name + "_true"][rows], err_msg=name)
    stroke = LABELS.index("stroke_m")
    noise = measured[:, stroke] - true[:, stroke]
    seen = np.isfinite(noise)
    assert np.abs(noise[seen]).max() > 1e-6  # noise + a 2 ms delay: measured and true differ
    assert np.isfinite(true).all()


def test_a_dropout_leaves_its_topics_without_messages(offline):
    ours, _ = offline
    t = lambda topic: np.array([t for t, _ in ours[topic]]) * 1e-9  # noqa: E731
    inside = lambda s: (s >= DROPOUT[0] - 1e-9) & (s < DROPOUT[1] - 1e-9)  # noqa: E731
    state_t = t("/dcdea/state")
    assert inside(state_t).sum() == 13  # 0.100, 0.104, .., 0.148 s
    for topic in ("/dcdea/stroke", "/dcdea/rod_state"):  # both carry the stroke
        assert not inside(t(topic)).any() and len(t(topic)) == (~inside(state_t)).sum(), topic
    assert len(t("/dcdea/velocity")) == len(state_t) and len(t("/clock")) == len(state_t)
    stroke = _state_rows(ours["/dcdea/state"])[:, LABELS.index("stroke_m")]
    assert np.isnan(stroke[inside(state_t)]).all() and np.isfinite(stroke[~inside(state_t)]).all()


def test_another_seed_changes_the_measured_values_only(tmp_path, offline, scene_file):
    ours, _ = offline
    _simulate(scene_file, {**SETS, "instrument.seed": 8}, "--bag", str(tmp_path / "bag"))
    other = _raw(tmp_path / "bag")
    assert other["/dcdea/truth"] == ours["/dcdea/truth"]  # noise never touches the model
    assert other["/dcdea/stroke"] != ours["/dcdea/stroke"]
    stroke = LABELS.index("stroke_m")
    a, b = _state_rows(ours["/dcdea/state"])[:, stroke], _state_rows(other["/dcdea/state"])[:, stroke]
    seen = np.isfinite(a)
    assert (a[seen] != b[seen]).mean() > 0.9 and np.array_equal(np.isnan(a), np.isnan(b))


def test_the_same_seed_gives_the_same_messages_in_either_storage(tmp_path, offline, scene_file):
    ours, _ = offline
    _simulate(scene_file, SETS, "--bag", str(tmp_path / "bag"), "--bag-storage", "sqlite3")
    assert _raw(tmp_path / "bag") == ours


def test_the_ideal_bag_has_no_truth_topic(tmp_path):
    _simulate("mass_dashpot", {}, "--bag", str(tmp_path / "bag"))
    topics = set(_raw(tmp_path / "bag"))
    assert "/dcdea/truth" not in topics and "/dcdea/state" in topics


def test_an_existing_bag_is_refused_before_the_run(tmp_path, scene_file, capsys):
    bag = tmp_path / "old"
    bag.mkdir()
    argv = ["simulate", "--scene", str(scene_file), "--duration-s", "0.05", "--bag", str(bag),
            "--csv", str(tmp_path / "run.csv"), "--set", "instrument.seed=1"]
    assert dcdea(argv) == 2
    err = capsys.readouterr().err
    assert "--bag" in err and "exists" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "run.csv").exists() and list(bag.iterdir()) == []
