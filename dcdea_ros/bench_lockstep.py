"""Benchmark (a program, not a test): lockstep real-time factors, bag sizes and write rates.

    python -m dcdea_ros.bench_lockstep [--json] [--quick] [--out out/bench_lockstep] [--sim-s 5]

0. The DDS floor: reliable std_msgs/Float64 ping-pong between two rclpy processes (p50/p99);
   ``10 ms / p50`` and ``1 ms / p50`` bound a lockstep loop at 100 Hz and 1 kHz handshakes.
1. Lockstep (1 kHz control, ros2 solver, leg scene, outputs at the handshake rate): each driver
   (``controller_node`` on ``/clock``, the Python driver of ``dcdea_ros.testing`` over DDS, the
   same driver in-process, ``transport="inprocess"``) x handshake rate (100 Hz, 1 kHz) x recorder
   on (essential topics) / off. Real-time factor = simulated seconds / wall seconds from the first
   handshake; its ratio to the floor; CPU microseconds per handshake of each process. In-process
   without a bag: the median of IN_PROCESS_REPEATS runs after a warm-up (rtf_min, rtf_max).
2. Bag writing without DDS: ``BagWriter`` raw throughput (std_msgs/Float64, mcap / sqlite3,
   with and without fsync) and ``write_offline_bag`` of the leg scene (the device's topics at
   250 Hz), messages/s, MB/s and bytes per simulated second.
3. Live recording: free-running ``sim_node`` (real time, 250 Hz, every topic) for N s recorded
   by the recorder: bag size, messages per second, samples missed, recorder CPU.

Prints tables; writes ``results.json`` and one CSV per table under ``--out`` (gitignored).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from dcdea_ros.bench_ros import process_cpu_seconds

__all__ = ["main"]


def _table(title: str, rows: list[dict[str, Any]]) -> str:
    if not rows:
        return f"{title}: (no rows)"
    cols = list(rows[0])
    fmt = {c: max(len(c), *(len(_fmt(r[c])) for r in rows)) for c in cols}
    lines = [title, "  ".join(c.rjust(fmt[c]) for c in cols), "  ".join("-" * fmt[c] for c in cols)]
    lines += ["  ".join(_fmt(r[c]).rjust(fmt[c]) for c in cols) for r in rows]
    return "\n".join(lines)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1e5 else f"{v:.3e}"
    return str(v)


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    if not rows:
        return
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _dir_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in Path(path).iterdir() if p.is_file())


# ------------------------------------------------------------------------------- lockstep

def _echo(domain_id: int) -> int:
    """The far end of the ping-pong floor: answer every ``bench_ping`` with a ``bench_pong``."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64

    from dcdea_ros.testing import _executor

    rclpy.init(domain_id=domain_id)
    node = rclpy.create_node("bench_echo")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pong = node.create_publisher(Float64, "bench_pong", qos)
    node.create_subscription(Float64, "bench_ping", lambda m: pong.publish(m), qos)
    executor = _executor(node.context)
    executor.add_node(node)
    print("echo ready", flush=True)
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, Exception):  # noqa: BLE001 - the benchmark ends it with SIGINT
        pass
    return 0


def bench_floor(n: int) -> dict[str, Any]:
    """DDS floor: reliable std_msgs/Float64 round trips between this process and an echo process
    (both rclpy, the same executor as the harness's driver). A handshake cannot be cheaper."""
    import numpy as np
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64

    from dcdea_ros.testing import RosProcess, _executor, claim_domain_id, ros_context

    with claim_domain_id() as claim:
        echo = RosProcess([sys.executable, "-m", "dcdea_ros.bench_lockstep", "--echo", str(claim.domain_id)],
                          claim.domain_id)
        try:
            echo.wait_for_line("echo ready", 120)
            with ros_context(claim.domain_id, "bench_ping") as node:
                qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
                got: list[float] = []
                node.create_subscription(Float64, "bench_pong", lambda m: got.append(m.data), qos)
                ping = node.create_publisher(Float64, "bench_ping", qos)
                executor = _executor(node.context)
                executor.add_node(node)
                deadline = time.monotonic() + 60
                while (ping.get_subscription_count() < 1 or node.count_publishers("bench_pong") < 1) \
                        and time.monotonic() < deadline:
                    executor.spin_once(timeout_sec=0.01)
                rtt = []
                for i in range(n + 50):
                    t0 = time.perf_counter()
                    ping.publish(Float64(data=float(i)))
                    while not got or got[-1] != float(i):
                        executor.spin_once(timeout_sec=1.0)
                        if time.perf_counter() - t0 > 5.0:
                            raise TimeoutError("ping-pong: no answer within 5 s")
                    if i >= 50:  # warm-up
                        rtt.append(time.perf_counter() - t0)
                executor.shutdown()
        finally:
            echo.stop(signal.SIGINT)
    ms = np.array(rtt) * 1e3
    p50 = float(np.percentile(ms, 50))
    return {"round_trips": n, "p50_ms": p50, "p90_ms": float(np.percentile(ms, 90)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
            "floor_rtf_100hz": 10.0 / p50, "floor_rtf_1khz": 1.0 / p50, "load_avg_1m": os.getloadavg()[0]}


#: in-process cases without a bag: timed runs after a warm-up, the median reported (rtf_min / rtf_max:
#: the spread); a case with a bag (~1 s of wall time) and the DDS cases run once
IN_PROCESS_REPEATS = 5

LOOP_CASES = [(driver, rate, rec) for driver in ("controller_node", "python driver (DDS)", "in-process")
              for rate in (100.0, 1000.0) for rec in (True, False)]


def bench_lockstep(sim_s: float, tmp: Path, floor: dict[str, Any] | None = None,
                   cases=LOOP_CASES) -> list[dict[str, Any]]:
    """Each driver x handshake rate x recorder on/off: the real-time factor (simulated seconds per
    wall second from the first handshake), its ratio to the DDS floor, the CPU per handshake of
    every process (where the time goes)."""
    from dcdea_ros.bag_io import bag_summary
    from dcdea_ros.testing import VirtualDevice
    from sim_core.waveforms import PRESETS

    rows = []
    for who, rate, recorder in cases:
        bag = tmp / f"lockstep_{who.split()[0]}_{rate:g}_{recorder}"
        transport = "inprocess" if who == "in-process" else "dds"
        dev = VirtualDevice("leg_energy_recovery", controller_rate_hz=rate, publish_rate_hz=rate, bag=bag,
                            transport=transport, record="essential" if recorder else "off")
        spread = (math.nan, math.nan)
        with dev:
            if who == "controller_node":
                dev.attach_controller(preset="leg_energy_recovery")
            else:
                dev.drive(PRESETS["leg_energy_recovery"])
            if transport == "dds" or recorder:
                run = dev.run(sim_s)
            else:
                # in-process without a bag, sim_s at 1 kHz is ~50 ms of wall time: one such window
                # on a shared VM measures its neighbours as much as the loop. So a 1 s warm-up,
                # then IN_PROCESS_REPEATS runs of sim_s each (each from rest); the median is reported
                dev.run(1.0)
                runs = sorted((dev.run(sim_s) for _ in range(IN_PROCESS_REPEATS)), key=lambda r: r.wall_s)
                run = runs[len(runs) // 2]
                spread = (sim_s / runs[-1].wall_s, sim_s / runs[0].wall_s)
        handshakes = sim_s * rate
        rtf = (sim_s - 1.0 / rate) / run.wall_s if transport == "dds" else sim_s / run.wall_s
        floor_rtf = (floor or {}).get("floor_rtf_100hz" if rate == 100.0 else "floor_rtf_1khz", float("nan"))
        row = {
            "driver": who, "handshake_hz": rate, "recorder": "on" if recorder else "off", "sim_s": sim_s,
            "wall_s": run.wall_s, "rtf": rtf, "rtf_over_floor": rtf / floor_rtf if floor_rtf else float("nan"),
            "rtf_min": spread[0], "rtf_max": spread[1],
            "lockstep_timeouts": run.stats.get("lockstep_timeouts", float("nan")),
            "bag_msgs": bag_summary(bag)["messages"] if recorder and bag.exists() else 0,
            "bag_missing_states": run.bag_missing, "load_avg_1m": os.getloadavg()[0],
        }
        for proc in ("driver", "sim_node", "controller_node", "recorder"):
            row[f"cpu_us_per_handshake_{proc}"] = 1e6 * run.cpu_s.get(proc, 0.0) / handshakes \
                if transport == "dds" else (1e6 * run.wall_s / handshakes if proc == "driver" else 0.0)
        rows.append(row)
        print(f"  {who} {rate:g} Hz recorder {'on' if recorder else 'off'}: rtf {rtf:.3f} "
              f"({row['rtf_over_floor']:.2f} of the floor), load {row['load_avg_1m']:.1f}", flush=True)
    return rows


# ------------------------------------------------------------------------- bag writing

def bench_writer(n: int, tmp: Path) -> list[dict[str, Any]]:
    from dcdea_ros.bag_io import BagWriter, typestore

    store = typestore()
    f64 = store.types["std_msgs/msg/Float64"]
    raw = bytes(store.serialize_cdr(f64(data=1.0), "std_msgs/msg/Float64"))
    rows = []
    for storage in ("mcap", "sqlite3"):
        for fsync in (False, True):
            for mode in ("write(msg)", "write_raw(cdr)"):
                path = tmp / f"writer_{storage}_{fsync}_{mode[:5]}"
                t0 = time.perf_counter()
                with BagWriter(path, storage=storage, chunk_interval_s=0.1, fsync=fsync) as w:
                    w.add_topic("/x", "std_msgs/msg/Float64")
                    for i in range(n):
                        if mode == "write(msg)":
                            w.write("/x", i * 1000, f64(data=float(i)))
                        else:
                            w.write_raw("/x", i * 1000, raw)
                    flushes = w.flush_count
                dt = time.perf_counter() - t0
                size = _dir_bytes(path)
                rows.append({"storage": storage, "fsync": fsync, "call": mode, "messages": n,
                             "msgs_per_s": n / dt, "MB_per_s": size / dt / 1e6, "bytes": size,
                             "bytes_per_msg": size / n, "flushes": flushes})
                shutil.rmtree(path)
    return rows


def bench_offline(sim_s: float, tmp: Path) -> list[dict[str, Any]]:
    from dcdea_ros.bag_io import write_offline_bag
    from sim_core.runs import outputs_series, simulate
    from sim_core.scene import load_scene

    scene = load_scene("leg_energy_recovery")
    run = simulate(scene, "ros2", 1e-3, sim_s)
    outs = list(outputs_series(run, scene, every=4))  # 250 Hz, as the live device publishes
    rows = []
    for storage in ("mcap", "sqlite3"):
        path = tmp / f"offline_{storage}"
        t0 = time.perf_counter()
        counts = write_offline_bag(path, scene, outs, storage=storage)
        dt = time.perf_counter() - t0
        n = sum(counts.values())
        size = _dir_bytes(path)
        rows.append({"storage": storage, "sim_s": sim_s, "topics": len(counts), "messages": n,
                     "wall_s": dt, "x_real_time": sim_s / dt, "msgs_per_s": n / dt, "MB_per_s": size / dt / 1e6,
                     "bytes": size, "bytes_per_sim_s": size / sim_s})
        shutil.rmtree(path)
    return rows


# ------------------------------------------------------------------------ live recording

def bench_live(sim_s: float, tmp: Path) -> list[dict[str, Any]]:
    from dcdea_ros.bag_io import bag_summary, read_series
    from dcdea_ros.testing import RosProcess, claim_domain_id, wait_until

    rows = []
    for storage in ("mcap", "sqlite3"):
        bag = tmp / f"live_{storage}"
        with claim_domain_id() as claim:
            d = claim.domain_id
            rec = RosProcess.python_module("dcdea_ros.recorder", d, "--ros-args", "-p", f"output:={bag}",
                                           "-p", f"storage:={storage}", "-p", "namespaces:=['/']",
                                           "-p", "discover:=false")
            wait_until(lambda: "recording to" in rec.output, 60, "the recorder")
            sim = RosProcess.python_module("dcdea_ros.sim_node", d, "--ros-args", "-p",
                                           "scene:=leg_energy_recovery")
            rec.wait_for_line("recorder: matched /dcdea/state", 60)
            cpu0, t0 = process_cpu_seconds(rec.proc.pid), time.perf_counter()
            time.sleep(sim_s)  # the benchmark's measuring window, real time
            cpu1, t1 = process_cpu_seconds(rec.proc.pid), time.perf_counter()
            sim.stop(signal.SIGINT)
            rec.stop(signal.SIGINT)
        summary = bag_summary(bag)
        st = read_series(bag, topics=["/dcdea/state"])["/dcdea/state"]
        t = st["t_s"]
        expected = int(round((t.max() - t.min()) * 250.0)) + 1 if len(t) else 0
        rows.append({"storage": storage, "window_s": t1 - t0, "bag_s": summary["duration_s"],
                     "messages": summary["messages"], "msgs_per_s": summary["messages"] / summary["duration_s"],
                     "bytes": summary["bytes"], "bytes_per_s": summary["bytes"] / summary["duration_s"],
                     "state_samples": len(t), "state_expected": expected,
                     "recorder_cpu_share": (cpu1 - cpu0) / (t1 - t0)})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/bench_lockstep")
    ap.add_argument("--sim-s", type=float, default=5.0, help="simulated seconds per lockstep case")
    ap.add_argument("--live-s", type=float, default=10.0, help="wall seconds of live recording")
    ap.add_argument("--writer-n", type=int, default=50_000, help="messages per BagWriter case")
    ap.add_argument("--quick", action="store_true", help="2 s lockstep, 3 s live, 10k writes, 500 round trips")
    ap.add_argument("--round-trips", type=int, default=2000, help="ping-pong round trips of the DDS floor")
    ap.add_argument("--json", action="store_true", help="print the results as JSON (after the tables)")
    ap.add_argument("--only", choices=("floor", "lockstep", "writer", "offline", "live"), action="append")
    ap.add_argument("--echo", type=int, metavar="DOMAIN", help=argparse.SUPPRESS)  # the floor's far end
    args = ap.parse_args(argv)
    if args.echo is not None:
        return _echo(args.echo)
    if args.quick:
        args.sim_s, args.live_s, args.writer_n, args.round_trips = 2.0, 3.0, 10_000, 500
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    only = set(args.only or ("floor", "lockstep", "writer", "offline", "live"))
    results: dict[str, Any] = {"machine": {"python": sys.version.split()[0], "cpus": os.cpu_count(),
                                           "platform": platform.platform(),
                                           "load_avg_1m": os.getloadavg()[0]}}
    with tempfile.TemporaryDirectory(prefix="dcdea_bench_") as tmpdir:
        tmp = Path(tmpdir)
        floor: dict[str, Any] = {}
        if "floor" in only or "lockstep" in only:
            print("running floor ...", flush=True)
            floor = bench_floor(args.round_trips)
            results["floor"] = floor
            _write_csv(out / "floor.csv", [floor])
            print(_table("DDS floor: Float64 ping-pong between two rclpy processes", [floor]) + "\n", flush=True)
        stages = [("writer", "BagWriter throughput (no DDS)", lambda: bench_writer(args.writer_n, tmp)),
                  ("offline", "Offline bag (dcdea simulate --bag): leg scene at 250 Hz",
                   lambda: bench_offline(max(args.sim_s, 10.0), tmp)),
                  ("lockstep", "Lockstep real-time factor (1 kHz control, leg scene, outputs at the handshake rate)",
                   lambda: bench_lockstep(args.sim_s, tmp, floor)),
                  ("live", "Live recording of a free-running device (250 Hz, every topic)",
                   lambda: bench_live(args.live_s, tmp))]
        for key, title, fn in stages:
            if key not in only:
                continue
            print(f"running {key} ...", flush=True)
            rows = fn()
            results[key] = rows
            _write_csv(out / f"{key}.csv", rows)
            print(_table(title, rows) + "\n", flush=True)
    results["machine"]["load_avg_1m_end"] = os.getloadavg()[0]
    (out / "results.json").write_text(json.dumps(results, indent=2))
    if args.json:
        print(json.dumps(results, indent=2))
    print(f"wrote {out}/results.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
