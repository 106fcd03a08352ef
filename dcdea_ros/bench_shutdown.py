"""bench_shutdown: how fast the nodes stop on Ctrl-C under load (a program, not a test).

Starts ``--pairs`` devices (sim_node + controller_node, as ``ros2 run`` starts them: the
lib/dcdea_ros shims) in a private ROS domain next to ``--burners`` busy-loop processes, waits
until every node runs, then does what a terminal plus ``ros2 run`` / launch do on Ctrl-C: SIGINT
to every node, a second SIGINT 50 ms later. Records, per node, the exit status, the seconds from
the first signal to the exit, and whether a traceback was printed. Prints a table and writes
``bench_shutdown.csv`` under ``--out`` (default ``out/bench_shutdown``).

    python -m dcdea_ros.bench_shutdown --pairs 2 --burners 6 --trials 3
"""

from __future__ import annotations

import argparse
import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from dcdea_ros.testing import RosProcess, claim_domain_id

READY = {"sim_node": "scene '", "controller_node": "time base"}


def _trial(lib: Path, pairs: int, burners: int, domain: int, cwd: Path) -> list[dict]:
    burn = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(burners)]
    procs = []
    try:
        for i in range(pairs):
            for prog in ("sim_node", "controller_node"):
                procs.append((f"{prog}@/dev{i}", prog, RosProcess(
                    [str(lib / prog), "--ros-args", "-r", f"__ns:=/dev{i}"], domain, cwd=cwd)))
        for _, prog, p in procs:
            p.wait_for_line(READY[prog], 180)
        time.sleep(2.0)
        load = os.getloadavg()[0]
        t0 = time.monotonic()
        for _, _, p in procs:
            p.send_signal(signal.SIGINT)
        time.sleep(0.05)
        for _, _, p in procs:
            p.send_signal(signal.SIGINT)
        ended: dict[str, float] = {}
        while len(ended) < len(procs) and time.monotonic() - t0 < 60.0:
            for label, _, p in procs:
                if label not in ended and p.proc.poll() is not None:
                    ended[label] = time.monotonic() - t0
            time.sleep(0.01)
        rows = []
        for label, _, p in procs:
            if label not in ended:
                p.proc.kill()
            rc = p.wait(10)
            rows.append({"node": label, "rc": rc, "exit_s": round(ended.get(label, float("inf")), 3),
                         "traceback": "Traceback" in p.output, "load_1min": round(load, 2)})
        return rows
    finally:
        for _, _, p in procs:
            if p.proc.poll() is None:
                p.proc.kill()
        for b in burn:
            b.kill()
            b.wait()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_shutdown", description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--burners", type=int, default=6, help="busy-loop processes beside the nodes")
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--out", default="out/bench_shutdown")
    args = ap.parse_args(argv)
    lib = Path(sys.prefix) / "lib" / "dcdea_ros"
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    claim = claim_domain_id()
    rows = []
    try:
        for trial in range(args.trials):
            for row in _trial(lib, args.pairs, args.burners, claim.domain_id, out):
                rows.append({"trial": trial, **row})
                print(f"trial {trial}  {row['node']:24s} rc {row['rc']:4d}  exit {row['exit_s']:6.3f} s  "
                      f"traceback {row['traceback']}  load {row['load_1min']}", flush=True)
    finally:
        claim.release()
    with open(out / "bench_shutdown.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    worst = max(r["exit_s"] for r in rows)
    bad = [r for r in rows if r["rc"] != 0 or r["traceback"]]
    print(f"\n{len(rows)} node exits, worst {worst:.3f} s after the first SIGINT, {len(bad)} non-zero or traceback; "
          f"written: {out / 'bench_shutdown.csv'}")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
