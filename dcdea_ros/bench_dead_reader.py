"""bench_dead_reader: what a killed reliable subscriber costs a running device (a program, not a test).

    python -m dcdea_ros.bench_dead_reader [--victim probe|recorder|none] [--signal KILL|INT]
                                          [--before-s 5] [--after-s 30] [--profile on|off]

Starts ``sim_node`` (free-running, real time, ``--control-rate-hz`` default 1000, every output
topic at ``--publish-rate-hz`` default 250) in a private ROS domain, and a **victim**: a reliable
subscriber of every output topic, either a plain rclpy probe (``probe``, this module in another
process) or the recorder (``recorder``). Once the victim is matched it runs ``--before-s``, then
the victim is killed with ``--signal`` (SIGKILL by default: no goodbye to the DDS graph, its
shared-memory ports left behind), and the device is watched ``--after-s`` more.

Each row is one diagnostics report of the device (1 Hz, wall clock), placed by its own stamp (a
report delivered late still counts for its second): the steps per wall second over its window, the
resyncs and overruns since the previous report, the CPU share of the stepping thread
(``dcdea_step``, from /proc schedstat) and of the whole node (sampled every wall second, the sample
nearest the report's window), and the load average. The summary gives, after the kill: the fewest
steps in a second, the resyncs, and whether the target holds (>= ``--min-steps-fraction`` x the
control rate in every report after the kill, at most ``--max-resyncs`` resyncs).

``--profile off`` runs every process on Fast DDS's defaults (``DCDEA_FASTDDS_PROFILE=off``);
``--sim-param name:=value`` passes more parameters to sim_node (repeatable).

Prints a table and writes ``reports.csv`` and ``summary.json`` under ``--out`` (default
``out/bench_dead_reader``).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import tempfile
import time
from pathlib import Path
from typing import Any

from dcdea_ros.bench_ros import _thread_cpu_seconds, process_cpu_seconds

__all__ = ["main", "run"]

STEPPING_THREAD = "dcdea_step"
VICTIMS = ("probe", "recorder", "none")
SIGNALS = {"KILL": signal.SIGKILL, "INT": signal.SIGINT, "TERM": signal.SIGTERM}


def _probe(domain: int) -> int:
    """The probe victim: a reliable subscriber of every output topic, in this process, until killed."""
    from dcdea_ros.fastdds import apply_profile

    apply_profile()
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from dcdea_ros.bag_io import rclpy_message_class
    from msg_defs.interface import TOPICS
    from msg_defs.qos import qos_for

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("dcdea_dead_reader_probe", context=ctx)
    received = [0]

    def count(_msg) -> None:
        received[0] += 1

    subs = [node.create_subscription(rclpy_message_class(t.type_name), t.name, count, qos_for(t), raw=True)
            for t in TOPICS if t.direction == "out" and t.key not in ("diagnostics", "clock")]
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    announced = False
    while ctx.ok():
        ex.spin_once(timeout_sec=0.1)
        if not announced and received[0] and all(s.get_publisher_count() for s in subs):
            print(f"probe: matched {len(subs)} topics", flush=True)
            announced = True
    return 0


def _summary_of(reports: list[dict[str, Any]], control_rate_hz: float, min_fraction: float,
                max_resyncs: int) -> dict[str, Any]:
    after = [r for r in reports if r["t_after_kill_s"] > 0]
    before = [r for r in reports if r["t_after_kill_s"] <= 0]
    if not after:
        return {"reports_after_kill": 0, "target_met": False}
    min_steps = min(r["steps_per_s"] for r in after)
    resyncs = sum(r["resyncs"] for r in after)
    return {
        "reports_before_kill": len(before), "reports_after_kill": len(after),
        "steps_per_s_before_median": _median([r["steps_per_s"] for r in before]),
        "steps_per_s_after_min": min_steps,
        "steps_per_s_after_median": _median([r["steps_per_s"] for r in after]),
        "seconds_after_kill_below_target": sum(r["steps_per_s"] < min_fraction * control_rate_hz for r in after),
        "resyncs_after_kill": resyncs,
        "overruns_after_kill": sum(r["overruns"] for r in after),
        "output_instants_dropped_after_kill": sum(r["outputs_dropped"] for r in after),
        "step_thread_cpu_before_median": _median([r["step_thread_cpu"] for r in before]),
        "step_thread_cpu_after_max": max(r["step_thread_cpu"] for r in after),
        "step_thread_cpu_after_median": _median([r["step_thread_cpu"] for r in after]),
        "target": f"steps/s >= {min_fraction:g} x {control_rate_hz:g} in every report after the kill, "
                  f"resyncs <= {max_resyncs}",
        "target_met": min_steps >= min_fraction * control_rate_hz and resyncs <= max_resyncs,
    }


def _median(values: list[float]) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


def run(args) -> dict[str, Any]:
    """One run: start the device and the victim, kill it, watch the reports; the rows and summary."""
    from dcdea_ros.fastdds import apply_profile
    from dcdea_ros.testing import RosProcess, claim_domain_id

    extra_env = {"DCDEA_FASTDDS_PROFILE": "off"} if args.profile == "off" else {}
    os.environ.update(extra_env)
    apply_profile()
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor

    from msg_defs.interface import topic
    from msg_defs.qos import qos_for

    reports: list[dict[str, Any]] = []
    diags: list[tuple[float, dict[str, str]]] = []
    with claim_domain_id() as claim, tempfile.TemporaryDirectory(prefix="dcdea_dead_reader_") as tmp:
        d = claim.domain_id
        sim_args = ["--ros-args", "-p", f"control_rate_hz:={float(args.control_rate_hz)}",
                    "-p", f"publish_rate_hz:={float(args.publish_rate_hz)}", "-p", "command_timeout_s:=0.0",
                    "-p", "diagnostics_rate_hz:=1.0", "-p", f"scene:={args.scene}"]
        for p in args.sim_param:
            sim_args += ["-p", p]
        sim_env = dict(extra_env, DCDEA_PUBLISH_THREAD="1" if args.publish_thread == "on" else "0",
                       **dict(kv.split("=", 1) for kv in args.sim_env))
        sim = RosProcess.python_module("dcdea_ros.sim_node", d, *sim_args, env=sim_env)
        victim = None
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=d)
        node = rclpy.create_node("dcdea_dead_reader_bench", context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)

        def on_diag(msg) -> None:
            values: dict[str, str] = {}
            for st in msg.status:
                if st.name.endswith(": simulator"):
                    values.update({kv.key: kv.value for kv in st.values})
                    values["_level"] = str(int.from_bytes(st.level, "little") if isinstance(st.level, bytes)
                                           else int(st.level))
            if values:  # the report's own wall time (the node stamps diagnostics with the wall clock)
                values["_stamp_s"] = str(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)
                diags.append((time.monotonic(), values))

        node.create_subscription(DiagnosticArray, topic("diagnostics").name, on_diag, qos_for(topic("diagnostics")))

        def spin_for(seconds: float) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                if not sim.alive:
                    raise RuntimeError(f"sim_node exited:\n{sim.output[-3000:]}")
                ex.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

        try:
            sim.wait_for_line("transport:" if args.profile != "off" else "scene ", 120)
            if args.victim == "probe":
                victim = RosProcess.python_module("dcdea_ros.bench_dead_reader", d, "--probe", str(d), env=extra_env)
                victim.wait_for_line("probe: matched", 60)
            elif args.victim == "recorder":
                victim = RosProcess.python_module("dcdea_ros.recorder", d, "--ros-args",
                                                  "-p", f"output:={Path(tmp) / 'bag'}", "-p", "namespaces:=['/']",
                                                  "-p", "discover:=false", env=extra_env)
                victim.wait_for_line("recorder: matched /dcdea/state", 60)
            while not diags:
                spin_for(0.1)
            pid = sim.proc.pid
            spin_for(2.0)  # settle: discovery traffic of the victim's match
            n0 = len(diags)
            kill_at = time.monotonic() + args.before_s
            killed = False
            # CPU and load, sampled every wall second: (wall time, stepping thread, node, load)
            samples: list[tuple[float, float, float, float]] = []
            last_threads, last_cpu, last_t = _thread_cpu_seconds(pid), process_cpu_seconds(pid), time.monotonic()
            end = kill_at + args.after_s
            while time.monotonic() < end:
                if not killed and time.monotonic() >= kill_at:
                    if victim is not None:
                        victim.send_signal(SIGNALS[args.signal])
                    kill_at, end, killed = time.monotonic(), time.monotonic() + args.after_s, True
                    kill_wall = time.time()
                spin_for(0.02)
                now = time.monotonic()
                if now - last_t >= 1.0:
                    threads, cpu = _thread_cpu_seconds(pid), process_cpu_seconds(pid)
                    span = now - last_t
                    step_cpu = (threads.get(STEPPING_THREAD, 0.0) - last_threads.get(STEPPING_THREAD, 0.0)) / span
                    samples.append((time.time() - span / 2, step_cpu, (cpu - last_cpu) / span, os.getloadavg()[0]))
                    last_threads, last_cpu, last_t = threads, cpu, now
            # reports computed inside the window but delivered late (a stalled writer) still count
            late_until = time.monotonic() + args.late_s
            while time.monotonic() < late_until and float(diags[-1][1]["_stamp_s"]) < kill_wall + args.after_s - 1:
                spin_for(0.1)
            prev = diags[n0 - 1][1]
            for i in range(n0, len(diags)):
                t_rx, v = diags[i]
                stamp = float(v["_stamp_s"])
                near = min(samples, key=lambda x: abs(x[0] - (stamp - 0.5)), default=None)  # mid-window
                step_cpu, node_cpu, load = near[1:] if near is not None else (float("nan"),) * 3
                reports.append({
                    "t_after_kill_s": round(float(v["_stamp_s"]) - kill_wall, 2),
                    "delivered_late_s": round(t_rx - kill_at - (float(v["_stamp_s"]) - kill_wall), 2),
                    "steps_per_s": float(v["achieved_steps_per_wall_s"]),
                    "resyncs": int(v["resyncs"]) - int(prev["resyncs"]),
                    "overruns": int(v["overruns"]) - int(prev["overruns"]),
                    "lateness_max_ms": float(v["lateness_window_max_ms"]),
                    "outputs_dropped": int(v.get("publish_instants_dropped", 0))
                    - int(prev.get("publish_instants_dropped", 0)),
                    "step_thread_cpu": round(step_cpu, 3), "node_cpu": round(node_cpu, 3),
                    "level": int(v["_level"]), "load_1m": round(load, 2),
                })
                prev = v
        finally:
            if victim is not None and victim.alive:
                victim.stop(signal.SIGKILL)
            sim.stop(signal.SIGINT)
            ex.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=ctx)
    summary = _summary_of(reports, args.control_rate_hz, args.min_steps_fraction, args.max_resyncs)
    summary.update({"victim": args.victim, "signal": args.signal, "profile": args.profile,
                    "control_rate_hz": args.control_rate_hz, "publish_rate_hz": args.publish_rate_hz,
                    "sim_params": list(args.sim_param), "sim_env": list(args.sim_env),
                    "publish_thread": args.publish_thread,
                    "load_avg": [round(x, 2) for x in os.getloadavg()],
                    "cpus": os.cpu_count()})
    return {"reports": reports, "summary": summary}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_dead_reader", description=__doc__.split("\n\n")[0])
    ap.add_argument("--victim", choices=VICTIMS, default="probe")
    ap.add_argument("--signal", choices=tuple(SIGNALS), default="KILL")
    ap.add_argument("--before-s", type=float, default=5.0, help="wall seconds watched before the kill")
    ap.add_argument("--after-s", type=float, default=30.0, help="wall seconds watched after the kill")
    ap.add_argument("--late-s", type=float, default=10.0,
                    help="wall seconds to wait after the window for reports delivered late")
    ap.add_argument("--control-rate-hz", type=float, default=1000.0)
    ap.add_argument("--publish-rate-hz", type=float, default=250.0)
    ap.add_argument("--scene", default="leg_energy_recovery")
    ap.add_argument("--profile", choices=("on", "off"), default="on",
                    help="our Fast DDS profile (on, when Fast DDS is on its defaults) or Fast DDS's defaults")
    ap.add_argument("--sim-param", action="append", default=[], metavar="NAME:=VALUE")
    ap.add_argument("--publish-thread", choices=("on", "off"), default="on",
                    help="sim_node publishes from a sending thread (the default) or its stepping thread "
                         "(DCDEA_PUBLISH_THREAD=0)")
    ap.add_argument("--sim-env", action="append", default=[], metavar="NAME=VALUE",
                    help="an environment variable of sim_node only (repeatable)")
    ap.add_argument("--min-steps-fraction", type=float, default=0.99)
    ap.add_argument("--max-resyncs", type=int, default=1)
    ap.add_argument("--out", default="out/bench_dead_reader")
    ap.add_argument("--probe", type=int, metavar="DOMAIN", help=argparse.SUPPRESS)  # the probe victim itself
    args = ap.parse_args(argv)
    if args.probe is not None:
        return _probe(args.probe)
    res = run(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = res["reports"]
    if rows:
        with open(out / "reports.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        cols = list(rows[0])
        print("  ".join(f"{c:>15s}" for c in cols))
        for r in rows:
            print("  ".join(f"{r[c]:>15}" for c in cols))
    (out / "summary.json").write_text(json.dumps(res["summary"], indent=2))
    print()
    for k, v in res["summary"].items():
        print(f"{k:32s} {v}")
    print(f"\nwritten: {out / 'reports.csv'}, {out / 'summary.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
