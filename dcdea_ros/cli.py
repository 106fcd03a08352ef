"""``dcdea``: the offline tool (no ROS needed). Each verb parses its arguments and calls the core.

    dcdea study NAME|all [--out DIR] [--quick]      the paper's figures (PNG + CSV + JSON)
    dcdea headline [--json] [--out DIR] [--quick]   the paper's stated results next to ours
    dcdea simulate --scene NAME [--set section.field=value ...] [--solver S] [--dt-s DT]
                   --duration-s T [--csv OUT] [--bag OUT]
    dcdea bench ...                                  solver benchmarks (sim_core.bench)
    dcdea plot BAG --png OUT                         plot a recorded bag (dcdea_ros.plot_bag)

Only rclpy-free modules are imported here (sim_core, and lazily the bag helpers, which use the
rosbags typestore), so the command works on a machine without ROS.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

__all__ = ["main", "build_parser", "simulate_columns"]

BAG_PUBLISH_PERIOD_S = 0.004  # the live device publishes at 250 Hz: the offline bag does too


def _err(msg: str) -> int:
    print(f"dcdea: error: {msg}", file=sys.stderr)
    return 2


# ------------------------------------------------------------------------------------ study

def _cmd_study(args) -> int:
    from sim_core import studies

    out = Path(args.out)
    if args.name == "all":
        results = studies.run_all(out, quick=args.quick, progress=not args.no_progress)
    else:
        try:
            name = studies.resolve(args.name)
        except KeyError as exc:
            return _err(str(exc.args[0]))
        results = {name: studies.run_study(name, out, quick=args.quick, progress=not args.no_progress)}
    for name, res in results.items():
        pngs = ", ".join(str(f) for f in res.files if str(f).endswith(".png"))
        print(f"{name:10s} {res.wall_s:7.1f} s  {pngs}")
    print(f"wrote {out}/")
    return 0


# --------------------------------------------------------------------------------- headline

def _cmd_headline(args) -> int:
    from sim_core import headline

    table = headline.compute(quick=args.quick, out_dir=Path(args.out) if args.out else None,
                             progress=not args.no_progress and not args.json)
    if args.out:
        out = Path(args.out)
        (out / "headline.json").write_text(json.dumps(table, indent=2) + "\n")
        (out / "headline.md").write_text(headline.markdown_table(table) + "\n")
    if args.json:
        print(json.dumps(table, indent=2))
    else:
        print(headline.format_table(table))
    return 0


# --------------------------------------------------------------------------------- simulate

def simulate_columns(scene, run, drive) -> dict:
    """Labelled columns of an offline run (SI units in the names)."""
    import numpy as np

    u = np.array([drive.value(t) for t in run.t_s]) if len(run.t_s) else np.zeros((0, 2))
    cols = {
        "t_s": run.t_s,
        "stroke_m": run["stroke_m"],
        "velocity_m_per_s": run["velocity_m_per_s"],
        "supply_top_v": u[:, 0], "supply_bottom_v": u[:, 1],
        "voltage_top_v": run["voltage_top_v"], "voltage_bottom_v": run["voltage_bottom_v"],
        "current_top_a": run["current_top_a"], "current_bottom_a": run["current_bottom_a"],
        "leakage_top_a": run["leakage_top_a"], "leakage_bottom_a": run["leakage_bottom_a"],
        "field_top_v_per_m": run["field_top_v_per_m"], "field_bottom_v_per_m": run["field_bottom_v_per_m"],
        "strain_energy_j": run["strain_energy_j"],
        "kinetic_energy_j": run["kinetic_energy_j"],
        "input_power_w": run["input_power_w"],
        "load_power_w": run["p_load_w"],
        "actuator_force_n": run["actuator_force_n"],
    }
    if scene.has_leg:
        cols["knee_angle_rad"] = run["knee_angle_rad"]
        cols["knee_velocity_rad_per_s"] = run["knee_velocity_rad_per_s"]
        cols["knee_torque_nm"] = run["knee_torque_nm"]
    return cols


def _write_csv(path: Path, cols: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = list(cols)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys)
        for row in zip(*(cols[k] for k in keys)):
            w.writerow([f"{v:.10g}" for v in row])


def _cmd_simulate(args) -> int:
    from sim_core import runs
    from sim_core.params import ConfigError, parse_override
    from sim_core.scene import load_scene

    try:
        overrides = dict(parse_override(text) for text in args.set or [])
        scene = load_scene(args.scene, overrides)
    except ConfigError as exc:
        return _err(str(exc))
    if not (args.dt_s > 0 and args.duration_s > 0):
        return _err(f"--dt-s ({args.dt_s}) and --duration-s ({args.duration_s}) must be positive")
    if args.duration_s / args.dt_s > 5e8:
        return _err(f"--duration-s / --dt-s = {args.duration_s / args.dt_s:.3g} steps is too many")
    if args.record_every < 1:
        return _err(f"--record-every ({args.record_every}) must be >= 1")
    try:
        run = runs.simulate(scene, args.solver, args.dt_s, args.duration_s, record_every=args.record_every,
                            rtol=args.rtol, atol=args.atol)
    except (ValueError, ConfigError) as exc:
        return _err(str(exc))
    cols = simulate_columns(scene, run, scene.drive)
    if args.csv:
        _write_csv(Path(args.csv), cols)
    if args.bag:
        try:
            from dcdea_ros.bag_io import write_offline_bag
        except ImportError as exc:
            return _err(f"--bag needs the bag helpers (dcdea_ros.bag_io and rosbags): {exc}")
        from sim_core.runs import outputs_series

        # one message set per publish period of the live device (250 Hz), or per sample if coarser
        stride = max(1, int(round(BAG_PUBLISH_PERIOD_S / (args.dt_s * args.record_every))))
        series = outputs_series(run, scene, scene.drive, stride)
        try:
            counts = write_offline_bag(args.bag, scene, series, storage=args.bag_storage)
        except (ValueError, OSError) as exc:
            return _err(f"--bag {args.bag}: {exc}")
        print(f"bag {args.bag}: {sum(counts.values())} messages on {len(counts)} topics")
    d = run["stroke_m"]
    status = "stable" if run.stable else "UNSTABLE"
    events = ", ".join(f"{n}@{t:.3f}s" for n, t in run.events) or "none"
    print(f"{scene.name}: {len(run.t_s)} samples, {run.t_s[-1]:.3f} s, stroke {d.min() * 1e3:.3f}..{d.max() * 1e3:.3f}"
          f" mm, {status}, events: {events}" + (f", csv {args.csv}" if args.csv else ""))
    return 0 if run.stable else 1


# ------------------------------------------------------------------------------ bench, plot

def _cmd_bench(args) -> int:
    try:
        from sim_core import bench
    except ImportError as exc:
        return _err(f"benchmarks are not available (sim_core.bench could not be imported: {exc})")
    rc = bench.main(list(args.rest))
    return int(rc or 0)


def _cmd_plot(args) -> int:
    try:
        from dcdea_ros.plot_bag import plot_bag
    except ImportError as exc:
        return _err(f"plotting bags is not available (dcdea_ros.plot_bag could not be imported: {exc})")
    if not Path(args.bag).exists():
        return _err(f"bag {args.bag!r} does not exist")
    try:
        result = plot_bag(args.bag, args.png)
    except (ValueError, OSError) as exc:
        return _err(str(exc))
    print(f"wrote {result if isinstance(result, (str, Path)) else args.png}")
    return 0


# ----------------------------------------------------------------------------------- parser

def build_parser() -> argparse.ArgumentParser:
    from sim_core import solvers

    p = argparse.ArgumentParser(prog="dcdea", description="Offline tools for the DCDEA model (no ROS needed).")
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")

    s = sub.add_parser("study", help="regenerate a figure of the paper (PNG + CSV + JSON)")
    s.add_argument("name", help="fig5 fig6 fig7 fig8 fig9 fig10 figs12_15 fig16 fig18 figs20_21, or all")
    s.add_argument("--out", default="out/studies", help="output directory (default out/studies)")
    s.add_argument("--quick", action="store_true", help="coarse grids, fewer cycles (seconds, not minutes)")
    s.add_argument("--no-progress", action="store_true", help="no progress bars")
    s.set_defaults(func=_cmd_study)

    h = sub.add_parser("headline", help="the paper's stated results next to ours")
    h.add_argument("--json", action="store_true", help="one JSON object on stdout")
    h.add_argument("--out", default=None, help="also write the studies' PNG/CSV/JSON and headline.json/.md here")
    h.add_argument("--quick", action="store_true", help="quick grids (what the regression test runs)")
    h.add_argument("--no-progress", action="store_true", help="no progress bars")
    h.set_defaults(func=_cmd_headline)

    m = sub.add_parser("simulate", help="run one scene offline and write labelled columns")
    m.add_argument("--scene", required=True, help="scene name (config/scenes) or a scene YAML path")
    m.add_argument("--set", action="append", metavar="SECTION.FIELD=VALUE", help="override a parameter (repeatable)")
    m.add_argument("--solver", default="ros2", choices=solvers.names("fixed") + solvers.names("adaptive"),
                   help="fixed-step or adaptive method (sim_core.solvers; default ros2)")
    m.add_argument("--dt-s", type=float, default=5e-4, help="step [s] (default 0.5 ms); adaptive: the sample period")
    m.add_argument("--rtol", type=float, default=None, help="adaptive solvers: relative tolerance (default 1e-6)")
    m.add_argument("--atol", type=float, default=None,
                   help="adaptive solvers: absolute tolerance, all states (default rtol x each state's scale)")
    m.add_argument("--duration-s", type=float, required=True, help="simulated time [s]")
    m.add_argument("--record-every", type=int, default=1, help="write every N-th step (default 1)")
    m.add_argument("--csv", default=None, help="CSV output path")
    m.add_argument("--bag", default=None, help="rosbag2 output directory (the live device's topics)")
    m.add_argument("--bag-storage", default="mcap", choices=("mcap", "sqlite3"), help="bag storage (default mcap)")
    m.set_defaults(func=_cmd_simulate)

    b = sub.add_parser("bench", help="solver benchmarks (sim_core.bench)", add_help=False)
    b.add_argument("rest", nargs=argparse.REMAINDER)
    b.set_defaults(func=_cmd_bench)

    pl = sub.add_parser("plot", help="plot a bag to a PNG")
    pl.add_argument("bag")
    pl.add_argument("--png", required=True)
    pl.set_defaults(func=_cmd_plot)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "bench":  # everything after the verb belongs to sim_core.bench (incl. --help)
        return _cmd_bench(argparse.Namespace(rest=argv[1:]))
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
