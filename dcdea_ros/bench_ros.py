"""bench_ros: real-time figures of sim_node across processes (a program, not a test).

Starts ``sim_node`` as a separate process in a private ROS domain, drives it from this process
with top-voltage commands that change every ``--command-period-s`` (alternating two levels, so
every change is visible in the published ``top_supply_voltage_v``), and reports over
``--duration-s`` (default 60 s) at ``--control-rate-hz`` (default 1000):

* achieved control rate (steps per wall second) and publish rate (state messages received);
* step jitter: lateness of each step against the clock-locked schedule, and the error of the
  wake-to-wake period (p50 / p99 / max, from the node's own histograms in diagnostics);
* overruns (wakes that found more than one step due), overrun steps and resyncs;
* CPU share of the sim_node process (/proc utime + stime over wall time; 1.0 = one core);
* the machine's own jitter in the same window: a bare Python 1 kHz sleep loop (no ROS) run
  alongside, so that a loaded machine is told apart from the node; its CPU share too, the cost
  of the wakes alone (on the 2-vCPU Firecracker VM of our CI, ~80 us of CPU per wake);
* the wake penalty: CPU time of one sim_core step + outputs, warm and right after a 0.5 ms sleep
  (on that VM the same work costs ~4x more after a wake);
* command-to-state latency across processes: (a) to the simulated instant that first reflects
  the command (node stamp epoch + t_s - send time), (b) end to end, until this process receives
  the first published state carrying it (includes waiting for the next publish instant).

Prints a table and writes ``bench_ros.csv`` and ``bench_ros.json`` under ``--out`` (default
``out/bench_ros``).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from dcdea_ros.testing import claim_domain_id

__all__ = ["main", "process_cpu_seconds", "run_bench", "wake_penalty"]


def process_cpu_seconds(pid: int) -> float:
    """utime + stime of a live process [s] (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _thread_cpu_seconds(pid: int) -> dict[str, float]:
    """CPU seconds per OS thread name (summed over threads of one name), from schedstat (ns)."""
    out: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (task / "comm").read_text().strip()
            ns = int((task / "schedstat").read_text().split()[0])
        except (OSError, ValueError, IndexError):
            continue  # a thread that ended, or no schedstat on this kernel
        out[name] = out.get(name, 0.0) + ns * 1e-9
    return out


_BASELINE = '''
import json, sys, time
period, duration = float(sys.argv[1]), float(sys.argv[2])
late = []
c0 = time.process_time()
t0 = nxt = time.monotonic()
while nxt - t0 < duration:
    nxt += period
    d = nxt - time.monotonic()
    if d > 0:
        time.sleep(d)
    late.append(time.monotonic() - nxt)
cpu = (time.process_time() - c0) / (time.monotonic() - t0)
late.sort()
n = len(late)
print(json.dumps({"p50_ms": late[n // 2] * 1e3, "p99_ms": late[int(0.99 * (n - 1))] * 1e3, "max_ms": late[-1] * 1e3,
                  "cpu_share": cpu}))
'''


def wake_penalty(scene: str, solver: str = "ros2", dt_s: float = 1e-3, n: int = 2000, sleep_s: float = 5e-4) -> dict:
    """CPU time of one core step + outputs, warm (back to back) and right after a ``sleep_s`` sleep.

    The node sleeps before every step; on a VM a wake can leave caches, TLB and branch predictors
    cold, and the same work then costs several times more. This is what that costs here, with no
    ROS involved (thread CPU time around the work only; the sleep itself is not counted).
    """
    from sim_core.scene import load_scene
    from sim_core.simulator import Simulator

    sim = Simulator(load_scene(scene), solver=solver)
    u = np.array([3000.0, 0.0])
    for _ in range(n):  # compile and settle
        sim.step(u, dt_s)
    result = {}
    for mode in ("warm", "after_sleep"):
        total = 0.0
        for _ in range(n):
            if mode == "after_sleep":
                time.sleep(sleep_s)
            t0 = time.thread_time()
            sim.step(u, dt_s)
            sim.outputs()
            total += time.thread_time() - t0
        result[f"core_step_cpu_{mode}_us"] = round(total / n * 1e6, 2)
    return result


def _pct(values, q):
    return float(np.percentile(values, q)) if len(values) else float("nan")


def run_bench(args) -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64, Float64MultiArray

    from msg_defs.interface import QosSpec, topic
    from msg_defs.qos import qos_for, to_qos_profile

    claim = claim_domain_id(range(1, 101))
    domain = claim.domain_id
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    log = open(out_dir / "sim_node.log", "w")
    cmd = [sys.executable, "-m", "dcdea_ros.sim_node", "--ros-args", "-p", f"scene:={args.scene}",
           "-p", f"control_rate_hz:={float(args.control_rate_hz)}",
           "-p", f"publish_rate_hz:={float(args.publish_rate_hz)}",
           "-p", "command_timeout_s:=0.0", "-p", f"realtime_priority:={int(args.realtime_priority)}",
           "-p", "diagnostics_rate_hz:=1.0"]
    proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("dcdea_bench", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    received = []  # (wall_ns receive, t_s, top_supply)
    diags = []  # (wall monotonic, {key: value})

    def on_state(msg):
        received.append((time.time_ns(), msg.data[0], msg.data[3]))

    def on_diag(msg):
        values = {}
        for st in msg.status:
            values.update({kv.key: kv.value for kv in st.values})
        diags.append((time.monotonic(), values))

    node.create_subscription(Float64MultiArray, topic("state").name, on_state,
                             to_qos_profile(QosSpec("reliable", 20000)))
    node.create_subscription(DiagnosticArray, topic("diagnostics").name, on_diag, qos_for(topic("diagnostics")))
    pub = node.create_publisher(Float64, topic("top_voltage_cmd").name, qos_for(topic("top_voltage_cmd")))
    try:
        deadline = time.monotonic() + 120
        while not (received and pub.get_subscription_count() and diags):
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError(f"sim_node did not come up; see {out_dir / 'sim_node.log'}")
            ex.spin_once(timeout_sec=0.05)
        t_settle = time.monotonic() + 2.0  # let the first diagnostics window pass
        while time.monotonic() < t_settle:
            ex.spin_once(timeout_sec=0.05)
        epoch_ns = int(diags[-1][1]["stamp_epoch_ns"])
        from std_srvs.srv import Trigger
        from msg_defs.interface import service
        client = node.create_client(Trigger, service("reset_statistics").name)
        while not client.wait_for_service(timeout_sec=0.1):
            ex.spin_once(timeout_sec=0.05)
        future = client.call_async(Trigger.Request())
        while not future.done():
            ex.spin_once(timeout_sec=0.05)
        n_diag = len(diags)
        while len(diags) <= n_diag:  # the first report after the reset starts the window
            ex.spin_once(timeout_sec=0.05)
        # the machine's own jitter over the same window: a bare Python 1 kHz sleep loop, no ROS
        baseline = subprocess.Popen([sys.executable, "-c", _BASELINE, str(1.0 / args.control_rate_hz),
                                     str(args.duration_s)], stdout=subprocess.PIPE, text=True)
        cpu0, wall0, threads0 = process_cpu_seconds(proc.pid), time.monotonic(), _thread_cpu_seconds(proc.pid)
        n_recv0 = len(received)
        t_d0, d0 = diags[-1]
        sends = []  # (send wall ns, value)
        levels = (1000.0, 2000.0)
        next_cmd = time.monotonic()
        end = wall0 + args.duration_s
        while time.monotonic() < end:
            now = time.monotonic()
            if now >= next_cmd:
                value = levels[len(sends) % 2]
                sends.append((time.time_ns(), value))
                pub.publish(Float64(data=value))
                next_cmd += args.command_period_s
            ex.spin_once(timeout_sec=max(0.0, min(next_cmd, end) - time.monotonic()))
        wall1, cpu1, threads1 = time.monotonic(), process_cpu_seconds(proc.pid), _thread_cpu_seconds(proc.pid)
        t_wait = time.monotonic() + 2.5  # one more diagnostics report after the run
        n_now = len(diags)
        while time.monotonic() < t_wait and len(diags) <= n_now:
            ex.spin_once(timeout_sec=0.05)
        t_d1, d1 = diags[-1]
        base = json.loads(baseline.communicate(timeout=60)[0])
        recv_run = [r for r in received[n_recv0:]]
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            rc = proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            rc = proc.wait()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        claim.release()

    # latency: for each send, the first received state (after it) carrying that value
    lat_state, lat_e2e = [], []
    j = 0
    recv = sorted(recv_run, key=lambda r: r[1])
    by_arrival = sorted(recv_run, key=lambda r: r[0])
    for send_ns, value in sends[1:]:  # the first send may find the value already held
        while j < len(recv) and epoch_ns + int(round(recv[j][1] * 1e9)) < send_ns:
            j += 1
        k = next((i for i in range(j, min(j + 2000, len(recv))) if recv[i][2] == value), None)
        if k is None:
            continue
        lat_state.append((epoch_ns + int(round(recv[k][1] * 1e9)) - send_ns) * 1e-6)
        first_rx = next((r[0] for r in by_arrival if r[0] >= send_ns and r[2] == value), None)
        if first_rx is not None:
            lat_e2e.append((first_rx - send_ns) * 1e-6)
    span = wall1 - wall0
    steps = int(d1["steps"]) - int(d0["steps"])
    diag_span = t_d1 - t_d0  # between the receptions of the two reports
    res = {
        "duration_s": round(span, 2), "control_rate_hz_set": args.control_rate_hz,
        "publish_rate_hz_set": args.publish_rate_hz, "realtime_priority": args.realtime_priority,
        "achieved_control_rate_hz": round(steps / diag_span, 2),
        "achieved_publish_rate_hz": round(len(recv_run) / span, 2),
        "lateness_p50_ms": float(d1["lateness_p50_ms"]), "lateness_p99_ms": float(d1["lateness_p99_ms"]),
        "lateness_max_ms": float(d1["lateness_max_ms"]),
        "period_error_p50_ms": float(d1["period_error_p50_ms"]),
        "period_error_p99_ms": float(d1["period_error_p99_ms"]),
        "period_error_max_ms": float(d1["period_error_max_ms"]),
        "overruns": int(d1["overruns"]) - int(d0["overruns"]),
        "overrun_steps": int(d1["overrun_steps"]) - int(d0["overrun_steps"]),
        "resyncs": int(d1["resyncs"]) - int(d0["resyncs"]),
        "cpu_share_of_one_core": round((cpu1 - cpu0) / span, 4),
        # per OS thread name: dcdea_step (the stepping thread), python (the executor), dds.* (Fast DDS)
        **{f"cpu_share_thread_{name}": round((threads1[name] - threads0.get(name, 0.0)) / span, 4)
           for name in sorted(threads1) if threads1[name] - threads0.get(name, 0.0) > 1e-3 * span},
        "commands_sent": len(sends), "latency_samples": len(lat_state),
        "latency_to_state_p50_ms": round(_pct(lat_state, 50), 3),
        "latency_to_state_p99_ms": round(_pct(lat_state, 99), 3),
        "latency_to_state_max_ms": round(max(lat_state), 3) if lat_state else float("nan"),
        "latency_end_to_end_p50_ms": round(_pct(lat_e2e, 50), 3),
        "latency_end_to_end_p99_ms": round(_pct(lat_e2e, 99), 3),
        "latency_end_to_end_max_ms": round(max(lat_e2e), 3) if lat_e2e else float("nan"),
        "baseline_sleep_loop_lateness_p50_ms": round(base["p50_ms"], 3),
        "baseline_sleep_loop_lateness_p99_ms": round(base["p99_ms"], 3),
        "baseline_sleep_loop_lateness_max_ms": round(base["max_ms"], 3),
        # what 1000 wakes a second cost on this machine with no work and no ROS: the floor under the node's share
        "baseline_sleep_loop_cpu_share": round(base["cpu_share"], 4),
        "sim_node_exit_status": rc, "load_average_1min": round(os.getloadavg()[0], 2), "cpus": os.cpu_count(),
        "note": "jitter and overruns: from a statistics reset at the start of the window to the report after it",
    }
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_ros", description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--control-rate-hz", type=float, default=1000.0)
    ap.add_argument("--publish-rate-hz", type=float, default=250.0)
    ap.add_argument("--command-period-s", type=float, default=0.05)
    ap.add_argument("--realtime-priority", type=int, default=0, help="SCHED_FIFO priority for the stepping thread")
    ap.add_argument("--scene", default="leg_energy_recovery")
    ap.add_argument("--out", default="out/bench_ros")
    args = ap.parse_args(argv)
    res = run_bench(args)
    res.update(wake_penalty(args.scene))
    out = Path(args.out)
    (out / "bench_ros.json").write_text(json.dumps(res, indent=2))
    with open(out / "bench_ros.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["metric", "value"])
        for k, v in res.items():
            w.writerow([k, v])
    width = max(len(k) for k in res)
    print(f"{'metric':{width}s}  value")
    for k, v in res.items():
        print(f"{k:{width}s}  {v}")
    print(f"\nwritten: {out / 'bench_ros.csv'}, {out / 'bench_ros.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
