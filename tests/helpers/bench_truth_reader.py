"""What ``DeviceRun.truth`` over DDS costs the lockstep harness: a benchmark program, not a test.

    python tests/helpers/bench_truth_reader.py [--sim-s 3] [--pairs 2] [--out out/bench_truth]

mass_dashpot with stroke noise and a 2 ms delay, a ``drive(...)`` law at 1 kHz handshakes, no
recorder, three cases in alternating order (A B C C B A per pair): ``off`` (no publish_truth),
``published`` (sim_node publishes dcdea/truth, the harness does not read it: what
``publish_truth`` costs the device), ``read`` (published and read into ``run.truth``). Prints
the median and spread of the wall time per handshake and the CPU seconds of the driver and
sim_node per simulated second, with the load average; writes JSON and CSV."""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from dcdea_ros import testing  # noqa: E402

NOISE = {"instrument.stroke_noise_m": 1e-5, "instrument.seed": 7, "instrument.sensor_delay_s": 0.002}
CASES = {"off": (False, False), "published": (True, False), "read": (True, True)}


def one(case: str, sim_s: float) -> dict:
    publish, read = CASES[case]
    dev = testing.VirtualDevice("mass_dashpot", controller_rate_hz=1000.0, overrides=NOISE, record="off",
                                sim_params={"publish_truth": publish})
    if not read:
        dev._publishes_truth = lambda: False  # the device publishes, the harness does not subscribe
    with dev:
        run = dev.drive(lambda t, s: (3000.0, 0.0)).run(sim_s)
    assert (run.truth is not None) == read
    n = int(round(sim_s * 1000))
    return {"case": case, "us_per_handshake": run.wall_s / n * 1e6,
            "driver_cpu_per_sim_s": run.cpu_s.get("driver", float("nan")) / sim_s,
            "sim_node_cpu_per_sim_s": run.cpu_s.get("sim_node", float("nan")) / sim_s,
            "load1": os.getloadavg()[0]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-s", type=float, default=3.0)
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--out", default="out/bench_truth")
    args = ap.parse_args()
    order = []
    for _ in range(args.pairs):
        order += ["off", "published", "read", "read", "published", "off"]
    rows = [one(case, args.sim_s) for case in order]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "runs.json").write_text(json.dumps(rows, indent=1))
    with open(out / "runs.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"{'case':<10} {'us/handshake (median, min-max)':>32} {'driver CPU/sim s':>17} {'sim_node CPU/sim s':>19}")
    for case in CASES:
        r = [x for x in rows if x["case"] == case]
        us = [x["us_per_handshake"] for x in r]
        print(f"{case:<10} {statistics.median(us):>12.1f} ({min(us):.1f}-{max(us):.1f}){'':>8} "
              f"{statistics.median(x['driver_cpu_per_sim_s'] for x in r):>17.3f} "
              f"{statistics.median(x['sim_node_cpu_per_sim_s'] for x in r):>19.3f}")
    loads = [x["load1"] for x in rows]
    print(f"load average (1 min) over the runs: {min(loads):.2f}-{max(loads):.2f}; {len(rows)} runs, "
          f"{args.sim_s:g} simulated s each; {out}/runs.json, runs.csv")


if __name__ == "__main__":
    main()
