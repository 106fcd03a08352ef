"""``dcdea``: the offline tool (no ROS needed). Each verb parses its arguments and calls the core.

    dcdea study NAME|all [--out DIR] [--quick]      the paper's figures (PNG + CSV + JSON)
    dcdea headline [--json] [--out DIR] [--quick]   the paper's stated results next to ours
    dcdea simulate --scene NAME [--set section.field=value ...] [--solver S] [--dt-s DT]
                   --duration-s T [--csv OUT] [--bag OUT]
    dcdea fit RUN [RUN ...] --scene NAME --fit section.field[,...] [--loss L] [--accept-misfit] [--json]
                                                     fit parameters to a bag or CSV (sim_core.fit)
    dcdea sweep SPEC.yaml [--out DIR] [--scheduler local|ADDRESS] [--json]
                                                     a design sweep (sim_core.sweep)
    dcdea linearize --scene NAME --at top=V1,bottom=V2 [--json] [--png OUT]
                                                     the small-signal model (sim_core.linear)
    dcdea bench ...                                  solver benchmarks (dcdea_programs.bench)
    dcdea plot BAG --png OUT                         plot a recorded bag (dcdea_ros.plot_bag)
    dcdea replay BAG [--scene S] [--set ...] [--tolerance SIGNAL=ABS ...] [--json]
                                                     a bag's commands through the model, against its
                                                     outputs (dcdea_ros.replay)

Only rclpy-free modules are imported here (sim_core, and lazily the bag helpers, which use the
rosbags typestore), so the command works on a machine without ROS.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

__all__ = ["main", "build_parser", "simulate_columns", "simulate_column_names"]

BAG_PUBLISH_PERIOD_S = 0.004  # the live device publishes at 250 Hz: the offline bag does too


def _err(msg: str) -> int:
    print(f"dcdea: error: {msg}", file=sys.stderr)
    return 2


def _bag_writer(name: str):
    """``dcdea_ros.bag_io.<name>``, or the exit code of the error line when the bag helpers cannot be imported."""
    try:
        from dcdea_ros import bag_io
    except ImportError as exc:
        return _err(f"--bag needs the bag helpers (dcdea_ros.bag_io and rosbags): {exc}")
    return getattr(bag_io, name)


def _checked_outputs(args, csv_bytes: float, csv_hint: str, writer: str):
    """simulate's --csv and --bag, checked before the run (a bad path costs nothing, and nothing is
    half-written): the bag writer ``dcdea_ros.bag_io.<writer>`` (None without --bag), or the exit code
    of the error line."""
    from sim_core.output_paths import OutputError, check_file, check_new_dir

    try:
        if args.csv:
            check_file("--csv", args.csv, csv_bytes, csv_hint)
        if args.bag:
            check_new_dir("--bag", args.bag)
    except OutputError as exc:
        return _err(str(exc))
    return _bag_writer(writer) if args.bag else None


# ------------------------------------------------------------------------------------ study


def _cmd_study(args) -> int:
    from sim_core import studies
    from sim_core.output_paths import OutputError, check_file

    out = Path(args.out)
    try:
        check_file("--out", out / "study.probe")  # a directory that can be written, before minutes of work
    except OutputError as exc:
        return _err(str(exc).replace("/study.probe", "").replace("study.probe", ""))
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
    from dcdea_programs import headline
    from sim_core.output_paths import OutputError, check_file

    if args.out:
        try:
            for name in ("headline.json", "headline.md"):
                check_file("--out", Path(args.out) / name)
        except OutputError as exc:
            return _err(str(exc))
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

def _column_map(scene) -> tuple:
    """(CSV column, model output or None for a supply) after ``t_s``: msg_defs.signals' table."""
    from msg_defs import signals

    return tuple((s.name, s.output) for s in signals.csv_signals(scene.has_leg) if not s.is_time)


def simulate_column_names(scene) -> list[str]:
    """The CSV header of ``dcdea simulate`` for ``scene``."""
    return ["t_s"] + [name for name, _ in _column_map(scene)]


def simulate_columns(scene, run, drive) -> dict:
    """Labelled columns of an offline run (SI units in the names)."""
    import numpy as np

    u = np.array([drive.value(t) for t in run.t_s]) if len(run.t_s) else np.zeros((0, 2))
    cols = {"t_s": run.t_s}
    for name, out in _column_map(scene):
        cols[name] = run[out] if out else u[:, 0 if name == "supply_top_v" else 1]
    return cols


CSV_BYTES_PER_VALUE = 17  # '%.10g' plus the comma, the widest usual case ('-1.234567891e-05,')
CHUNK_ROWS = 50_000  # recorded samples held in memory at a time by a streamed run
CHUNK_STEPS = 2_000_000  # steps per compiled call of a streamed run (the progress bar's grain)


def _write_csv_rows(writer, cols: dict, start: int = 0) -> None:
    keys = list(cols)
    for row in zip(*(cols[k][start:] for k in keys)):
        writer.writerow([f"{v:.10g}" for v in row])


def _run_chunks(args, scene, n_steps: int):
    """The run as consecutive ``runs.Run`` pieces of at most ``CHUNK_STEPS`` steps (one piece for a
    short run: the same call as before streaming), each continued from the last state and time;
    stops after a fatal event."""
    from sim_core import runs

    per_chunk = args.record_every * max(1, min(CHUNK_ROWS, CHUNK_STEPS // args.record_every))
    done, x = 0, None
    while done < n_steps or done == 0:
        k = min(per_chunk, n_steps - done)
        run = runs.simulate(scene, args.solver, args.dt_s, k * args.dt_s, record_every=args.record_every, x0=x,
                            t0_s=done * args.dt_s, rtol=args.rtol, atol=args.atol)
        done += k
        x = run.x_final
        yield run, k
        if not run.stable or len(run.t_s) < k // args.record_every + 1 or n_steps == 0:
            return


class _Streamed:
    """Summary of a streamed run: samples, last time, stroke range, first time of each event."""

    def __init__(self):
        self.samples, self.t_end, self.d_min, self.d_max, self.events = 0, 0.0, float("inf"), -float("inf"), {}

    def add(self, run, start: int) -> None:
        d = run["stroke_m"][start:]
        if len(d):
            self.samples += len(d)
            self.t_end = float(run.t_s[-1])
            self.d_min, self.d_max = min(self.d_min, float(d.min())), max(self.d_max, float(d.max()))
        for name, t in run.events:
            self.events.setdefault(name, t)

    @property
    def stable(self) -> bool:
        from sim_core import health

        return not any(name in health.FATAL for name in self.events)


def _cmd_simulate(args) -> int:
    from sim_core.output_paths import atomic_file, missing_parents, remove_new_tree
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
    from dcdea_ros.offline import instrumented

    try:
        if instrumented(scene):
            return _simulate_instrumented(args, scene)
    except ConfigError as exc:
        return _err(str(exc))
    n_steps = int(round(args.duration_s / args.dt_s))
    rows = n_steps // args.record_every + 1
    n_cols = len(simulate_column_names(scene))
    need = rows * n_cols * CSV_BYTES_PER_VALUE
    hint = ""
    if args.csv:
        every = max(2, math.ceil(args.record_every * need / max(1.0, 0.9 * _free_bytes(args.csv))))
        hint = f"--record-every {every} or more would fit"
    bag_writer = _checked_outputs(args, need, hint, "write_offline_bag")
    if isinstance(bag_writer, int):
        return bag_writer
    stats = _Streamed()
    bar = _bar(args, n_steps, scene.name)

    def pieces(csv_writer):
        """Each piece's samples (the first piece's row 0 included, later ones' dropped: it repeats the
        previous piece's last sample) into the CSV, the summary and, as Outputs, the bag."""
        for j, (run, k) in enumerate(_run_chunks(args, scene, n_steps)):
            start = 0 if j == 0 else 1
            if csv_writer is not None:
                _write_csv_rows(csv_writer, simulate_columns(scene, run, scene.drive), start)
            stats.add(run, start)
            if bar is not None:
                bar.update(k)
            yield run, start

    def consume(csv_writer):
        if bag_writer is None:
            for _ in pieces(csv_writer):
                pass
            return None
        return bag_writer(args.bag, scene, _bag_outputs(args, scene, pieces(csv_writer)), storage=args.bag_storage)

    created = missing_parents(Path(args.bag)) if args.bag else []
    counts = None
    try:
        if args.csv:
            with atomic_file(args.csv) as fh:
                w = csv.writer(fh)
                w.writerow(simulate_column_names(scene))
                counts = consume(w)
        else:
            counts = consume(None)
    except Exception as exc:  # nothing half-written: the CSV's temporary file is gone, the new bag removed
        if args.bag:
            remove_new_tree(args.bag, created)
        if isinstance(exc, OSError):
            return _err(f"writing {' and '.join(o for o in (args.csv, args.bag) if o)}: {exc}")
        if isinstance(exc, (ValueError, RuntimeError)):  # a bad solver, a bag writer's one-line error
            return _err(str(exc))
        raise
    finally:
        if bar is not None:
            bar.close()
    if counts is not None:
        print(f"bag {args.bag}: {sum(counts.values())} messages on {len(counts)} topics")
    status = "stable" if stats.stable else "UNSTABLE"
    events = ", ".join(f"{n}@{t:.3f}s" for n, t in stats.events.items()) or "none"
    print(f"{scene.name}: {stats.samples} samples, {stats.t_end:.3f} s, stroke {stats.d_min * 1e3:.3f}.."
          f"{stats.d_max * 1e3:.3f} mm, {status}, events: {events}" + (f", csv {args.csv}" if args.csv else ""))
    return 0 if stats.stable else 1


def _simulate_instrumented(args, scene) -> int:
    """``dcdea simulate`` of a scene with an instrument or faults (dcdea_ros.offline): the measured
    columns, then ``<column>_true``; the bag (``--bag``): the measured rows at the bag's publish
    instants (a subset of the CSV's rows), as sim_node publishes them, and the true ones on
    dcdea/truth."""
    from sim_core import solvers
    from sim_core.output_paths import OutputError, atomic_file, missing_parents, remove_new_tree
    from sim_core.params import ConfigError

    from dcdea_ros.offline import bag_samples, simulate_instrumented

    if args.solver not in solvers.names(realtime=True):
        return _err(f"--solver {args.solver}: an instrument or faults step the device, which needs a real-time "
                    f"method ({', '.join(solvers.names(realtime=True))})")
    names = simulate_column_names(scene)[1:]
    rows = int(round(args.duration_s / args.dt_s)) // args.record_every + 1
    bag_writer = _checked_outputs(args, rows * 2 * len(names) * CSV_BYTES_PER_VALUE, "", "write_device_bag")
    if isinstance(bag_writer, int):
        return bag_writer
    try:
        run = simulate_instrumented(scene, names, args.solver, args.dt_s, args.duration_s, args.record_every)
    except (ConfigError, OutputError) as exc:
        return _err(str(exc))
    cols = run.columns

    def write_bag():
        if bag_writer is None:
            return None
        # the live device's 250 Hz on the CSV's rows (as the ideal bag: _bag_outputs)
        stride = max(1, int(round(BAG_PUBLISH_PERIOD_S / (args.dt_s * args.record_every))))
        return bag_writer(args.bag, scene, bag_samples(run, stride * args.record_every), run.dt_ns,
                          storage=args.bag_storage)

    created = missing_parents(Path(args.bag)) if args.bag else []
    try:
        if args.csv:
            with atomic_file(args.csv) as fh:
                w = csv.writer(fh)
                w.writerow(list(cols))
                _write_csv_rows(w, cols)
                counts = write_bag()
        else:
            counts = write_bag()
    except Exception as exc:  # nothing half-written: the CSV's temporary file is gone, the new bag removed
        if args.bag:
            remove_new_tree(args.bag, created)
        if isinstance(exc, OSError):
            return _err(f"writing {' and '.join(o for o in (args.csv, args.bag) if o)}: {exc}")
        if isinstance(exc, (ValueError, RuntimeError)):  # a bag writer's one-line error
            return _err(str(exc))
        raise
    if counts is not None:
        print(f"bag {args.bag}: {sum(counts.values())} messages on {len(counts)} topics (the measured values; "
              "the true ones on dcdea/truth)")
    d = cols["stroke_m_true"]
    status = "stable" if run.stable else "UNSTABLE"
    events = ", ".join(f"{n}@{t:.3f}s" for n, t in run.events.items()) or "none"
    print(f"{scene.name}: {len(d)} samples, {cols['t_s'][-1]:.3f} s, true stroke {d.min() * 1e3:.3f}.."
          f"{d.max() * 1e3:.3f} mm, {status}, events: {events}, instrument and faults applied"
          + (f", csv {args.csv}" if args.csv else ""))
    return 0 if run.stable else 1


def _bag_outputs(args, scene, pieces):
    """Outputs at the live device's publish period (250 Hz) over the whole streamed run, or every
    sample if the run is recorded more coarsely."""
    from sim_core.runs import Run, outputs_series

    stride = max(1, int(round(BAG_PUBLISH_PERIOD_S / (args.dt_s * args.record_every))))
    index = 0  # index in the whole run of this piece's first new sample
    for run, start in pieces:
        first = start + (-index) % stride  # the first sample of this piece on the whole run's stride
        if first < len(run.t_s):
            tail = Run(run.scene, run.solver, run.t_s[first:], {k: v[first:] for k, v in run.y.items()})
            yield from outputs_series(tail, scene, scene.drive, stride)
        index += len(run.t_s) - start


def _free_bytes(path) -> int:
    import shutil

    from sim_core.output_paths import missing_parents

    p = Path(path)
    missing = missing_parents(p)
    base = missing[-1].parent if missing else (p.parent if str(p.parent) else Path("."))
    try:
        return shutil.disk_usage(base if str(base) else ".").free
    except OSError:
        return 0


def _bar(args, n_steps: int, name: str):
    """A progress bar over the steps of a streamed (long) run, on a terminal's stderr."""
    if args.no_progress or n_steps <= CHUNK_STEPS:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:
        return None
    return tqdm(total=n_steps, desc=f"simulate {name}", unit="step", unit_scale=True, disable=None, leave=False)


# ------------------------------------------------------------------------------------ sweep

def _cmd_sweep(args) -> int:
    import time

    from sim_core import sweep
    from sim_core.output_paths import OutputError, check_file
    from sim_core.params import ConfigError

    t0 = time.perf_counter()
    try:
        spec = sweep.load_spec(args.spec)
        out = Path(args.out) if args.out else Path("out/sweep") / Path(args.spec).stem
        check_file("--out", out / "sweep.csv")
        res = sweep.run_sweep(spec, out, scheduler=args.scheduler, progress=not (args.no_progress or args.json),
                              n_workers=args.workers)
    except (ConfigError, OutputError) as exc:
        return _err(str(exc))
    wall = time.perf_counter() - t0
    if args.json:
        print(json.dumps({"rows": res.rows, "table": str(res.table), "wall_s": round(wall, 3)}))
    else:
        print(f"sweep {Path(args.spec).stem}: {res.rows} rows ({res.computed} computed now) in {wall:.1f} s, "
              f"{res.table}")
    return 0


# -------------------------------------------------------------------------------------- fit

def _cmd_fit(args) -> int:
    import time

    from sim_core import fit, scenarios
    from sim_core.output_paths import OutputError, check_file
    from sim_core.params import ConfigError, parse_override
    from sim_core.scene import load_scene

    try:
        from dcdea_ros import fit_run
    except ImportError as exc:
        return _err(f"fitting needs dcdea_ros.fit_run ({exc})")
    t0 = time.perf_counter()
    run_paths = [Path(r) for r in args.run]
    out = Path(args.out) if args.out else Path("out/fit") / run_paths[0].stem
    paths = [p.strip() for p in args.fit.split(",") if p.strip()]
    try:
        overrides = dict(parse_override(text) for text in args.set or [])
        scene = scenarios.variant(load_scene(args.scene), overrides)
        stem = f"{scene.name}_fit"
        files = fit_run.output_files(out, stem)
        for f in files.values():
            check_file("--out", f)
        datasets = [fit_run.read_run(r) for r in run_paths]
        for text in args.run_set or []:
            k, _, item = text.partition(":")
            if not (k.isdigit() and 1 <= int(k) <= len(datasets)) or not item.startswith("drive."):
                raise ConfigError(f"--run-set {text!r}: expected K:drive.field=value with K in 1..{len(datasets)}")
            path, value = parse_override(item)
            datasets[int(k) - 1].overrides[path] = value
        res = fit.fit(scene, datasets if len(datasets) > 1 else datasets[0], paths, dt_s=args.dt_s,
                      solver=args.solver, drive=args.drive, loss=args.loss, starts=args.starts)
        wall = time.perf_counter() - t0
        report = fit_run.report(res, datasets[0], files, ", ".join(map(str, run_paths)), scene.name, wall)
        fit_run.write_outputs(res, datasets[0], files, stem, report)
    except (ConfigError, OutputError) as exc:
        return _err(str(exc))
    rc = 0 if not res.misfit or args.accept_misfit else 3
    if args.json:
        keys = ("fitted", "residual_rms", "scene_file", "wall_s", "warnings", "drive_input", "misfit")
        print(json.dumps({k: report[k] for k in keys}))
    else:
        _print_fit(res, paths, run_paths, scene.name, wall, files)
    if rc:
        print(f"dcdea: error: the model does not fit the data ({len(res.misfit)} finding(s), see the warnings); "
              f"--accept-misfit takes the fit as it is", file=sys.stderr)
    return rc


def _print_fit(res, paths, run_paths, scene_name, wall, files) -> None:
    samples = sum(len(d.t_s) for d in res.datasets)
    print(f"fit of {len(paths)} parameter(s) of {scene_name} to {', '.join(map(str, run_paths))} ({samples} samples; "
          f"{', '.join(res.residual_rms)}; input: {res.drive_input}; loss {res.loss}), {res.n_eval} runs, {wall:.1f} s")
    w = max(len(p) for p in paths)
    for p, f in res.fitted().items():
        lo, hi = f["ci95"]
        ci = (f"95 % CI [{lo:.6g}, {hi:.6g}] ({f['interval']})" if lo is not None and hi is not None
              else "95 % CI unbounded (unidentifiable from these data)")
        print(f"  {p:{w}s}  {f['value']:.6g}  {ci}  (start {f['start']:.6g})")
    print("  correlation:")
    for p, row in zip(paths, res.corr):
        print(f"    {p:{w}s} " + " ".join(f"{c:+.3f}" for c in row))
    print("  RMS residual / data noise: " + ", ".join(
        f"{k} {g['rms']:.3g} / {g['noise']:.3g}" for k, g in res.goodness.items()))
    for msg in res.warnings:
        print(f"  warning: {msg}")
    print(f"wrote {files['scene']} (dcdea simulate --scene {files['scene']}), {files['png']}, {files['report']}")


# ------------------------------------------------------------------------------ linearize
def _cmd_linearize(args) -> int:
    from sim_core import linear
    from sim_core.params import ConfigError

    try:
        return linear.command(args.scene, args.at, args.set, as_json=args.json, png=args.png)
    except (ConfigError, ValueError) as exc:
        return _err(str(exc))


# ------------------------------------------------------------------------------ bench, plot

def _cmd_bench(args) -> int:
    try:
        from dcdea_programs import bench
    except ImportError as exc:
        return _err(f"benchmarks are not available (dcdea_programs.bench could not be imported: {exc})")
    rc = bench.main(list(args.rest))
    return int(rc or 0)


def _cmd_plot(args) -> int:
    try:
        from dcdea_ros.plot_bag import plot_bag
    except ImportError as exc:
        return _err(f"plotting bags is not available (dcdea_ros.plot_bag could not be imported: {exc})")
    if not Path(args.bag).exists():
        return _err(f"bag {args.bag!r} does not exist")
    from sim_core.output_paths import OutputError, check_file

    try:
        check_file("--png", args.png)
    except OutputError as exc:
        return _err(str(exc))
    try:
        from dcdea_ros.bag_io import read_series

        read_series(args.bag, topics=())  # opens the bag (metadata, storage) before any plotting
    except Exception as exc:  # noqa: BLE001 - rosbags' ReaderError, a truncated or foreign file, ...
        text = " ".join(str(exc).split())[:200] or type(exc).__name__
        return _err(f"bag {args.bag}: not a readable rosbag2 bag ({type(exc).__name__}: {text})")
    try:
        result = plot_bag(args.bag, args.png)
    except (ValueError, OSError) as exc:
        return _err(str(exc))
    except Exception as exc:  # noqa: BLE001 - a message the reader cannot decode (a bag cut mid-chunk)
        text = " ".join(str(exc).split())[:200] or type(exc).__name__
        return _err(f"bag {args.bag}: cannot read its messages ({type(exc).__name__}: {text})")
    print(f"wrote {result if isinstance(result, (str, Path)) else args.png}")
    return 0


# ----------------------------------------------------------------------------------- parser

def build_parser() -> argparse.ArgumentParser:
    from sim_core import solvers
    from sim_core.fit import LOSSES as fit_losses

    p = _Parser(prog="dcdea", description="Offline tools for the DCDEA model (no ROS needed).")
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB", parser_class=_Parser)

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
    m.add_argument("--rtol", type=float, default=None, help="adaptive solvers: relative tolerance (default 1e-6)")
    m.add_argument("--atol", type=float, default=None,
                   help="adaptive solvers: absolute tolerance, all states (default rtol x each state's scale)")
    m.add_argument("--dt-s", type=float, default=5e-4, help="step [s] (default 0.5 ms)")
    m.add_argument("--duration-s", type=float, required=True, help="simulated time [s]")
    m.add_argument("--record-every", type=int, default=1, help="write every N-th step (default 1)")
    m.add_argument("--csv", default=None, help="CSV output path")
    m.add_argument("--bag", default=None, help="rosbag2 output directory (the live device's topics)")
    m.add_argument("--bag-storage", default="mcap", choices=("mcap", "sqlite3"), help="bag storage (default mcap)")
    m.add_argument("--no-progress", action="store_true", help="no progress bar (shown for long runs on a terminal)")
    m.set_defaults(func=_cmd_simulate)

    w = sub.add_parser("sweep", help="a design sweep over parameter and drive paths (one row per scenario)")
    w.add_argument("spec", metavar="SPEC.yaml", help="the sweep spec (sim_core.sweep)")
    w.add_argument("--out", default=None, help="output directory (default out/sweep/<spec name>)")
    w.add_argument("--scheduler", default=None, metavar="local|ADDRESS",
                   help="run on Dask distributed: 'local' starts a LocalCluster, an address joins a scheduler")
    w.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (default 2)")
    w.add_argument("--json", action="store_true", help='one JSON object: {"rows", "table", "wall_s"}')
    w.add_argument("--no-progress", action="store_true", help="no progress bar")
    w.set_defaults(func=_cmd_sweep)

    f = sub.add_parser("fit", help="fit scene parameters to a recorded run (bag or CSV)")
    f.add_argument("run", metavar="RUN", nargs="+",
                   help="a bag of our topics, or a CSV with t_s, supply_top_v, supply_bottom_v, stroke_m[, "
                        "current_top_a, current_bottom_a]; several runs of one device are fitted together")
    f.add_argument("--scene", required=True, help="scene name (config/scenes) or a scene YAML path: the start values")
    f.add_argument("--fit", required=True, metavar="SECTION.FIELD[,...]", help="the parameters to fit")
    f.add_argument("--set", action="append", metavar="PATH=VALUE", help="override a parameter or drive field first")
    f.add_argument("--solver", default="ros2", choices=solvers.names("fixed"),
                   help="fixed-step method (sim_core.solvers; default ros2)")
    f.add_argument("--dt-s", type=float, default=5e-4, help="simulation step [s] (default 0.5 ms)")
    f.add_argument("--drive", default="auto", choices=("auto", "scene", "recorded"),
                   help="the model's input: the scene's drive, the recorded supplies (zero-order hold), or auto "
                        "(the scene's drive when the recorded supplies follow it)")
    f.add_argument("--run-set", action="append", metavar="K:drive.FIELD=VALUE",
                   help="the drive of run K (1-based) when it differs from the scene's, e.g. 2:drive.amplitude_v=5000")
    f.add_argument("--loss", default="linear", choices=fit_losses,
                   help="least-squares loss: linear, or a robust one against outliers (soft_l1, huber, ...)")
    f.add_argument("--starts", type=int, default=None,
                   help="multi-start points (default: 3 x parameters when the first fit misfits; 0: never)")
    f.add_argument("--accept-misfit", action="store_true",
                   help="exit 0 even when the model does not fit the data (a systematic residual, a time offset)")
    f.add_argument("--out", default=None, help="output directory (default out/fit/<run name>)")
    f.add_argument("--json", action="store_true", help="one JSON object on stdout")
    f.set_defaults(func=_cmd_fit)

    li = sub.add_parser("linearize", help="the small-signal state-space model at held supplies (sim_core.linear)")
    li.add_argument("--scene", required=True, help="scene name (config/scenes) or a scene YAML path")
    li.add_argument("--at", required=True, metavar="top=V1,bottom=V2", help="the held supply voltages [V]")
    li.add_argument("--set", action="append", metavar="PATH=VALUE", help="override a parameter first (repeatable)")
    li.add_argument("--json", action="store_true", help="one JSON object: A, B, C, D, names, poles")
    li.add_argument("--png", default=None, help="write the Bode plot of stroke per volt here")
    li.set_defaults(func=_cmd_linearize)

    b = sub.add_parser("bench", help="solver benchmarks (dcdea_programs.bench)", add_help=False)
    b.add_argument("rest", nargs=argparse.REMAINDER)
    b.set_defaults(func=_cmd_bench)

    from dcdea_ros import replay

    r = sub.add_parser("replay", help="drive the device with a bag's commands, compare with its outputs")
    replay.add_arguments(r)
    r.set_defaults(func=replay.run_cli)

    pl = sub.add_parser("plot", help="plot a bag to a PNG")
    pl.add_argument("bag")
    pl.add_argument("--png", required=True)
    pl.set_defaults(func=_cmd_plot)
    return p


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (``dcdea VERB: error: ...``), exit 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


# ------------------------------------------------------------------------- signals, exit codes

#: After Ctrl-C or SIGTERM the verb gets this long to unwind (its own clean-up: the temporary file
#: of an atomic write, a half-written bag); then the process removes what it registered and exits.
INTERRUPT_GRACE_S = 0.5


class _Interrupt:
    """The signal rule of one ``main()``: the first SIGINT/SIGTERM raises KeyboardInterrupt at the next
    Python instruction (a compiled numba call finishes first) and starts a watchdog; the watchdog
    ends the process after INTERRUPT_GRACE_S, removing the new outputs it was told about, whatever
    the verb is doing. Later signals are ignored while it unwinds."""

    def __init__(self, new_outputs: list[Path]):
        import threading

        self.signum = 0
        self.new_outputs = new_outputs
        self.previous: dict = {}
        self.done = threading.Event()  # main() returned: the watchdog stands down

    def install(self) -> None:
        import signal
        import threading

        if threading.current_thread() is not threading.main_thread():
            return
        for sig in (signal.SIGINT, signal.SIGTERM):
            self.previous[sig] = signal.signal(sig, self._handler)

    def restore(self) -> None:
        import signal

        self.done.set()
        for sig, h in self.previous.items():
            signal.signal(sig, h)

    def _handler(self, signum, frame):
        if self.signum:
            return
        self.signum = signum
        import threading

        threading.Thread(target=self._watchdog, name="dcdea-interrupt", daemon=True).start()
        raise KeyboardInterrupt

    def _watchdog(self) -> None:
        import os

        if self.done.wait(INTERRUPT_GRACE_S):
            return
        self.clean_up()
        print(self.message(), file=sys.stderr, flush=True)
        os._exit(self.code)

    def clean_up(self) -> None:
        from sim_core.output_paths import remove_new_tree

        for path in self.new_outputs:
            if path.is_dir():
                remove_new_tree(path)
            for tmp in (path.parent if str(path.parent) else Path(".")).glob(f".{path.name}.*.partial"):
                try:
                    tmp.unlink()
                except OSError:
                    pass

    @property
    def code(self) -> int:
        return 128 + (self.signum or 2)

    def message(self) -> str:
        import signal

        name = signal.Signals(self.signum or signal.SIGINT).name
        return f"dcdea: interrupted ({name}); nothing half-written is left"


def _new_outputs(args) -> list[Path]:
    """Outputs of this verb that do not exist yet (removed if it is interrupted)."""
    paths = [getattr(args, name, None) for name in ("bag", "csv", "png")]
    return [Path(p) for p in paths if p and not Path(p).exists()]


def main(argv: list[str] | None = None) -> int:
    import os

    as_program = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    rule = _Interrupt([])
    rule.install()  # before the imports: an interrupt at any moment is one line
    try:
        if argv and argv[0] == "bench":  # everything after the verb belongs to dcdea_programs.bench (incl. --help)
            args = argparse.Namespace(rest=argv[1:], func=_cmd_bench)
        else:
            args = build_parser().parse_args(argv)
        rule.new_outputs = _new_outputs(args)
        rc = int(args.func(args) or 0)
        if rule.signum:  # the verb swallowed the interrupt: it still ends the run
            raise KeyboardInterrupt
        return rc
    except BaseException as exc:  # noqa: BLE001 - every way out is one line and an exit status
        if rule.signum or isinstance(exc, KeyboardInterrupt):
            # a SystemError from numba's dispatcher carries the KeyboardInterrupt raised inside a compiled call
            rule.signum = rule.signum or 2
            rule.clean_up()
            print(rule.message(), file=sys.stderr)
            if as_program:  # skip the interpreter's tear-down (numba, dask: up to a second): nothing is left to do
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(rule.code)
            return rule.code
        if isinstance(exc, SystemExit):
            raise
        if isinstance(exc, MemoryError):
            return _err("out of memory (the run asks for more than this machine has; use a coarser step or "
                        "a shorter run)")
        if os.environ.get("DCDEA_DEBUG"):
            raise
        text = " ".join(str(exc).split())[:300]
        return _err(f"{type(exc).__name__}: {text} (an unexpected error, please report; DCDEA_DEBUG=1 shows "
                    f"the traceback)")
    finally:
        rule.restore()


if __name__ == "__main__":
    sys.exit(main())
