"""The recorder over real DDS: separate processes, private ROS_DOMAIN_IDs, matched-count waits."""

from __future__ import annotations

import json
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from dcdea_ros import bag_io
from dcdea_ros.testing import RosProcess, claim_domain_id, ros_context, wait_until

pytestmark = pytest.mark.ros

HELPERS = Path(__file__).parent / "helpers"
N = 300


_STARTED: list[RosProcess] = []


@pytest.fixture
def domain():
    claim = claim_domain_id()
    yield claim.domain_id
    while _STARTED:  # never leave a child behind, whatever the test did
        proc = _STARTED.pop()
        if proc.alive:
            proc.stop(signal.SIGINT, timeout_s=10)
    claim.release()


def recorder(domain, bag, *params, preexec_fn=None):
    args = ["--ros-args", "-p", f"output:={bag}", *[a for p in params for a in ("-p", p)]]
    proc = RosProcess.python_module("dcdea_ros.recorder", domain, *args, preexec_fn=preexec_fn)
    _STARTED.append(proc)
    return proc


def publishers(node, namespace):
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from msg_defs import interface as api

    from rclpy.qos import QoSProfile, ReliabilityPolicy

    # Reliable like the device, deep enough for the whole burst (whatever msg_defs.OUTPUT_QOS offers):
    # what is under test is the recorder.
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    stroke = node.create_publisher(Float64, api.absolute_name(namespace, api.topic('stroke').name), qos)
    joints = node.create_publisher(JointState, api.absolute_name(namespace, api.topic('joint_states').name), qos)
    return stroke, joints


def publish_all(node, pubs, n):
    """Publish n samples on each publisher and wait until the recorder has acknowledged them."""
    from rclpy.duration import Duration
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    for i in range(n):
        for pub in pubs:
            if pub.msg_type is Float64:
                pub.publish(Float64(data=float(i)))
            else:
                pub.publish(JointState(name=["knee_joint"], position=[float(i)], velocity=[0.0], effort=[]))
    for pub in pubs:
        assert pub.wait_for_all_acked(Duration(seconds=20)), "recorder did not acknowledge every sample"


def wait_matched(pubs, count=1, timeout_s=30.0):
    wait_until(lambda: all(p.get_subscription_count() >= count for p in pubs), timeout_s, "the recorder to match")


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_nothing_published_before_the_signal_is_lost(tmp_path, domain, signum, storage):
    bag = tmp_path / "bag"
    with ros_context(domain) as node:
        pubs = publishers(node, "/leg_left")
        rec = recorder(domain, bag, f"storage:={storage}", "namespaces:=['/leg_left']")
        wait_matched(pubs)
        publish_all(node, pubs, N)
        rec.send_signal(signum)
        assert rec.wait(30) == 0, rec.output
    series = bag_io.read_series(bag)
    assert series["/leg_left/dcdea/stroke"]["data"].tolist() == [float(i) for i in range(N)]
    assert series["/leg_left/joint_states"]["knee_joint.position"].tolist() == [float(i) for i in range(N)]
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == storage and meta["message_count"] == 2 * N
    if storage == "mcap":
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        with open(next(bag.glob("*.mcap")), "rb") as f:
            got = [dec.data for _s, ch, _m, dec in make_reader(f, decoder_factories=[DecoderFactory()])
                   .iter_decoded_messages(topics=["/leg_left/dcdea/stroke"])]
        assert got == [float(i) for i in range(N)]


def test_a_relative_namespace_is_recorded_once_under_its_absolute_name(tmp_path, domain):
    """namespaces:=['leg_left'] names the same device as '/leg_left': one subscription per topic
    (discovery must not add a second one), bag topics absolute."""
    bag = tmp_path / "bag"
    with ros_context(domain) as node:
        pubs = publishers(node, "/leg_left")
        rec = recorder(domain, bag, "namespaces:=['leg_left']")
        for name in ("dcdea/stroke", "joint_states"):
            rec.wait_for_line(f"recorder: matched /leg_left/{name}", 30)
        wait_matched(pubs)
        publish_all(node, pubs, N)
        rec.send_signal(signal.SIGINT)
        assert rec.wait(30) == 0, rec.output
    series = bag_io.read_series(bag)
    assert all(name.startswith("/") for name in series), sorted(series)  # no 'leg_left/...' twin
    assert sorted(name for name in series if len(series[name])) == ["/leg_left/dcdea/stroke", "/leg_left/joint_states"]
    assert series["/leg_left/dcdea/stroke"]["data"].tolist() == [float(i) for i in range(N)]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_after_sigkill_the_bag_is_readable_up_to_the_last_flushed_chunk(tmp_path, domain, storage):
    bag = tmp_path / "bag"
    with ros_context(domain) as node:
        pubs = publishers(node, "/d")
        rec = recorder(domain, bag, f"storage:={storage}", "namespaces:=['/d']", "chunk_interval_s:=0.2")
        wait_matched(pubs)
        publish_all(node, pubs, N)

        def flushed_all():  # the metadata snapshot is rewritten at every chunk flush
            try:
                info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
            except (OSError, TypeError, KeyError, yaml.YAMLError):
                return False
            return info["message_count"] == 2 * N

        wait_until(flushed_all, 30, "a chunk flush with every sample")
        rec.send_signal(signal.SIGKILL)
        assert rec.wait(30) == -signal.SIGKILL
    readable = bag_io.recover_bag(bag)
    assert (readable == bag) == (storage == "sqlite3")
    series = bag_io.read_series(readable)
    assert series["/d/dcdea/stroke"]["data"].tolist() == [float(i) for i in range(N)]


def test_several_namespaced_devices_are_discovered(tmp_path, domain):
    bag = tmp_path / "bag"
    with ros_context(domain) as node:
        left, right = publishers(node, "/leg_left"), publishers(node, "/leg_right")
        rec = recorder(domain, bag)  # defaults: every device topic, discovery on
        wait_matched(left + right, timeout_s=60)
        publish_all(node, left, 50)
        publish_all(node, right, 70)
        assert rec.stop(signal.SIGINT) == 0, rec.output
    counts = bag_io.bag_summary(bag)["topics"]
    assert counts["/leg_left/dcdea/stroke"] == 50 and counts["/leg_right/dcdea/stroke"] == 70
    assert counts["/leg_right/joint_states"] == 70
    # only the channels that delivered: none for the recorder's own (root) namespace, where no device lives
    assert sorted(counts) == sorted(f"{ns}/{name}" for ns in ("/leg_left", "/leg_right")
                                    for name in ("dcdea/stroke", "joint_states")), counts
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["ros_distro"] == "kilted"
    from mcap.reader import make_reader

    with open(next(bag.glob("*.mcap")), "rb") as f:  # the copy of the metadata inside the MCAP file
        (record,) = [m for m in make_reader(f).iter_metadata() if m.name == "rosbag2"]
    assert yaml.safe_load(record.metadata["serialized_metadata"])["ros_distro"] == "kilted"


def test_chosen_topic_list_records_only_those(tmp_path, domain):
    bag = tmp_path / "bag"
    with ros_context(domain) as node:
        pubs = publishers(node, "/a")
        rec = recorder(domain, bag, "topics:=['/a/dcdea/stroke']")
        wait_matched(pubs[:1])
        publish_all(node, pubs[:1], 20)
        assert pubs[1].get_subscription_count() == 0
        assert rec.stop(signal.SIGTERM) == 0, rec.output
    assert bag_io.bag_summary(bag)["topics"] == {"/a/dcdea/stroke": 20}


def test_use_sim_time_stamps_with_the_clock(tmp_path, domain):
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    bag = tmp_path / "bag"
    with ros_context(domain) as node:
        pubs = publishers(node, "/s")
        clock = node.create_publisher(Clock, "/clock", QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        rec = recorder(domain, bag, "namespaces:=['/s']", "use_sim_time:=true")
        # the recorder's TimeSource and its /clock recording subscription
        wait_until(lambda: clock.get_subscription_count() >= 2, 30, "the recorder's /clock subscriptions")
        wait_matched(pubs)
        msg = Clock()
        msg.clock.sec = 1000
        clock.publish(msg)
        assert clock.wait_for_all_acked(Duration(seconds=10))
        publish_all(node, pubs, 5)
        assert rec.stop(signal.SIGINT) == 0, rec.output
    series = bag_io.read_series(bag)
    t = series["/s/dcdea/stroke"].t_s
    # receive time on the simulated clock: 0 before the first /clock sample, 1000 s after it;
    # never the wall clock (~1.8e9 s since the epoch)
    assert t.max() < 2000.0
    assert series["/clock"]["clock_s"].tolist() == [1000.0]


def _limit_file_size():  # the child's bag file may not exceed 64 KiB: a full disk, in effect
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, 64 * 1024))


def test_full_disk_is_a_clear_error_and_the_device_keeps_running(tmp_path, domain):
    bag = tmp_path / "bag"
    dev = RosProcess([sys.executable, str(HELPERS / "fake_device.py"), "/dev", "500"], domain)
    _STARTED.append(dev)  # the domain fixture stops it
    rec = recorder(domain, bag, "namespaces:=['/dev']", "chunk_interval_s:=0.05", preexec_fn=_limit_file_size)
    assert rec.wait(120) == 1, rec.output
    assert "cannot write bag" in rec.output and str(bag) in rec.output and "EFBIG" in rec.output, rec.output
    _one_error_line_no_traceback(rec.output)
    line = dev.wait_for_line("alive", 30)  # the device is unaffected
    n = int(line.split()[1])
    dev.wait_for_line(f"alive {n + 100}", 30)
    assert dev.alive
    # what was flushed before the failure is still readable
    recovered = bag_io.recover_bag(bag)
    assert bag_io.bag_summary(recovered)["messages"] > 0


def _one_error_line_no_traceback(output: str) -> None:
    """The documented end of a failed recording: one ``recorder: error: ...`` line, exit 1 (checked
    by the caller), no traceback."""
    assert "Traceback" not in output, output
    errors = [line for line in output.splitlines() if line.startswith("recorder: error: ")]
    assert len(errors) == 1 and "cannot write bag" in errors[0], output


def _can_mount_a_private_tmpfs() -> str:
    """'' if ``unshare -rm`` may mount a tmpfs here (a user and mount namespace: no root needed where
    user namespaces are allowed), else why not."""
    if shutil.which("unshare") is None:
        return "no unshare(1)"
    probe = subprocess.run(["unshare", "-rm", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"],
                           capture_output=True, text=True, timeout=30)
    return "" if probe.returncode == 0 else f"unshare -rm cannot mount a tmpfs: {probe.stderr.strip()}"


def test_a_really_full_disk_is_one_line_and_the_bag_is_readable_to_the_failure(tmp_path, domain):
    """A disk that really fills: the recorder writes into a 128 KiB tmpfs of its own (mounted in a
    private user + mount namespace, so the test needs no root and nothing outside sees it) while a
    device publishes at 500 Hz. ENOSPC comes from the kernel, not from a hook. The bag is copied out
    of the tmpfs after the recorder exits, then read."""
    why = _can_mount_a_private_tmpfs()
    if why:
        pytest.skip(why)
    mnt, copy = tmp_path / "small_disk", tmp_path / "copy"
    mnt.mkdir()
    dev = RosProcess([sys.executable, str(HELPERS / "fake_device.py"), "/dev", "500"], domain)
    _STARTED.append(dev)
    script = ('mount -t tmpfs -o size=128k tmpfs "$1" || exit 9; "$2" -m dcdea_ros.recorder --ros-args '
              '-p output:="$1/bag" -p "namespaces:=[\'/dev\']" -p chunk_interval_s:=0.05; rc=$?; '
              'cp -r "$1/bag" "$3"; exit $rc')
    rec = RosProcess(["unshare", "-rm", "sh", "-c", script, "sh", str(mnt), sys.executable, str(copy)], domain)
    _STARTED.append(rec)
    assert rec.wait(120) == 1, rec.output
    assert "No space left on device [ENOSPC]" in rec.output, rec.output
    _one_error_line_no_traceback(rec.output)
    assert "recording stopped (the device is not affected)" in rec.output, rec.output
    line = dev.wait_for_line("alive", 30)
    n = int(line.split()[1])
    dev.wait_for_line(f"alive {n + 100}", 30)
    # the bag up to the failure: every flushed chunk, samples 0, 1, 2, ... with no gap
    stroke = bag_io.read_series(bag_io.recover_bag(copy))["/dev/dcdea/stroke"]["data"]
    assert len(stroke) > 50
    assert np.array_equal(np.diff(stroke), np.ones(len(stroke) - 1)), stroke


def test_unwritable_output_is_a_clear_error(tmp_path, domain):
    afile = tmp_path / "file"
    afile.write_text("not a directory")
    rec = recorder(domain, afile / "bag")
    assert rec.wait(60) == 1
    assert f"cannot create bag {afile / 'bag'}" in rec.output, rec.output
    rec = recorder(domain, tmp_path / "b", "storage:=rosbag1")
    assert rec.wait(60) == 1
    assert "storage" in rec.output and "rosbag1" in rec.output, rec.output


TWO_DEVICE_RATE_HZ = 50.0


def test_two_real_devices_side_by_side_are_recorded_and_plotted(tmp_path, domain):
    """The real sim_node twice (namespaced, real time) and one recorder on defaults: both devices in
    one bag, each complete from the moment it was matched, and a two-column plot.

    The devices publish at 50 Hz: two devices at the default 250 Hz offer 8000 msg/s, more than one
    Python recorder takes (~3.5k msg/s, docs/RECORDING.md), and on a loaded machine the backlog then
    outgrows the writers' keep-last 1000 (CI lost 70 of 1368 joint_states samples that way)."""
    from std_msgs.msg import Float64MultiArray
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from dcdea_ros.plot_bag import device_series, plot_bag

    bag = tmp_path / "bag"
    rec = recorder(domain, bag, "chunk_interval_s:=0.5")
    sims = []
    for ns in ("/leg_left", "/leg_right"):
        sims.append(RosProcess.python_module("dcdea_ros.sim_node", domain, "--ros-args", "-r", f"__ns:={ns}",
                                             "-p", f"publish_rate_hz:={TWO_DEVICE_RATE_HZ}"))
        _STARTED.append(sims[-1])
    for ns in ("/leg_left", "/leg_right"):  # each topic matches on its own (a loaded machine: ~0.5 s apart)
        for name in ("dcdea/state", "joint_states"):
            rec.wait_for_line(f"recorder: matched {ns}/{name}", 120)
    counts = {"/leg_left": 0, "/leg_right": 0}
    with ros_context(domain) as node:
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        for ns in counts:
            node.create_subscription(Float64MultiArray, f"{ns}/dcdea/state",
                                     lambda m, ns=ns: counts.__setitem__(ns, counts[ns] + 1), qos)
        from dcdea_ros.testing import _spin_until

        _spin_until(node, lambda: min(counts.values()) >= TWO_DEVICE_RATE_HZ, 120, "a second of both devices",
                    sims + [rec])
    for sim in sims:
        assert sim.stop(signal.SIGINT) == 0, sim.output
    assert rec.stop(signal.SIGINT) == 0, rec.output
    series = bag_io.read_series(bag)
    for ns in counts:
        state = series[f"{ns}/dcdea/state"]
        assert len(state) >= 0.8 * TWO_DEVICE_RATE_HZ
        t = np.sort(state["t_s"])
        # complete from the first recorded sample: one every publish period of simulated time
        np.testing.assert_allclose(np.diff(t), 1.0 / TWO_DEVICE_RATE_HZ, atol=1e-6)
        joints = series[f"{ns}/joint_states"]  # matched on its own, so it may start a little later
        assert len(joints) >= 0.8 * TWO_DEVICE_RATE_HZ
        np.testing.assert_allclose(np.diff(np.sort(joints["stamp_s"])), 1.0 / TWO_DEVICE_RATE_HZ, atol=1e-6)
    devices = device_series(series)
    assert [d.namespace for d in devices] == ["/leg_left", "/leg_right"]
    assert plot_bag(bag, tmp_path / "two.png").stat().st_size > 20_000


def test_missed_samples_are_counted_from_the_publishers_sequence_numbers(tmp_path, domain):
    """A keep-last 1 publisher floods while the recorder is stopped (SIGSTOP): most of the flood
    never reaches it.  The recorder counts exactly what is missing (the first and last samples
    are acknowledged, so every loss lies between two received ones), and a second, complete
    publisher on the same topic adds no false gap (sequence numbers are per publisher)."""
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64

    bag, topic, n_flood = tmp_path / "bag", "/m/dcdea/stroke", 20_000
    with ros_context(domain) as node:
        flood = node.create_publisher(Float64, topic, QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        other = node.create_publisher(Float64, topic, QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        rec = recorder(domain, bag, "namespaces:=['/m']")
        rec.wait_for_line(f"recorder: matched {topic}", 60)
        wait_matched([flood, other])

        def send(pub, values):
            for v in values:
                pub.publish(Float64(data=float(v)))
            assert pub.wait_for_all_acked(Duration(seconds=30)), "recorder did not acknowledge"

        send(flood, [0])
        send(other, range(-1, -11, -1))
        rec.send_signal(signal.SIGSTOP)
        try:
            for i in range(1, n_flood + 1):
                flood.publish(Float64(data=float(i)))
        finally:
            rec.send_signal(signal.SIGCONT)
        send(flood, [n_flood + 1])
        send(other, range(-11, -21, -1))
        rec.send_signal(signal.SIGINT)
        assert rec.wait(30) == 0, rec.output
    got = bag_io.read_series(bag)[topic]["data"].tolist()
    flooded = [v for v in got if v >= 0]
    assert flooded == sorted(flooded) and flooded[0] == 0 and flooded[-1] == n_flood + 1
    assert [v for v in got if v < 0] == [float(v) for v in range(-1, -21, -1)]  # the other one: complete
    lost = n_flood + 2 - len(flooded)
    assert lost > 0, "the flood did not overrun the keep-last 1 publisher: the test shows nothing"
    custom = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["custom_data"]
    assert json.loads(custom["dcdea_ros.samples_missed"]) == {topic: lost}
    assert custom["dcdea_ros.samples_missed_total"] == str(lost)
    assert f"missed {lost} samples" in rec.output
    assert f"recorder: missed {lost} of {n_flood + 22} samples on {topic}" in rec.output


@pytest.mark.parametrize("value, text", [("0.0", "chunk_interval_s: 0.0 is outside [0.01, 3600]"),
                                         ("abc", "chunk_interval_s: 'abc' is not a float")])
def test_a_bad_chunk_interval_is_one_line_and_writes_nothing(tmp_path, domain, value, text):
    rec = recorder(domain, tmp_path / "bag", f"chunk_interval_s:={value}")
    assert rec.wait(60) == 1, rec.output
    errors = [line for line in rec.output.splitlines() if "error" in line.lower()]
    assert errors == [f"recorder: error: parameter {text}"], rec.output
    assert "Traceback" not in rec.output
    assert not (tmp_path / "bag").exists()


def test_an_integer_chunk_interval_is_taken_as_seconds(tmp_path, domain):
    rec = recorder(domain, tmp_path / "bag", "chunk_interval_s:=2")
    rec.wait_for_line("chunk interval 2 s", 60)
    assert rec.stop(signal.SIGINT) == 0, rec.output


def test_sparse_samples_are_recorded_and_the_parameter_services_answer_while_it_waits(tmp_path, domain):
    """The loop blocks in a wait set of the recording subscriptions and spins the executor only
    between waits: a sample published alone (acknowledged before the next) is recorded, and the
    node's parameter services (executor work) still answer while it waits for data."""
    from rcl_interfaces.srv import GetParameters
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64

    from dcdea_ros.testing import _spin_until

    # each lone sample's acknowledgement comes with the writer's next periodic heartbeat (Fast DDS's
    # default period, 3 s): the wait costs ~3 s per sample, so a few samples, each one alone
    bag, topic, n = tmp_path / "bag", "/q/dcdea/stroke", 10
    with ros_context(domain) as node:
        pub = node.create_publisher(Float64, topic, QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        rec = recorder(domain, bag, "namespaces:=['/q']", "chunk_interval_s:=0.5")
        rec.wait_for_line(f"recorder: matched {topic}", 60)
        client = node.create_client(GetParameters, "/dcdea_recorder/get_parameters")
        assert client.wait_for_service(timeout_sec=30), "the recorder's parameter service"
        for i in range(n):
            pub.publish(Float64(data=float(i)))
            assert pub.wait_for_all_acked(Duration(seconds=10)), "recorder did not acknowledge"
            if i % 4 == 0:
                future = client.call_async(GetParameters.Request(names=["storage", "chunk_interval_s"]))
                _spin_until(node, future.done, 10, "the recorder's answer to get_parameters")
                values = future.result().values
                assert [values[0].string_value, values[1].double_value] == ["mcap", 0.5]
        rec.send_signal(signal.SIGINT)
        assert rec.wait(30) == 0, rec.output
    assert bag_io.read_series(bag)[topic]["data"].tolist() == [float(i) for i in range(n)]
    assert "missed 0 samples" in rec.output
