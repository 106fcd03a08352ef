"""bench_recorder: what the recorder costs and what it loses (a program, not a test).

``python -m dcdea_ros.bench_recorder [--devices 1 2] [--rate-hz 1000] [--duration-s 10]``

For each number of devices, in a private ROS domain: starts the recorder on its defaults
(``namespaces`` = the devices), then one synthetic device process per namespace that publishes
what sim_node publishes on its output topics (11 ``std_msgs/Float64`` scalars, ``rod_state`` and
``joint_states`` as ``sensor_msgs/JointState``, ``dcdea/state`` as ``Float64MultiArray``, and
``/clock`` from the first device: 15 topics for one device, 29 for two), with the device's QoS
(reliable, keep-last 1000), at ``--rate-hz`` on every topic for ``--duration-s``.  Each sample
carries its index, so the bag tells exactly which ones are missing.  Prints and writes
(``out/bench_recorder/results.csv``, ``results.json``):

* offered rate (messages per wall second the devices achieved), recorder CPU [cores] over the
  publishing window, messages per second per core of recorder CPU (messages written / CPU
  seconds from the first sample to the recorder's exit, drain and close included);
* samples lost (published - in the bag, from the indices) and the recorder's own count of
  missed samples (bag custom data ``dcdea_ros.samples_missed_total``): the two should agree;
* microseconds of recorder CPU per message, and messages per wake-up (the recorder's count of
  waits that returned with data, from its last line): at low rates (``--rate-hz 100``) the
  per-wake-up cost dominates.

Quote it with the load average (printed): the recorder shares the machine with the publishers.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dcdea_ros.testing import claim_domain_id, ros_env

__all__ = ["main", "run_case", "publish_device"]


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def publish_device(namespace: str, rate_hz: float, duration_s: float, with_clock: bool) -> int:
    """The synthetic device (run in its own process): publish every output topic at ``rate_hz``.

    Waits until every publisher is matched, prints ``start``, publishes ``rate_hz * duration_s``
    samples per topic on a fixed schedule (late ticks are caught up, so the count is exact),
    waits until the recorder acknowledged them and prints ``published <n> <wall seconds>``."""
    import rclpy
    from rclpy.duration import Duration
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

    from msg_defs import interface as api
    from msg_defs.qos import qos_for

    from dcdea_ros.fastdds import apply_profile

    apply_profile()  # as sim_node does (dcdea_ros.fastdds)
    rclpy.init()
    node = rclpy.create_node("bench_device", namespace=namespace)
    pubs = []  # (publisher, message, setter)
    for spec in api.topics_by_direction("out"):
        if spec.key == "diagnostics" or (spec.key == "clock" and not with_clock):
            continue
        name = api.absolute_name(namespace, spec.name)
        pub = node.create_publisher(rclpy_type(spec.type_name), name, qos_for(spec))
        if spec.type_name == "std_msgs/msg/Float64":
            msg = Float64()
            pubs.append((pub, msg, lambda m, k: setattr(m, "data", float(k))))
        elif spec.type_name == "sensor_msgs/msg/JointState":
            msg = JointState(name=[api.KNEE_JOINT_NAME], position=[0.0], velocity=[0.0], effort=[0.0])
            msg.header.frame_id = api.BASE_FRAME_ID if spec.key == "rod_state" else ""

            def set_joint(m, k):
                m.position[0] = float(k)
                m.header.stamp.sec, m.header.stamp.nanosec = divmod(k, 1000)[0], (k % 1000) * 1_000_000
            pubs.append((pub, msg, set_joint))
        elif spec.type_name == "std_msgs/msg/Float64MultiArray":
            labels = [label for label, _ in api.STATE_FIELDS]
            msg = Float64MultiArray(data=[0.0] * len(labels))
            msg.layout.dim = [MultiArrayDimension(label=",".join(labels), size=len(labels), stride=len(labels))]

            def set_state(m, k):
                m.data[0] = float(k)
            pubs.append((pub, msg, set_state))
        else:  # /clock
            msg = Clock()

            def set_clock(m, k):
                m.clock.sec, m.clock.nanosec = divmod(k, 1000)[0], (k % 1000) * 1_000_000
            pubs.append((pub, msg, set_clock))
    deadline = time.monotonic() + 60.0
    while not all(p.get_subscription_count() > 0 for p, _, _ in pubs):
        if time.monotonic() > deadline:
            print("error: the recorder did not match", flush=True)
            return 1
        time.sleep(0.01)
    n = int(round(rate_hz * duration_s))
    period = 1.0 / rate_hz
    print("start", flush=True)
    t0 = time.monotonic()
    k = 0
    while k < n:
        due = min(n, int((time.monotonic() - t0) / period) + 1)
        while k < due:
            for pub, msg, setter in pubs:
                setter(msg, k)
                pub.publish(msg)
            k += 1
        sleep = t0 + k * period - time.monotonic()
        if sleep > 0:
            time.sleep(sleep)
    wall = time.monotonic() - t0
    for pub, _, _ in pubs:
        pub.wait_for_all_acked(Duration(seconds=30))
    print(f"published {n} {wall:.3f} {len(pubs)}", flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def rclpy_type(type_name: str) -> type:
    from dcdea_ros.bag_io import rclpy_message_class

    return rclpy_message_class(type_name)


def _lines(path: Path) -> list[str]:
    try:
        return path.read_text().splitlines()
    except OSError:
        return []


def _wait_line(path: Path, prefix: str, timeout_s: float, proc: subprocess.Popen) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for line in _lines(path):
            if line.startswith(prefix):
                return line
        if proc.poll() is not None:
            break
        time.sleep(0.02)
    raise RuntimeError(f"no '{prefix}' line from {proc.args}:\n" + "\n".join(_lines(path)[-20:]))


def run_case(devices: int, rate_hz: float, duration_s: float, storage: str, workdir: Path,
             profile: str | None = None, source: str = "synthetic") -> dict:
    """One measurement: ``devices`` synthetic devices (or real sim_nodes) at ``rate_hz``, one recorder."""
    from dcdea_ros import bag_io

    namespaces = [f"/bench_dev{i}" for i in range(devices)]
    bag = workdir / f"bag_{devices}dev_{int(rate_hz)}hz_{storage}"
    with claim_domain_id() as claim:
        env = ros_env(claim.domain_id)
        rec_log = workdir / f"recorder_{devices}.log"
        prof = ["-m", "cProfile", "-o", f"{profile}.{devices}"] if profile else []
        rec = subprocess.Popen(
            [sys.executable, *prof, "-m", "dcdea_ros.recorder", "--ros-args", "-p", f"output:={bag}",
             "-p", f"storage:={storage}", "-p", "namespaces:=[" + ",".join(f"'{n}'" for n in namespaces) + "]"],
            env=env, stdout=rec_log.open("w"), stderr=subprocess.STDOUT)
        devs, logs = [], []
        try:
            for i, ns in enumerate(namespaces):
                logs.append(workdir / f"device_{devices}_{i}.log")
                if source == "sim_node":
                    argv = [sys.executable, "-m", "dcdea_ros.sim_node", "--ros-args", "-r", f"__ns:={ns}",
                            "-p", f"control_rate_hz:={max(1000.0, rate_hz)}", "-p", f"publish_rate_hz:={rate_hz}",
                            "-p", f"publish_clock:={'true' if i == 0 else 'false'}"]
                else:
                    argv = [sys.executable, "-m", "dcdea_ros.bench_recorder", "--publish", ns, "--rate-hz",
                            str(rate_hz), "--duration-s", str(duration_s)] + (["--clock"] if i == 0 else [])
                devs.append(subprocess.Popen(argv, env=env, stdout=logs[-1].open("w"), stderr=subprocess.STDOUT))
            if source == "sim_node":
                for ns in namespaces:
                    _wait_line(rec_log, f"recorder: matched {ns}/dcdea/state", 120, rec)
                cpu0, wall0 = _cpu_seconds(rec.pid), time.monotonic()
                time.sleep(duration_s)
                cpu1, wall1 = _cpu_seconds(rec.pid), time.monotonic()
                for dev in devs:
                    dev.send_signal(signal.SIGINT)
                done = []
            else:
                for dev, log in zip(devs, logs):
                    _wait_line(log, "start", 120, dev)
                cpu0, wall0 = _cpu_seconds(rec.pid), time.monotonic()
                done = [_wait_line(log, "published", duration_s * 10 + 120, dev) for dev, log in zip(devs, logs)]
                cpu1, wall1 = _cpu_seconds(rec.pid), time.monotonic()
            for dev in devs:
                dev.wait(60)
            if rec.poll() is not None:
                raise RuntimeError(f"recorder exited {rec.returncode} early:\n" + "\n".join(_lines(rec_log)[-20:]))
            rec.send_signal(signal.SIGINT)
            _pid, status, usage = os.wait4(rec.pid, 0)
            rec.returncode = os.waitstatus_to_exitcode(status)
        finally:
            for p in devs + [rec]:
                if p.poll() is None:
                    p.kill()
                    p.wait()
    if rec.returncode != 0:
        raise RuntimeError(f"recorder exited {rec.returncode}:\n" + "\n".join(_lines(rec_log)[-20:]))
    cpu_end = usage.ru_utime + usage.ru_stime
    summary = bag_io.bag_summary(bag)
    in_bag = summary["messages"]
    meta = _custom_data(bag)
    missed_counted = int(meta.get("dcdea_ros.samples_missed_total", "-1"))
    wakeups = next((int(line.rsplit(";", 1)[1].split()[0]) for line in _lines(rec_log)
                    if line.startswith("recorder: wrote") and line.endswith(" wake-ups")), -1)
    if done:
        per_topic = int(done[0].split()[1])
        pub_wall = max(float(d.split()[2]) for d in done)
        topics = sum(int(d.split()[3]) for d in done)
        published = per_topic * topics
    else:  # sim_node: what it published is what arrived plus what the recorder counted missing
        topics = len(summary["topics"])
        published = in_bag + missed_counted
        pub_wall = wall1 - wall0  # (the bag also holds the start-up and the shutdown)
    row = {
        "source": source, "devices": devices, "topics": topics, "rate_hz": rate_hz, "duration_s": duration_s,
        "storage": storage,
        "published": published, "offered_msg_per_s": published / pub_wall, "in_bag": in_bag,
        "lost": published - in_bag, "missed_counted": missed_counted,
        "recorder_cores": (cpu1 - cpu0) / (wall1 - wall0),
        "msg_per_s_per_core": in_bag / max(cpu_end - cpu0, 1e-9),
        "us_cpu_per_msg": 1e6 * (cpu_end - cpu0) / max(in_bag, 1),
        "wakeups": wakeups, "msg_per_wakeup": in_bag / wakeups if wakeups > 0 else float("nan"),
        "bag_mb": summary["bytes"] / 1e6,
    }
    return row


def _custom_data(bag: Path) -> dict:
    import yaml

    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return info.get("custom_data") or {}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dcdea_ros.bench_recorder", description=__doc__.split("\n\n")[0])
    ap.add_argument("--devices", type=int, nargs="+", default=[1, 2], help="numbers of devices to run (one case each)")
    ap.add_argument("--rate-hz", type=float, default=1000.0, help="publish rate of every topic [Hz]")
    ap.add_argument("--duration-s", type=float, default=10.0, help="publishing time per case [s]")
    ap.add_argument("--storage", default="mcap", choices=["mcap", "sqlite3"])
    ap.add_argument("--source", default="synthetic", choices=["synthetic", "sim_node"],
                    help="synthetic devices (indexed samples: exact loss), or real sim_nodes at "
                         "publish_rate_hz = --rate-hz (loss = the recorder's own count)")
    ap.add_argument("--out", default="out/bench_recorder", help="directory for results.csv / results.json")
    ap.add_argument("--keep-bags", action="store_true", help="keep the bags (under --out)")
    ap.add_argument("--profile", metavar="FILE", help="run the recorder under cProfile, stats to FILE.<devices>")
    ap.add_argument("--publish", metavar="NAMESPACE", help=argparse.SUPPRESS)  # the synthetic device process
    ap.add_argument("--clock", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.publish:
        return publish_device(args.publish, args.rate_hz, args.duration_s, args.clock)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory(dir=out if args.keep_bags else None) as tmp:
        work = out if args.keep_bags else Path(tmp)
        for n in args.devices:
            rows.append(run_case(n, args.rate_hz, args.duration_s, args.storage, work, args.profile, args.source))
            r = rows[-1]
            print(f"{n} device(s), {r['topics']} topics at {r['rate_hz']:g} Hz: offered {r['offered_msg_per_s']:.0f} "
                  f"msg/s, recorder {r['recorder_cores']:.2f} cores, {r['msg_per_s_per_core']:.0f} msg/s per core, "
                  f"lost {r['lost']} (counted {r['missed_counted']}), {r['us_cpu_per_msg']:.1f} us CPU/msg, "
                  f"{r['msg_per_wakeup']:.1f} msg per wake-up", flush=True)
    load = os.getloadavg()
    print(f"\nload average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    cols = ["devices", "topics", "rate_hz", "offered_msg_per_s", "in_bag", "lost", "missed_counted", "recorder_cores",
            "msg_per_s_per_core", "us_cpu_per_msg", "msg_per_wakeup", "bag_mb"]
    print(" | ".join(cols))
    for r in rows:
        print(" | ".join(f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c]) for c in cols))
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (out / "results.json").write_text(json.dumps({"load_average": load, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
