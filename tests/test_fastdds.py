"""The Fast DDS profile of our programs (dcdea_ros.fastdds): when it applies, what it holds, and
that real programs start with it (and without it), talk and say which one they use."""

from __future__ import annotations

import signal
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from dcdea_ros import fastdds

ROOT = Path(__file__).resolve().parent.parent
BIG = 1 << 40  # free bytes on /dev/shm: plenty


def _decide(env: dict[str, str], tmp_path: Path, free: int = BIG):
    return fastdds.decide(dict(env), cwd=tmp_path, free_shm=free)


def test_applied_on_fast_dds_defaults_only(tmp_path):
    ours = fastdds.profile_path()
    assert ours.is_file()
    for env in ({}, {"RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}, {"RMW_IMPLEMENTATION": "rmw_fastrtps_dynamic_cpp"},
                {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, {"ROS_LOCALHOST_ONLY": "0"},
                {"FASTDDS_DEFAULT_PROFILES_FILE": str(ours)}):  # set by a parent program of ours
        path, why = _decide(env, tmp_path)
        assert path == ours and str(ours) in why, env
    refused = {
        "DCDEA_FASTDDS_PROFILE=off": {"DCDEA_FASTDDS_PROFILE": "off"},
        "is not Fast DDS": {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"},
        "FASTDDS_DEFAULT_PROFILES_FILE=/mine.xml": {"FASTDDS_DEFAULT_PROFILES_FILE": "/mine.xml"},
        "FASTRTPS_DEFAULT_PROFILES_FILE=/old.xml": {"FASTRTPS_DEFAULT_PROFILES_FILE": "/old.xml"},
        "ROS_LOCALHOST_ONLY=1": {"ROS_LOCALHOST_ONLY": "1"},
        "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST": {"ROS_AUTOMATIC_DISCOVERY_RANGE": "localhost"},
        "ROS_DISCOVERY_SERVER": {"ROS_DISCOVERY_SERVER": "127.0.0.1:11811"},
        "ROS_STATIC_PEERS": {"ROS_STATIC_PEERS": "192.168.0.2"},
        "no profile at": {"DCDEA_FASTDDS_PROFILE": str(tmp_path / "missing.xml")},
    }
    for words, env in refused.items():
        path, why = _decide(env, tmp_path)
        assert path is None and words in why, (env, why)
    path, why = _decide({}, tmp_path, free=64 << 20)  # a container's /dev/shm
    assert path is None and "/dev/shm has 64 MiB free" in why
    (tmp_path / "DEFAULT_FASTDDS_PROFILES.xml").write_text("<dds/>")
    path, why = _decide({}, tmp_path)
    assert path is None and "./DEFAULT_FASTDDS_PROFILES.xml" in why
    mine = tmp_path / "mine.xml"
    mine.write_text("<dds/>")
    (tmp_path / "DEFAULT_FASTDDS_PROFILES.xml").unlink()
    path, why = _decide({"DCDEA_FASTDDS_PROFILE": str(mine)}, tmp_path)
    assert path == mine


def test_apply_sets_the_variable_for_this_process_and_says_so(tmp_path, monkeypatch):
    env: dict[str, str] = {}
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(fastdds, "_free_shm_bytes", lambda: BIG)
    assert fastdds.apply_profile(env) == fastdds.profile_path()
    assert env["FASTDDS_DEFAULT_PROFILES_FILE"] == str(fastdds.profile_path())
    assert fastdds.apply_profile(env) == fastdds.profile_path()  # idempotent
    assert fastdds.last_decision().startswith("Fast DDS profile ")
    env = {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}
    assert fastdds.apply_profile(env) is None and "FASTDDS_DEFAULT_PROFILES_FILE" not in env
    assert "is not Fast DDS" in fastdds.last_decision()


def test_the_profile_keeps_the_default_transports_with_a_larger_segment_and_queue():
    ns = {"d": "http://www.eprosima.com"}
    root = ET.parse(fastdds.profile_path()).getroot()
    descriptors = {d.findtext("d:transport_id", namespaces=ns): d
                   for d in root.iterfind(".//d:transport_descriptor", ns)}
    kinds = sorted(d.findtext("d:type", namespaces=ns) for d in descriptors.values())
    assert kinds == ["SHM", "UDPv4"]  # Fast DDS's builtin default set
    shm = next(d for d in descriptors.values() if d.findtext("d:type", namespaces=ns) == "SHM")
    assert int(shm.findtext("d:segment_size", namespaces=ns)) == 8 << 20
    assert int(shm.findtext("d:port_queue_capacity", namespaces=ns)) == 8192
    participant = root.find(".//d:participant", ns)
    assert participant.get("is_default_profile") == "true"
    used = [t.text for t in participant.iterfind(".//d:userTransports/d:transport_id", ns)]
    assert sorted(used) == sorted(descriptors)
    assert participant.findtext(".//d:useBuiltinTransports", namespaces=ns) == "false"
    assert (ROOT / "config" / "dds" / fastdds.PROFILE_NAME).is_file()  # installed with config/ (setup.py)


def test_the_default_data_writer_suppresses_nacks_for_10_ms():
    ns = {"d": "http://www.eprosima.com"}
    root = ET.parse(fastdds.profile_path()).getroot()
    writers = [w for w in root.iterfind(".//d:data_writer", ns) if w.get("is_default_profile") == "true"]
    assert len(writers) == 1
    duration = writers[0].find("d:times/d:nack_supression_duration", ns)
    assert int(duration.findtext("d:sec", namespaces=ns)) == 0
    assert int(duration.findtext("d:nanosec", namespaces=ns)) == 10_000_000


@pytest.mark.ros
@pytest.mark.parametrize("profile", ["ours", "off"])
def test_sim_node_and_recorder_run_and_talk_with_and_without_the_profile(profile, tmp_path):
    """Both ends on the profile (the default here) or both on Fast DDS's defaults: sim_node says
    which in its log, and the recorder gets its outputs into a bag."""
    pytest.importorskip("rclpy")
    from dcdea_ros import bag_io
    from dcdea_ros.testing import RosProcess, claim_domain_id

    env = {"DCDEA_FASTDDS_PROFILE": "off"} if profile == "off" else {}
    expected = "transport: Fast DDS defaults" if profile == "off" else "transport: Fast DDS profile"
    bag = tmp_path / "bag"
    with claim_domain_id() as claim:
        sim = RosProcess([sys.executable, "-m", "dcdea_ros.sim_node"], claim.domain_id, env=env, cwd=tmp_path)
        rec = RosProcess([sys.executable, "-m", "dcdea_ros.recorder", "--ros-args", "-p", f"output:={bag}"],
                         claim.domain_id, env=env, cwd=tmp_path)
        try:
            sim.wait_for_line(expected, 120)
            rec.wait_for_line(expected, 120)
            rec.wait_for_line("recorder: matched /dcdea/state", 120)
            time.sleep(1.0)
        finally:
            assert rec.stop(signal.SIGINT, timeout_s=30) == 0, "\n".join(rec.lines[-20:])
            assert sim.stop(signal.SIGINT, timeout_s=30) == 0, "\n".join(sim.lines[-20:])
    counts = bag_io.bag_summary(bag)["topics"]
    assert counts.get("/dcdea/state", 0) > 50, counts
    for proc in (sim, rec):  # Fast DDS parsed the whole profile (an unknown element drops the file)
        assert "XMLPARSER" not in proc.output, proc.output
    # sim_node publishes CDR bytes of its own (msg_defs.wire): the mcap + mcap_ros2 readers decode
    # every message of the bag, the same number per topic as rosbags counts
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from msg_defs.interface import ROD_JOINT_NAME

    decoded: dict[str, int] = {}
    with open(next(bag.glob("*.mcap")), "rb") as f:
        for _schema, channel, _message, msg in make_reader(f, decoder_factories=[DecoderFactory()]) \
                .iter_decoded_messages():
            decoded[channel.topic] = decoded.get(channel.topic, 0) + 1
            if channel.topic == "/dcdea/rod_state":
                assert list(msg.name) == [ROD_JOINT_NAME] and len(msg.position) == 1
    assert decoded == {k: v for k, v in counts.items() if v}, (decoded, counts)
