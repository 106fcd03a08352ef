"""``dcdea bench``: the speed/accuracy trade of every solver on every scene, measured.

For each scene x solver x step size (fixed-step, compiled) or relative tolerance (scipy
``solve_ivp`` LSODA / Radau on the same rhs, restarted at every drive edge) one row:

- cost: ``wall_s_per_sim_s`` (best of a few repeats after a compiling run; one thread;
  the run records nothing, so only stepping and health checks are timed; the adaptive rows: the median of
  ``MATCH_REPEATS`` passes, each scene's rows interleaved within a pass, ``time_adaptive``) and
  ``real_time_factor`` = 1 / wall_s_per_sim_s;
- ``stroke_error_rel``: RMS of d - d_ref over the last drive period, divided by the
  reference's peak-to-peak stroke over that period;
- ``energy_error_rel``: on scenes with a dissipative load (mass_dashpot, the leg)
  |W_out - W_out,ref| / |W_out,ref|, W_out = eq (17) = the trapezoid of ``p_load_w`` over the
  last period on the common sample grid (``energy_observable`` = "w_out"); on scenes without
  one (bare, payload) the RMS error of the strain energy (eq 22) over the last period over the
  reference's peak-to-peak (``energy_observable`` = "strain_energy");
- ``stable``: no fatal event (non_finite, unstable); ``events``: every event the solver named.

The reference is ``runs.reference`` at rtol = 1e-11 (LSODA; in ``--full`` runs also checked
against Radau at 1e-10, ``summary.reference_check``). The same reference samples every
row's error; a step size that does not divide the sample grid is not used.

Reduced scenes (``rows`` with ``kind`` = "reduced"): a scene with physics dropped (fidelity
overrides, or the quasi_static scene) against the reference of the full scene on the same
drive: the error is the cost of dropping that physics, not a solver error.

The sweep (``summary.sweep_wall_s``): the energetic map of Figs 12-15 on a 30 x 30 log grid
f = 0.1-10 Hz x c = 0.1-100 N s/m, square and half-wave sine (1800 scenarios), via
``runs.run_batch`` (ros2, Jacobian every 10 steps and at every edge) on 2 threads, one
batch call per frequency with a step <= 5 ms and >= 1 s of settling (``sweep_plan``).

Each matched cell of the compiled adaptive methods (``summary.speedup_adaptive``) also carries its split:
``nfev_ratio`` (LSODA's rhs calls over the method's at that error, deterministic) times
``per_call_cost_ratio`` (LSODA's cost per rhs call over the method's), and ``rhs_only_bound`` (the speed-up
if the method paid for its rhs calls alone, at ``rhs_call_cost``'s price of one compiled call).

Output: ``bench.csv``, ``work_precision.png`` (stroke error vs cost, log-log, a curve per
solver, a panel per scene), ``bench.json``; with ``--json`` the same object on stdout.
Timings on a shared machine are noisy: best of repeats, and the spread is not a claim.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim_core import solvers as _solvers
from sim_core.studies import jsonable as _jsonable

__all__ = ["main", "Row", "bench_rows", "sweep", "SAMPLE_S", "REF_RTOL"]

SAMPLE_S = 1e-3  # error sample grid [s] (coarser steps sample on their own grid)
REF_RTOL = 1e-11
REF_METHOD = "LSODA"
JAC_REUSE = 10  # jac_every of the "/j10" Rosenbrock variants
FIXED = tuple((s, 1) for s in _solvers.names("fixed")) + tuple((s, JAC_REUSE) for s in
                                                                  _solvers.names("fixed", stiff_stable=True))
ADAPTIVE = _solvers.names("adaptive")  # the compiled adaptive methods (sim_core.adaptive)
ADAPTIVE_RTOL_FULL = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9)
ADAPTIVE_RTOL_QUICK = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)  # 1e-2: rodas5p's error at 1e-3 is below
#   1e-5 on mass_dashpot (6.2e-6), which left that cell unmatched and out of the worst-cell figure
MATCH_ERRORS = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7)  # stroke errors at which adaptive methods meet LSODA
MATCH_REPEATS = 3  # every adaptive row (LSODA and the compiled methods) is timed in this many passes over all
#                    of them; each matched cell's speed-up is the median over the passes (spread: min, max)
DT_FULL = (1e-5, 1e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2)
DT_QUICK = (1e-4, 1e-3, 1e-2)
RTOL_FULL = {"LSODA": (1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9), "Radau": (1e-3, 1e-5, 1e-7)}
RTOL_QUICK = {"LSODA": (1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-9)}
SCENES_FULL = ("bare", "quasi_static", "mass_dashpot", "payload", "leg_squat", "leg_energy_recovery")
SCENES_QUICK = ("bare", "mass_dashpot", "leg_energy_recovery")
# (full scene, label, overrides or a scene name) -- what each reduced scene drops
REDUCTIONS = (
    ("bare", "quasi_static scene", "quasi_static"),
    ("bare", "inertia=quasi_static", {"fidelity.inertia": "quasi_static"}),
    ("bare", "electrical=ideal", {"fidelity.electrical": "ideal"}),
    ("bare", "electrical=rc", {"fidelity.electrical": "rc"}),
    ("bare", "material=elastic", {"fidelity.material": "elastic"}),
    ("bare", "material=viscous", {"fidelity.material": "viscous"}),
    ("bare", "capacitance=deforming (adds physics)", {"fidelity.capacitance": "deforming"}),
    ("mass_dashpot", "inertia=quasi_static", {"fidelity.inertia": "quasi_static"}),
    ("mass_dashpot", "electrical=ideal", {"fidelity.electrical": "ideal"}),
    ("mass_dashpot", "material=elastic", {"fidelity.material": "elastic"}),
    ("mass_dashpot", "material=viscous", {"fidelity.material": "viscous"}),
    ("leg_energy_recovery", "inertia=quasi_static", {"fidelity.inertia": "quasi_static"}),
    ("leg_energy_recovery", "electrical=ideal", {"fidelity.electrical": "ideal"}),
    ("leg_energy_recovery", "electrical=rc", {"fidelity.electrical": "rc"}),
    ("leg_energy_recovery", "material=elastic", {"fidelity.material": "elastic"}),
    ("leg_energy_recovery", "material=viscous", {"fidelity.material": "viscous"}),
    ("leg_energy_recovery", "electrical=ideal,material=elastic",
     {"fidelity.electrical": "ideal", "fidelity.material": "elastic"}),
)
REDUCTIONS_QUICK = ("quasi_static scene", "inertia=quasi_static", "electrical=ideal", "material=elastic",
                    "electrical=ideal,material=elastic")
REDUCED_SOLVER = ("ros2", JAC_REUSE)
REDUCED_DT = 1e-3
SWEEP_N = 30
SWEEP_DT_MAX_S = 5e-3
SWEEP_SETTLE_S = 1.0
SWEEP_MIN_CYCLES = 2
SWEEP_THREADS = 2
TARGET_RTF = 1000.0
TARGET_STROKE_ERR = 0.01
TARGET_SPEEDUP = 50.0  # issue 19 (was 20, issue 11)
TARGET_SWEEP_S = 10.0
TARGET_REDUCED_SPEEDUP = 10.0  # issue 19: the linear model's row, small-signal drive
TARGET_REDUCED_ERR = 0.05
TARGET_SWEEP_ADAPTIVE_S = 2.0  # issue 11: the map at its present W_out accuracy, 2 cores
SWEEP_ADAPTIVE = ("rodas3", 1e-3)  # (method, rtol) of the adaptive map
CSV_FIELDS = ("kind", "scene", "variant", "solver", "jac_every", "dt_s", "rtol", "wall_s_per_sim_s",
              "real_time_factor", "stroke_error_rel", "energy_error_rel", "energy_observable", "stable", "events",
              "n_states", "repeats", "nfev", "speedup_vs_full", "wall_repeats", "peak_error_rel")


@dataclass
class Row:
    kind: str  # fixed | adaptive | reduced | reference
    scene: str
    solver: str
    wall_s_per_sim_s: float
    stroke_error_rel: float
    energy_error_rel: float
    energy_observable: str
    stable: bool
    events: str = ""
    variant: str = ""
    jac_every: int | None = None
    dt_s: float | None = None
    rtol: float | None = None
    n_states: int = 0
    repeats: int = 0
    nfev: int | None = None
    speedup_vs_full: float | None = None  # reduced rows: alternating-timing ratio full / reduced
    wall_repeats: list | None = None  # adaptive rows: wall_s_per_sim_s of each timing pass (MATCH_REPEATS)
    peak_error_rel: float | None = None  # reduced_linear rows: max |d - d_ref| / max |d_ref - d_e|

    @property
    def real_time_factor(self) -> float:
        return 1.0 / self.wall_s_per_sim_s if self.wall_s_per_sim_s > 0 else float("inf")

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in CSV_FIELDS if k != "real_time_factor"}
        d["real_time_factor"] = self.real_time_factor
        return {k: d[k] for k in CSV_FIELDS}


def _log(msg: str, quiet: bool) -> None:
    if not quiet:
        print(msg, file=sys.stderr, flush=True)


def _best_time(fn, budget_s: float, max_repeats: int = 25) -> tuple[float, int]:
    """Best wall time of fn() over repeats: at least 3 (1 if a single run exceeds the budget),
    more while the budget lasts, at most max_repeats. The minimum is the least contaminated by other load.
    (``_best_times_interleaved`` of fn alone: one rule for both.)"""
    best, n = _best_times_interleaved([fn], budget_s, max_repeats)
    return best[0], n[0]


def _best_times_interleaved(fns, budget_s: float, max_repeats: int = 25, burst: int = 3,
                            clock=time.perf_counter) -> tuple[list[float], list[int]]:
    """``_best_time`` of every fn of ``fns``, run in rounds: each round runs every fn still timed ``burst``
    times back to back, fn after fn (the order reversed every other round), so that all of them see the
    machine of the same seconds.

    The burst: the first run after another fn's runs finds the caches cold. rodas5p's best of 9 runs, each
    after an LSODA run, was 16-17 % above its best of 9 back to back; in bursts of 3, 2 %; LSODA's within 2 %
    either way (the leg and mass_dashpot, 25 alternations each). Each fn keeps the rule of its own, tested
    after every run: it is done at max_repeats runs, or once its runs have spent the budget and number at
    least 3 (1 if its last run alone exceeded the budget); then it leaves the rounds. Returns (the best time
    of each fn, its number of runs)."""
    best = [math.inf] * len(fns)
    spent = [0.0] * len(fns)
    runs = [0] * len(fns)
    last = [0.0] * len(fns)

    def done(i):
        return runs[i] >= max_repeats or (spent[i] >= budget_s and runs[i] >= (1 if last[i] > budget_s else 3))

    active = list(range(len(fns)))
    rnd = 0
    while active:
        for i in (active if rnd % 2 == 0 else active[::-1]):
            for _ in range(burst):
                t0 = clock()
                fns[i]()
                dt = clock() - t0
                best[i] = min(best[i], dt)
                spent[i] += dt
                runs[i] += 1
                last[i] = dt
                if done(i):
                    break
        active = [i for i in active if not done(i)]
        rnd += 1
    return best, runs


def _best_time_pair(fa, fb, budget_s: float, rounds: int = 15) -> tuple[float, float]:
    """Best times of fa and fb measured alternately, so that both see the same load."""
    ba = bb = math.inf
    spent = 0.0
    for k in range(rounds):
        t0 = time.perf_counter()
        fa()
        t1 = time.perf_counter()
        fb()
        t2 = time.perf_counter()
        ba, bb = min(ba, t1 - t0), min(bb, t2 - t1)
        spent += t2 - t0
        if spent >= 2 * budget_s and k >= 2:
            break
    return ba, bb


# ------------------------------------------------------------------------------------ errors
@dataclass
class _Truth:
    """Reference outputs on the last-period sample grid of one scenario."""

    t: np.ndarray  # sample times [s], multiples of SAMPLE_S
    k: np.ndarray  # integer sample index round(t / SAMPLE_S)
    stroke: np.ndarray
    energy: np.ndarray  # p_load_w (w_out) or strain_energy_j
    observable: str
    events: tuple
    wall_s: float
    run: object


def _energy_observable(scene) -> str:
    kind = scene.params.load.kind
    return "w_out" if kind in ("mass_dashpot", "leg") else "strain_energy"


def _last_period_grid(scene):
    T = scene.duration_s
    P = scene.drive.period_s
    k1 = int(round(T / SAMPLE_S))
    k0 = int(round((T - P) / SAMPLE_S))
    k = np.arange(k0, k1 + 1)
    return k, k * SAMPLE_S


def _truth(scene, method=REF_METHOD, rtol=REF_RTOL, observable: str | None = None) -> _Truth:
    from sim_core import runs

    k, t = _last_period_grid(scene)
    t_eval = np.concatenate([[0.0], t]) if t[0] > 0 else t
    t0 = time.perf_counter()
    ref = runs.reference(scene, t_eval, method=method, rtol=rtol)
    wall = time.perf_counter() - t0
    sl = slice(len(t_eval) - len(t), None)
    obs = observable or _energy_observable(scene)
    energy = ref["p_load_w"][sl] if obs == "w_out" else ref["strain_energy_j"][sl]
    return _Truth(t, k, ref["stroke_m"][sl].copy(), energy.copy(), obs, tuple(n for n, _ in ref.events), wall, ref)


def _errors(truth: _Truth, t: np.ndarray, stroke: np.ndarray, energy: np.ndarray) -> tuple[float, float]:
    """(stroke_error_rel, energy_error_rel) of samples (t, ...) against the truth on the
    common subset of the truth grid; NaN when the run ended before the last period."""
    kk = np.rint(t / SAMPLE_S).astype(np.int64)
    on_grid = np.abs(t / SAMPLE_S - kk) < 1e-6
    pos = {int(v): j for j, v in enumerate(truth.k)}
    idx_run = [j for j in np.flatnonzero(on_grid) if int(kk[j]) in pos]
    if len(idx_run) < 2 or t[-1] < truth.t[-1] - 1e-9:  # too few samples, or the run ended early
        return float("nan"), float("nan")
    idx_ref = [pos[int(kk[j])] for j in idx_run]
    d, dr = stroke[idx_run], truth.stroke[idx_ref]
    pp = float(np.max(dr) - np.min(dr))
    e_s = float(np.sqrt(np.mean((d - dr) ** 2)) / pp) if pp > 0 else float("nan")
    e, er = energy[idx_run], truth.energy[idx_ref]
    tt = truth.t[idx_ref]
    if truth.observable == "w_out":
        w = float(np.sum(0.5 * (e[1:] + e[:-1]) * np.diff(tt)))
        wr = float(np.sum(0.5 * (er[1:] + er[:-1]) * np.diff(tt)))
        e_e = abs(w - wr) / abs(wr) if wr != 0 else float("nan")
    else:
        ppe = float(np.max(er) - np.min(er))
        e_e = float(np.sqrt(np.mean((e - er) ** 2)) / ppe) if ppe > 0 else float("nan")
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(e))):
        return float("inf"), float("inf")
    return e_s, e_e


def _run_series(run, observable):
    return run.t_s, run["stroke_m"], (run["p_load_w"] if observable == "w_out" else run["strain_energy_j"])


# ------------------------------------------------------------------------------------ rows
def _fixed_row(scene, solver, jac_every, dt, truth, budget, kind="fixed", variant="") -> Row:
    from sim_core import runs

    n_steps = int(round(scene.duration_s / dt))
    if abs(n_steps * dt - scene.duration_s) > 1e-9 * scene.duration_s:
        raise ValueError(f"dt_s: {dt} does not divide the scene duration {scene.duration_s}")
    rec = max(1, int(round(SAMPLE_S / dt)))
    run = runs.simulate(scene, solver, dt, record_every=rec, jac_every=jac_every)  # compiles; the error run
    wall, reps = _best_time(lambda: runs.simulate(scene, solver, dt, record_every=n_steps + 1, jac_every=jac_every),
                            budget)
    stable = run.stable
    e_s, e_e = _errors(truth, *_run_series(run, truth.observable))
    if not stable:
        e_s = e_e = float("nan")
    names = [n for n, _ in run.events]
    return Row(kind, scene.name, solver, wall / scene.duration_s, e_s, e_e, truth.observable, stable,
               ";".join(names), variant, jac_every, dt, None, scene.n_states, reps)


def _adaptive_row(scene, method, rtol, truth) -> Row:
    """solve_ivp's ``method`` at rtol: its error on the last period's grid (its cost: ``time_adaptive``)."""
    from sim_core import runs

    k, t = _last_period_grid(scene)
    t_eval = np.concatenate([[0.0], t])
    run = runs.reference(scene, t_eval, method=method, rtol=rtol)
    sl = slice(1, None)
    obs = truth.observable
    e_s, e_e = _errors(truth, t, run["stroke_m"][sl], (run["p_load_w"] if obs == "w_out" else
                                                          run["strain_energy_j"])[sl])
    return Row("adaptive", scene.name, f"solve_ivp:{method}", float("nan"), e_s, e_e, obs, run.stable,
               ";".join(n for n, _ in run.events), "", None, None, rtol, scene.n_states, 0,
               getattr(run, "nfev", None))


def _own_adaptive_row(scene, solver, rtol, truth, budget) -> Row:
    """A compiled adaptive method (sim_core.adaptive) at rtol: the error from a run sampled on
    the 1 ms grid, the cost from a run that records only its two end points (budget None: not timed
    here, ``time_adaptive`` times it)."""
    from sim_core import runs

    T = scene.duration_s
    run = runs.simulate(scene, solver, SAMPLE_S, rtol=rtol)  # compiles; the error run
    e_s, e_e = _errors(truth, *_run_series(run, truth.observable))
    if not run.stable:
        e_s = e_e = float("nan")
    wall, reps = (float("nan"), 0) if budget is None else _best_time(
        lambda: runs.simulate(scene, solver, T, rtol=rtol), budget)
    return Row("adaptive", scene.name, solver, wall / T, e_s, e_e, truth.observable, run.stable,
               ";".join(n for n, _ in run.events), "", None, None, rtol, scene.n_states, reps, run.nfev)


def bench_rows(scenes, dts, rtols, budget_s, quiet=False, truths=None, adaptive_rtols=ADAPTIVE_RTOL_QUICK):
    """Fixed-step and adaptive rows for every scene (quasi_static rows go to the reduced set); the adaptive
    rows' errors first, then their costs in ``time_adaptive``'s passes."""
    from sim_core.scene import load_scene

    rows = []
    truths = {} if truths is None else truths
    for name in scenes:
        if name == "quasi_static":
            continue
        scene = load_scene(name)
        if name not in truths:
            truths[name] = _truth(scene)
        truth = truths[name]
        _log(f"[bench] {name}: reference {REF_METHOD} rtol={REF_RTOL:g} in {truth.wall_s:.2f} s", quiet)
        for solver, je in FIXED:
            for dt in dts:
                row = _fixed_row(scene, solver, je, dt, truth, budget_s)
                rows.append(row)
                _log(f"  {name:20s} {solver:5s} j{je:<3d} dt={dt:<7g} {row.wall_s_per_sim_s * 1e3:8.3f} ms/s "
                     f"err_d={row.stroke_error_rel:.2e} err_E={row.energy_error_rel:.2e} {row.events}", quiet)
        for method, tols in rtols.items():
            for rtol in tols:
                row = _adaptive_row(scene, method, rtol, truth)
                rows.append(row)
                _log(f"  {name:20s} {method:5s} rtol={rtol:<7g} "
                     f"err_d={row.stroke_error_rel:.2e} err_E={row.energy_error_rel:.2e}", quiet)
        for solver in ADAPTIVE:
            for rtol in adaptive_rtols:
                row = _own_adaptive_row(scene, solver, rtol, truth, None)
                rows.append(row)
                _log(f"  {name:20s} {solver:6s} rtol={rtol:<7g} "
                     f"err_d={row.stroke_error_rel:.2e} err_E={row.energy_error_rel:.2e} nfev={row.nfev} "
                     f"{row.events}", quiet)
    time_adaptive(rows, budget_s, MATCH_REPEATS, quiet)
    return rows, truths


def time_adaptive(rows, budget_s, repeats=MATCH_REPEATS, quiet=False):
    """Time every adaptive row (``kind == "adaptive"``: LSODA/Radau and the compiled methods) in ``repeats``
    passes over all of them. Within a pass the rows of one scene are timed together, interleaved
    (``_best_times_interleaved``: LSODA's runs and the compiled methods' alternate), so that a matched cell
    compares costs measured in the same seconds; each pass sees the machine's load at its own time.
    row.wall_repeats = the cost of each pass, row.wall_s_per_sim_s = their median, row.repeats = the timed
    runs over all passes. The errors are deterministic and not re-run."""
    from sim_core import runs
    from sim_core.scene import load_scene

    by_scene = {}
    for r in rows:
        if r.kind == "adaptive":
            by_scene.setdefault(r.scene, []).append(r)
            r.wall_repeats = []
            r.repeats = 0
    timed = {}  # per scene: its duration and a timed run for each of its rows (the scene loaded once)
    for name, rs in by_scene.items():
        sc = load_scene(name)
        T = sc.duration_s
        end = np.array([0.0, T])
        timed[name] = (T, [
            (lambda s=sc, e=end, m=r.solver.split(":", 1)[1], rt=r.rtol: runs.reference(s, e, method=m, rtol=rt))
            if r.solver.startswith("solve_ivp:") else
            (lambda s=sc, T=T, m=r.solver, rt=r.rtol: runs.simulate(s, m, T, rtol=rt)) for r in rs])
    for k in range(repeats):
        t0 = time.perf_counter()
        for name, rs in by_scene.items():
            T, fns = timed[name]
            best, n = _best_times_interleaved(fns, budget_s)
            for r, b, nr in zip(rs, best, n):
                r.wall_repeats.append(b / T)
                r.repeats += nr
        _log(f"[bench] adaptive timing pass {k + 1}/{repeats} (each scene's rows interleaved) in "
             f"{time.perf_counter() - t0:.1f} s", quiet)
    for rs in by_scene.values():
        for r in rs:
            r.wall_s_per_sim_s = float(np.median(r.wall_repeats))


def reduced_rows(labels, budget_s, quiet=False, truths=None):
    """Each reduction next to its full scene, same solver and step, errors vs the full reference;
    the speed-up from alternating timings of the two."""
    from sim_core import runs
    from sim_core.scene import load_scene

    rows = []
    refs = {}  # key -> the row of that full scene: measured once, then only re-timed in each pair
    truths = {} if truths is None else truths
    solver, je = REDUCED_SOLVER
    for full_name, label, spec in REDUCTIONS:
        if label not in labels:
            continue
        full = load_scene(full_name)
        if isinstance(spec, str):
            # the shipped quasi_static scene: the bare actuator without gravity; its full twin
            red = load_scene(spec)
            full = load_scene(full_name, overrides={"load.gravity_on": red.params.load.gravity_on})
            key = f"{full_name}[gravity_on={red.params.load.gravity_on}]"
        else:
            red = load_scene(full_name, overrides=spec)
            key = full_name
        if key not in truths:
            truths[key] = _truth(full)
        truth = truths[key]
        if key not in refs:
            refs[key] = _fixed_row(full, solver, je, REDUCED_DT, truth, budget_s, kind="reduced", variant="full")
            refs[key].scene = key
            rows.append(refs[key])
        ref_row = refs[key]
        rsolver, rje = ("ros2", 1) if red.algebraic else (solver, je)
        row = _fixed_row(red, rsolver, rje, REDUCED_DT, truth, budget_s, kind="reduced", variant=label)
        if red.algebraic:
            row.solver = "newton"
            row.jac_every = None
        # the speed-up is a ratio: time the pair alternately so that both see the same load
        n_steps = int(round(full.duration_s / REDUCED_DT))
        t_full, t_red = _best_time_pair(
            lambda: runs.simulate(full, solver, REDUCED_DT, record_every=n_steps + 1, jac_every=je),
            lambda: runs.simulate(red, rsolver, REDUCED_DT, record_every=n_steps + 1, jac_every=rje), budget_s)
        row.wall_s_per_sim_s = min(row.wall_s_per_sim_s, t_red / red.duration_s)
        ref_row.wall_s_per_sim_s = min(ref_row.wall_s_per_sim_s, t_full / full.duration_s)
        row.speedup_vs_full = t_full / full.duration_s / (t_red / red.duration_s)
        row.scene = key  # the quasi_static twin (gravity off) is its own full scene, not 'bare'
        rows.append(row)
        _log(f"  reduced {full_name:20s} {label:36s} {row.wall_s_per_sim_s * 1e3:8.3f} ms/s "
             f"(x{row.speedup_vs_full:.2f} vs full) err_d={row.stroke_error_rel:.2e} "
             f"err_E={row.energy_error_rel:.2e}", quiet)
    return rows


LINEAR_SCENE = "mass_dashpot"
LINEAR_AT = (2000.0, 2000.0)  # the operating point (top, bottom supply) [V]
LINEAR_AMPLITUDES = (0.01, 0.05, 0.2)  # small-signal drive: the top supply +-a of its bias, square at LINEAR_FREQ_HZ
LINEAR_FREQ_HZ = 1.0
LINEAR_CYCLES = 4
LINEAR_REF_RTOL = 1e-10  # the full model's response: rodas4 at this tolerance, restarted at every edge


def _held(top_v, bottom_v):
    from sim_core.waveforms import Waveform

    return Waveform("constant", float(top_v), 1.0, amplitude_bottom_v=float(bottom_v))


def _small_signal_levels(a, n_half):
    top, bottom = LINEAR_AT
    return [(top * (1.0 + (a if k % 2 == 0 else -a)), bottom) for k in range(n_half)]


def _chain(scene, solver, levels, half_s, x0, **kw):
    """Stroke and p_load_w on the 1 ms grid of runs.simulate chained over held-input segments of half_s."""
    from sim_core import runs

    t_all, d_all, p_all = [0.0], [float(x0[scene.index("d_m")])], [0.0]
    x = x0
    for k, (top, bottom) in enumerate(levels):
        r = runs.simulate(scene, solver, SAMPLE_S, duration_s=half_s, drive=_held(top, bottom), x0=x,
                          t0_s=k * half_s, **kw)
        t_all += list(r.t_s[1:])
        d_all += list(r["stroke_m"][1:])
        p_all += list(r["p_load_w"][1:])
        x = r.x_final
    return np.array(t_all), np.array(d_all), np.array(p_all)


def _small_signal_stepper(scene, jac_every, levels, n_per_half):
    """The real-time path over a small-signal drive: one ``Simulator.step`` call per held level."""
    from sim_core.simulator import Simulator

    sim = Simulator(scene, REDUCED_SOLVER[0], jac_every=jac_every)

    def go():
        sim.reset()
        for top, bottom in levels:
            sim.step((top, bottom), REDUCED_DT, n_steps=n_per_half)
    return go


def linear_rows(budget_s, quiet=False, amplitudes=LINEAR_AMPLITUDES):
    """Issue 19: the linearised scene (sim_core.linear, exact ZOH steps) against the full model on small-signal
    drives about its operating point: the top supply switched between (1 +- a) x its bias every half period
    (from the equilibrium), the full model's response from rodas4 at LINEAR_REF_RTOL. Error: stroke RMS over the
    last period / the reference's peak-to-peak there, W_out over the last period; cost: the real-time path
    (``Simulator.step`` of one half period at 1 ms per call) of the linear scene against the full scene with
    the reduced rows' solver (ros2/j10), timed alternately."""
    from sim_core import linear
    from sim_core.scene import load_scene

    full = load_scene(LINEAR_SCENE)
    lin_scene = linear.linear_scene(full, *LINEAR_AT)
    x_e = lin_scene.x0
    full_at = dataclasses.replace(full, x0=x_e.copy())  # the full scene starting at the operating point
    half = 0.5 / LINEAR_FREQ_HZ
    n_half = 2 * LINEAR_CYCLES
    T = n_half * half
    solver, je = REDUCED_SOLVER
    n_per_half = int(round(half / REDUCED_DT))
    rows = []
    for a in amplitudes:
        levels = _small_signal_levels(a, n_half)
        t, d_ref, p_ref = _chain(full, "rodas4", levels, half, x_e, rtol=LINEAR_REF_RTOL)
        k = np.rint(t / SAMPLE_S).astype(np.int64)
        last = t >= T - 1.0 / LINEAR_FREQ_HZ - 1e-9
        truth = _Truth(t[last], k[last], d_ref[last], p_ref[last], "w_out", (), 0.0, None)
        variant = f"linear@{LINEAR_AT[0]:g},{LINEAR_AT[1]:g} top +-{a:.0%}"
        run_f = _chain(full_at, solver, levels, half, x_e, jac_every=je)
        run_l = _chain(lin_scene, solver, levels, half, x_e)  # (a linear scene ignores the solver: exact ZOH)
        err_f, err_l = _errors(truth, *run_f), _errors(truth, *run_l)
        go_full, go_lin = _small_signal_stepper(full_at, je, levels, n_per_half), \
            _small_signal_stepper(lin_scene, 1, levels, n_per_half)
        go_full()
        go_lin()
        t_full, t_lin = _best_time_pair(go_full, go_lin, budget_s)
        i_d = full.index("d_m")
        peak = float(np.max(np.abs(d_ref - x_e[i_d])))
        e_peak = float(np.max(np.abs(run_l[1] - d_ref))) / peak
        label = f"{full.name}[small-signal +-{a:.0%}]"
        rows.append(Row("reduced_linear", label, f"{solver}", t_full / T, err_f[0], err_f[1], "w_out", True, "",
                        "full", je, REDUCED_DT, None, full.n_states, 0, None, 1.0))
        row = Row("reduced_linear", label, "zoh", t_lin / T, err_l[0], err_l[1], "w_out", True, "", variant, None,
                  REDUCED_DT, None, lin_scene.n_states, 0, None, t_full / t_lin)
        row.peak_error_rel = e_peak
        rows.append(row)
        _log(f"  reduced/linear {variant:34s} x{t_full / t_lin:.1f} vs full {solver}/j{je} err_d={err_l[0]:.2e} "
             f"(peak {e_peak:.2e}) err_E={err_l[1]:.2e}; full {solver}/j{je} err_d={err_f[0]:.2e}", quiet)
    return rows


REDUCED_ADAPTIVE = ("rodas3", 1e-6)  # (method, rtol) of the reduced-vs-full comparison at one tolerance
LOOSE_RTOL = 1e-3  # the matched-error comparison of the reductions: both at this tolerance


def reduced_adaptive_rows(labels, budget_s, quiet=False, truths=None, solver=REDUCED_ADAPTIVE[0],
                          rtol=REDUCED_ADAPTIVE[1]):
    """Issue 11 item 3: each (dynamic) reduced scene against its full scene with the same
    adaptive method at the same tolerance: the error on the full scene's reference, and the
    speed-up from alternating timings (where a reduction removes a time scale, the adaptive
    step can grow). Algebraic reductions are skipped (no ODE: the fixed-step rows have them)."""
    from sim_core import runs
    from sim_core.scene import load_scene

    rows = []
    truths = {} if truths is None else truths
    fulls = {}
    for full_name, label, spec in REDUCTIONS:
        if label not in labels or isinstance(spec, str):
            continue
        full = load_scene(full_name)
        red = load_scene(full_name, overrides=spec)
        if full_name not in truths:
            truths[full_name] = _truth(full)
        truth = truths[full_name]
        if full_name not in fulls:
            fulls[full_name] = _own_adaptive_row(full, solver, rtol, truth, budget_s)
            fulls[full_name].kind = "reduced_adaptive"
            fulls[full_name].variant = "full"
            rows.append(fulls[full_name])
        row = _own_adaptive_row(red, solver, rtol, truth, budget_s)
        row.kind = "reduced_adaptive"
        row.variant = label
        T = full.duration_s
        t_full, t_red = _best_time_pair(lambda: runs.simulate(full, solver, T, rtol=rtol),
                                        lambda: runs.simulate(red, solver, T, rtol=rtol), budget_s)
        row.speedup_vs_full = t_full / t_red
        # at matched error: a reduction's error is its model error (>= 1e-4 here), which the full scene
        # beats at the loosest tolerance; so compare both at that tolerance (full: error and cost there)
        loose = LOOSE_RTOL
        run_l = runs.simulate(full, solver, SAMPLE_S, rtol=loose)
        e_full_loose = _errors(truth, *_run_series(run_l, truth.observable))[0]
        tf_l, tr_l = _best_time_pair(lambda: runs.simulate(full, solver, T, rtol=loose),
                                     lambda: runs.simulate(red, solver, T, rtol=loose), budget_s)
        row.matched = {"loose_rtol": loose, "full_stroke_error_rel_at_loose": e_full_loose,
                       "speedup_vs_full_at_loose": tf_l / tr_l, "reduced_wall_s_per_sim_s_at_loose": tr_l / T,
                       "full_at_loose_as_accurate": bool(e_full_loose <= row.stroke_error_rel)}
        rows.append(row)
        _log(f"  reduced/adaptive {full_name:20s} {label:36s} {solver} rtol={rtol:g} x{row.speedup_vs_full:.2f} "
             f"err_d={row.stroke_error_rel:.2e} err_E={row.energy_error_rel:.2e} nfev {row.nfev} "
             f"(full {fulls[full_name].nfev})", quiet)
    return rows


# ------------------------------------------------------------------------------------ sweep
def sweep_scenarios(n=SWEEP_N):
    """The Figs 12-15 map: (f, c) log grid, square and half-wave sine, as (freqs, cs, rows)."""
    from sim_core.waveforms import sine_pair, square_pair

    freqs = np.logspace(-1, 1, n)
    cs = np.logspace(-1, 2, n)
    rows = []
    for f in freqs:
        for wave in (square_pair(3000.0, f), sine_pair(3000.0, f, "half_wave")):
            for c in cs:
                rows.append((f, c, wave))
    return freqs, cs, rows


def sweep_plan(f):
    """(n_cycles, steps_per_cycle) of the map at frequency f: a step of at most SWEEP_DT_MAX_S
    (and at least 200 per cycle), and SWEEP_SETTLE_S of settling before the reported last
    cycle (at least SWEEP_MIN_CYCLES cycles). Checked against 4x the steps and 3x the cycles
    (``sweep_accuracy``)."""
    n_cycles = max(SWEEP_MIN_CYCLES, int(math.ceil(SWEEP_SETTLE_S * f)) + 1)
    steps = max(200, int(math.ceil(1.0 / (f * SWEEP_DT_MAX_S))))
    return n_cycles, steps


def sweep(n=SWEEP_N, threads=SWEEP_THREADS, jac_every=JAC_REUSE, solver="ros2", rtol=None) -> dict:
    """Time the (f, c) x waveform map through runs.run_batch: one batch call per frequency
    (2 n scenarios: every c, both waveforms), with ``sweep_plan(f)``. Returns the wall time
    and a few numbers of the map (so that the work is checked, not optimised away)."""
    import numba

    from sim_core import kernels, model, runs
    from sim_core.scene import load_scene

    scene = load_scene("mass_dashpot")
    freqs, cs, rows = sweep_scenarios(n)
    old = numba.get_num_threads()
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    R = np.full((len(rows), len(kernels.BATCH_NAMES)), np.nan)
    total_steps = 0
    try:
        P2 = np.tile(scene.P, (2, 1))
        runs.run_batch(scene, P2, [rows[0][2], rows[n][2]], solver, 1, 20, jac_every=jac_every, rtol=rtol)  # compile
        t0 = time.perf_counter()
        for jf, f in enumerate(freqs):
            idx = np.arange(jf * 2 * n, (jf + 1) * 2 * n)
            P = np.tile(scene.P, (len(idx), 1))
            P[:, model.P_C] = [rows[j][1] for j in idx]
            n_cycles, spc = sweep_plan(f)
            R[idx] = runs.run_batch(scene, P, [rows[j][2] for j in idx], solver, n_cycles, spc, jac_every=jac_every,
                                    rtol=rtol)
            total_steps += len(idx) * n_cycles * spc
        wall = time.perf_counter() - t0
        used = numba.get_num_threads()
    finally:
        numba.set_num_threads(old)
    iw = kernels.BATCH_NAMES.index("w_out_j")
    power = R[:, iw] * np.array([f for f, _, _ in rows])
    return {"sweep_wall_s": wall, "threads": used, "n_scenarios": len(rows), "grid": [n, n, 2],
            "plan": {"dt_max_s": SWEEP_DT_MAX_S, "settle_s": SWEEP_SETTLE_S, "min_cycles": SWEEP_MIN_CYCLES},
            "total_steps": total_steps, "solver": solver, "rtol": rtol, "jac_every": jac_every,
            "wall_s_per_step_per_thread": wall * used / total_steps,
            "all_stable": bool(np.all(R[:, kernels.BATCH_NAMES.index("stable")] == 1.0)),
            "max_power_mw": float(np.nanmax(power) * 1e3), "_R": R, "_rows": rows}


def sweep_accuracy(sw: dict, picks=((0, 0), (0, -1), (-1, 0), (-1, -1), (15, 15))) -> float:
    """Max relative W_out error of the sweep's plan against 4x the steps and 3x the cycles,
    on the corners and the centre of the grid (square wave)."""
    from sim_core import kernels, model, runs
    from sim_core.scene import load_scene

    scene = load_scene("mass_dashpot")
    n = sw["grid"][0]
    rows = sw["_rows"]
    iw = kernels.BATCH_NAMES.index("w_out_j")
    worst = 0.0
    for jf, jc in picks:
        jf %= n
        jc %= n
        j = jf * 2 * n + jc
        f, c, wave = rows[j]
        P = scene.P[None, :].copy()
        P[0, model.P_C] = c
        n_cycles, spc = sweep_plan(f)
        fine = runs.run_batch(scene, P, [wave], "ros2", 3 * n_cycles, 4 * spc)[0, iw]
        worst = max(worst, abs(sw["_R"][j, iw] - fine) / abs(fine))
    return float(worst)


# ------------------------------------------------------------------------------------ stability regions
REGION_DTS = tuple(float(f"{10 ** (-5 + k / 6):.3g}") for k in range(0, 25))  # 1e-5 .. 1e-1, 6 per decade
REGION_SCENARIOS = (  # (label, scene, overrides, drive or None = the scene's, horizon [s])
    ("mass_dashpot c=0.1 M=0.5g", "mass_dashpot", {"load.damping_n_s_per_m": 0.1, "load.mass_kg": 0.5e-3}),
    ("mass_dashpot c=0.1 M=200g", "mass_dashpot", {"load.damping_n_s_per_m": 0.1, "load.mass_kg": 0.2}),
    ("mass_dashpot c=100 M=0.5g", "mass_dashpot", {"load.damping_n_s_per_m": 100.0, "load.mass_kg": 0.5e-3}),
    ("mass_dashpot c=100 M=200g", "mass_dashpot", {"load.damping_n_s_per_m": 100.0, "load.mass_kg": 0.2}),
    ("mass_dashpot (c=10, M=10g)", "mass_dashpot", {}),
    ("mass_dashpot c=100 M=10g", "mass_dashpot", {"load.damping_n_s_per_m": 100.0}),
    ("bare", "bare", {}),
    ("payload", "payload", {}),
    ("leg_squat", "leg_squat", {}),
    ("leg_energy_recovery", "leg_energy_recovery", {}),
)
REGION_HORIZON_S = 2.0


def stability_regions(solvers=_solvers.names("fixed"), dts=REGION_DTS, quiet=False) -> list[dict]:
    """Largest step (on a 6-per-decade grid from 10 us to 100 ms) up to which every step is
    free of fatal events over the first REGION_HORIZON_S of the scene's drive (3 kV), per
    solver and scenario. Also the first failing step and the event it raised."""
    from sim_core import runs
    from sim_core.scene import load_scene

    out = []
    for label, name, ov in REGION_SCENARIOS:
        scene = load_scene(name, overrides=ov)
        horizon = min(REGION_HORIZON_S, scene.duration_s)
        for solver in solvers:
            last_ok, first_bad, event = None, None, ""
            for dt in dts:
                n = max(1, int(round(horizon / dt)))
                run = runs.simulate(scene, solver, dt, duration_s=n * dt, record_every=n + 1)
                if run.stable:
                    last_ok = dt
                else:
                    first_bad = dt
                    event = next((e for e, _ in run.events if e in ("non_finite", "unstable")), "")
                    break
            out.append({"scenario": label, "solver": solver, "max_stable_dt_s": last_ok,
                        "first_unstable_dt_s": first_bad, "event": event})
            _log(f"  region {label:28s} {solver:5s} stable up to {last_ok} (fails at {first_bad} {event})", quiet)
    return out


# ------------------------------------------------------------------------------------ summary
def _lsoda_cost_at(rows, scene, err, solver="solve_ivp:LSODA", rep=None):
    """Cost of ``solver`` (default LSODA) at stroke error ``err`` by log-log interpolation over
    its tolerance sweep (rep: the costs of that timing pass, ``Row.wall_repeats``). Returns (cost,
    status): status 'matched', 'below_range' (err smaller than its tightest: cost of the tightest =
    a lower bound) or 'above_range'."""
    def cost(r):
        return r.wall_s_per_sim_s if rep is None or not r.wall_repeats else r.wall_repeats[rep]

    return _curve_at(rows, scene, err, solver, cost)


def _nfev_at(rows, scene, err, solver="solve_ivp:LSODA"):
    """``solver``'s rhs calls per run at stroke error ``err``, interpolated as ``_lsoda_cost_at`` interpolates
    its cost (deterministic: no timing). LSODA's count includes the calls of its difference Jacobians."""
    return _curve_at(rows, scene, err, solver, lambda r: float(r.nfev) if r.nfev else float("nan"))


def _curve_at(rows, scene, err, solver, value):
    """value(row) at stroke error ``err`` by log-log interpolation over ``solver``'s tolerance sweep on
    ``scene`` (``_lsoda_cost_at``'s rule and statuses)."""
    pts = sorted((r.stroke_error_rel, value(r)) for r in rows
                 if r.kind == "adaptive" and r.scene == scene and r.solver == solver and r.stable
                 and np.isfinite(r.stroke_error_rel) and r.stroke_error_rel > 0)
    if not pts or not np.isfinite(err) or err <= 0:
        return float("nan"), "no_data"
    e = np.log([p[0] for p in pts])
    c = np.log([p[1] for p in pts])
    le = math.log(err)
    if le < e[0]:
        return float(math.exp(c[0])), "below_range"
    if le > e[-1]:
        return float(math.exp(c[-1])), "above_range"
    # the sweep's error is not strictly monotone in rtol: use the cheapest point at least as
    # accurate as the target, interpolated between its neighbours on the sorted curve
    return float(math.exp(np.interp(le, e, c))), "matched"


def adaptive_speedups(rows, rhs_cost=None) -> dict:
    """Per compiled adaptive method, per dynamic scene, per stroke error in MATCH_ERRORS: LSODA's
    cost over the method's cost, both interpolated on their work-precision curves ('matched'
    only when the error lies inside both sweeps), in each timing pass (``time_adaptive``): a cell's
    speed-up is the median over the passes, with its spread (min, max) and every pass's value. A
    method's figure is its worst matched cell (the claim 'at every scene and error').

    A cell whose error the method cannot be made as inaccurate as (its loosest tolerance is more accurate:
    status 'above_range') is unmatched; its ``bound`` is LSODA's cost there over the method's cost at its
    loosest tolerance, a lower bound on the speed-up (a looser run would be cheaper), and the method's
    ``worst_with_bounds`` the worst over matched cells and bounds together.

    A matched cell's speed-up splits into ``nfev_ratio`` (LSODA's rhs calls over the method's, at that error;
    deterministic) times ``per_call_cost_ratio`` (LSODA's cost per rhs call over the method's). With
    rhs_cost = {scene: {"rhs_call_s", "duration_s"}} (``rhs_call_cost``) also ``rhs_only_bound``: LSODA's cost over
    the method's rhs calls priced at the compiled rhs alone, the speed-up the method would reach if its Jacobian,
    stage algebra, error control and call overhead cost nothing."""
    scenes = sorted({r.scene for r in rows if r.kind == "adaptive" and r.solver in ADAPTIVE})
    n_rep = min((len(r.wall_repeats) for r in rows if r.kind == "adaptive" and r.wall_repeats), default=0)
    reps = list(range(n_rep)) if n_rep else [None]
    out = {}
    for solver in ADAPTIVE:
        table = {}
        worst = float("inf")
        worst_cell = None
        worst_b = float("inf")
        for scene in scenes:
            table[scene] = {}
            for err in MATCH_ERRORS:
                sps = []
                bounds = []
                lsoda_costs = []  # LSODA's interpolated cost in each pass (the cell's rhs_only_bound reads them)
                st_l = st_m = "no_data"
                for rep in reps:
                    c_l, st_l = _lsoda_cost_at(rows, scene, err, rep=rep)
                    c_m, st_m = _lsoda_cost_at(rows, scene, err, solver, rep=rep)
                    lsoda_costs.append(c_l)
                    if st_l == "matched" and st_m == "matched":
                        sps.append(c_l / c_m)
                    elif st_l == "matched" and st_m == "above_range":
                        bounds.append(c_l / c_m)
                ok = len(sps) == len(reps)
                sp = float(np.median(sps)) if ok else float("nan")
                bound = float(np.median(bounds)) if len(bounds) == len(reps) else float("nan")
                cell = {"speedup": sp, "lsoda": st_l, "method": st_m, "speedup_repeats": sps if ok else [],
                        "spread": [min(sps), max(sps)] if ok else None,
                        "bound": bound if math.isfinite(bound) else None}
                if ok:
                    cell.update(_cost_split(rows, scene, err, solver, sp, float(np.median(lsoda_costs)),
                                            (rhs_cost or {}).get(scene)))
                table[scene][f"{err:g}"] = cell
                if ok and sp < worst:
                    worst = sp
                    worst_cell = {"scene": scene, "stroke_error": err, "speedup_repeats": sps,
                                  **{k: cell[k] for k in ("nfev_ratio", "per_call_cost_ratio", "rhs_only_bound")}}
                for v in (sp, bound):
                    if math.isfinite(v):
                        worst_b = min(worst_b, v)
        out[solver] = {"worst_matched_speedup": worst if math.isfinite(worst) else float("nan"),
                       "worst_with_bounds": worst_b if math.isfinite(worst_b) else float("nan"),
                       "worst_cell": worst_cell, "repeats": len(reps), "by_scene": table}
    return out


def _cost_split(rows, scene, err, solver, speedup, lsoda_cost, rhs) -> dict:
    """``adaptive_speedups``' decomposition of a matched cell (nfev_ratio, per_call_cost_ratio, rhs_only_bound);
    lsoda_cost: the median over the timing passes of LSODA's interpolated cost there [s/s]."""
    n_l, st_l = _nfev_at(rows, scene, err)
    n_m, st_m = _nfev_at(rows, scene, err, solver)
    ratio = n_l / n_m if st_l == st_m == "matched" and n_m > 0 else float("nan")
    out = {"lsoda_nfev": n_l, "method_nfev": n_m, "nfev_ratio": ratio,
           "per_call_cost_ratio": speedup / ratio if math.isfinite(ratio) else float("nan"),
           "rhs_only_bound": float("nan")}
    if rhs and math.isfinite(ratio):
        out["rhs_only_bound"] = lsoda_cost / (n_m * rhs["rhs_call_s"] / rhs["duration_s"])
    return out


def rhs_call_cost(scene, n: int = 20000, repeats: int = 5) -> dict:
    """The compiled vector field's own cost per call on ``scene`` [s] (best of ``repeats`` loops of n calls at the
    scene's initial state and a held 3 kV / 0 V input), and the scene's duration: ``adaptive_speedups``' rhs_cost."""
    loop = _rhs_loop()
    x = np.array(scene.x0, dtype=float)
    u = np.array([3000.0, 0.0])
    dx = np.empty_like(x)
    loop(x.copy(), u, scene.P, scene.F, dx, 10)
    wall, _ = _best_time(lambda: loop(x.copy(), u, scene.P, scene.F, dx, n), 1.0, repeats)
    return {"rhs_call_s": wall / n, "duration_s": scene.duration_s}


@functools.lru_cache(maxsize=None)
def _rhs_loop():
    """``rhs_call_cost``'s compiled loop of rhs calls (built on first use: the bench's only own kernel)."""
    import numba

    from sim_core import model

    @numba.njit
    def loop(x, u, P, F, dx, n):
        acc = 0.0
        for _ in range(n):
            model.rhs(x, u, P, F, dx)
            acc += dx[0]
            x[0] += 1e-30 * dx[0]  # a data dependence between calls: none is hoisted or dropped
        return acc

    return loop


def _matched_reduction(rows, r) -> dict:
    """A reduced scene against its full scene at matched stroke error. A reduction's error is model
    error (>= 1e-4 of the stroke here), so its cheapest run is at a loose tolerance (LOOSE_RTOL).
    Where the full scene at that tolerance is at least as accurate (``full_at_loose_as_accurate``)
    both run there and the speed-up is the alternating timing of the pair; otherwise the full
    scene's cost at the reduction's error on its own tolerance sweep over the reduction's cost at
    LOOSE_RTOL."""
    m = getattr(r, "matched", None) or {}
    if not m:
        return {"speedup_vs_full_matched_error": float("nan")}
    if m["full_at_loose_as_accurate"]:
        return {"speedup_vs_full_matched_error": m["speedup_vs_full_at_loose"], **m}
    # the reduction is more accurate than the full scene at LOOSE_RTOL: the full scene's cost at the
    # reduction's error on its own work-precision curve over the reduction's cost at LOOSE_RTOL
    cost, status = _lsoda_cost_at(rows, r.scene, r.stroke_error_rel, solver=r.solver)
    sp = cost / m["reduced_wall_s_per_sim_s_at_loose"] if status == "matched" else float("nan")
    return {"speedup_vs_full_matched_error": sp, "full_curve_status": status, **m}


def summarize(rows, sw, extra) -> dict:
    scene = "leg_energy_recovery"
    at_1ms = [r for r in rows if r.kind == "fixed" and r.scene == scene and r.dt_s == 1e-3]
    speedups = {}
    for r in at_1ms:
        key = r.solver + ("" if r.jac_every == 1 else f"/j{r.jac_every}")
        cost, status = _lsoda_cost_at(rows, scene, r.stroke_error_rel)
        speedups[key] = {"speedup": cost / r.wall_s_per_sim_s if r.stable else float("nan"),
                         "lsoda_wall_s_per_sim_s": cost, "match": status,
                         "wall_s_per_sim_s": r.wall_s_per_sim_s, "real_time_factor": r.real_time_factor,
                         "stroke_error_rel": r.stroke_error_rel, "energy_error_rel": r.energy_error_rel,
                         "stable": r.stable}
    any_dt = []
    for r in rows:
        if r.kind == "fixed" and r.scene == scene and r.stable and np.isfinite(r.stroke_error_rel):
            cost, status = _lsoda_cost_at(rows, scene, r.stroke_error_rel)
            if status == "matched":
                any_dt.append({"solver": r.solver + ("" if r.jac_every == 1 else f"/j{r.jac_every}"), "dt_s": r.dt_s,
                               "stroke_error_rel": r.stroke_error_rel, "speedup": cost / r.wall_s_per_sim_s})
    ok = {k: v for k, v in speedups.items() if v["stable"] and v["stroke_error_rel"] <= TARGET_STROKE_ERR}
    chosen = max(ok, key=lambda k: ok[k]["real_time_factor"]) if ok else None
    best = max(ok, key=lambda k: ok[k]["speedup"]) if ok else None
    ad = adaptive_speedups(rows, extra.get("rhs_call_cost"))
    best_ad = max((k for k in ad if math.isfinite(ad[k]["worst_matched_speedup"])),
                  key=lambda k: ad[k]["worst_matched_speedup"], default=None)
    summary = {
        "speedup_vs_solve_ivp": ad[best_ad]["worst_matched_speedup"] if best_ad else float("nan"),
        "speedup_vs_solve_ivp_solver": best_ad,
        "speedup_vs_solve_ivp_rule": (f"best compiled adaptive method's worst speed-up over LSODA at matched stroke "
                                      f"error, over every dynamic scene and errors {MATCH_ERRORS}; each cell the "
                                      f"median of {MATCH_REPEATS} timing passes"),
        "speedup_vs_solve_ivp_worst_cell": ad[best_ad]["worst_cell"] if best_ad else None,
        # the same method's worst over its matched cells and its lower bounds on the cells its loosest tolerance
        # is too accurate for (adaptive_speedups: 'bound')
        "speedup_vs_solve_ivp_with_bounds": ad[best_ad]["worst_with_bounds"] if best_ad else float("nan"),
        "speedup_adaptive": ad,
        "speedup_vs_solve_ivp_fixed": speedups[chosen]["speedup"] if chosen else float("nan"),
        "speedup_solver": chosen,
        "speedup_best": {"solver": best, "speedup": speedups[best]["speedup"]} if best else None,
        "speedup_by_solver_1ms": speedups,
        "speedup_best_any_dt": max(any_dt, key=lambda v: v["speedup"]) if any_dt else None,
        "sweep_wall_s": sw["sweep_wall_s"] if sw else float("nan"),
        "sweep": {k: v for k, v in (sw or {}).items() if not k.startswith("_")},
        "realtime_solver": chosen,
        "realtime": speedups.get(chosen),
        "reference": {"method": REF_METHOD, "rtol": REF_RTOL, "sample_s": SAMPLE_S},
        "one_core": True,
        "timing": "best of repeats after a compiling run, one numba thread; shared 2-core machine, noisy",
    }
    summary.update(extra)
    reduced = {}
    for r in rows:
        if r.kind == "reduced" and r.variant != "full":
            full = next((f for f in rows if f.kind == "reduced" and f.variant == "full" and f.scene == r.scene), None)
            reduced[f"{r.scene}:{r.variant}"] = {
                "speedup_vs_full": r.speedup_vs_full,
                "stroke_error_rel_vs_full": r.stroke_error_rel, "energy_error_rel_vs_full": r.energy_error_rel,
                "energy_observable": r.energy_observable, "n_states": r.n_states,
                "full_n_states": full.n_states if full else None, "solver": r.solver}
    summary["reduced"] = reduced
    summary["reduced_adaptive"] = {
        f"{r.scene}:{r.variant}": {"solver": r.solver, "rtol": r.rtol, "speedup_vs_full": r.speedup_vs_full,
                                   "stroke_error_rel_vs_full": r.stroke_error_rel,
                                   "energy_error_rel_vs_full": r.energy_error_rel,
                                   "energy_observable": r.energy_observable, "nfev": r.nfev,
                                   **_matched_reduction(rows, r)}
        for r in rows if r.kind == "reduced_adaptive" and r.variant != "full"}
    summary["reduced_linear"] = {
        f"{r.scene}:{r.variant}": {"speedup_vs_full": r.speedup_vs_full, "stroke_error_rel_vs_full": r.stroke_error_rel,
                                   "stroke_peak_error_rel_vs_full": r.peak_error_rel,
                                   "energy_error_rel_vs_full": r.energy_error_rel, "energy_observable": "w_out",
                                   "full_solver": f"{REDUCED_SOLVER[0]}/j{REDUCED_SOLVER[1]}", "dt_s": r.dt_s}
        for r in rows if r.kind == "reduced_linear" and r.variant != "full"}
    summary["reductions_table"] = reduction_table(rows)
    lin_ok = [v["speedup_vs_full"] for v in summary["reduced_linear"].values()
              if v["stroke_error_rel_vs_full"] <= TARGET_REDUCED_ERR]
    best_red = max((v for k, v in reduced.items() if "adds physics" not in k and v["speedup_vs_full"]),
                   key=lambda v: v["speedup_vs_full"], default=None)
    rt = speedups.get(chosen) or {}
    summary["targets"] = {
        "realtime_1ms": {"target": f"stroke error <= {TARGET_STROKE_ERR} at real-time factor >= {TARGET_RTF:g}",
                         "solver": chosen, "real_time_factor": rt.get("real_time_factor"),
                         "stroke_error_rel": rt.get("stroke_error_rel"),
                         "met": bool(rt and rt["real_time_factor"] >= TARGET_RTF)},
        "speedup_vs_lsoda": {"target": TARGET_SPEEDUP, "measured": summary["speedup_vs_solve_ivp"],
                             "best": summary["speedup_best"],
                             "met": bool(summary["speedup_vs_solve_ivp"] >= TARGET_SPEEDUP)},
        "sweep": {"target_s": TARGET_SWEEP_S, "measured_s": summary["sweep_wall_s"],
                  "met": bool(summary["sweep_wall_s"] < TARGET_SWEEP_S)},
        "sweep_adaptive": {"target_s": TARGET_SWEEP_ADAPTIVE_S,
                           "measured_s": (extra.get("sweep_adaptive") or {}).get("sweep_wall_s"),
                           "w_out_error_rel_vs_finer": (extra.get("sweep_adaptive") or {}).get(
                               "w_out_error_rel_vs_finer"),
                           "fixed_w_out_error_rel_vs_finer": (sw or {}).get("w_out_error_rel_vs_finer"),
                           "met": bool(extra.get("sweep_adaptive") and sw and extra["sweep_adaptive"]["sweep_wall_s"]
                                       <= TARGET_SWEEP_ADAPTIVE_S and extra["sweep_adaptive"][
                                           "w_out_error_rel_vs_finer"] <= sw["w_out_error_rel_vs_finer"])},
        "reduced_cheaper": {"best_speedup_vs_full": best_red["speedup_vs_full"] if best_red else None,
                            "met": bool(best_red and best_red["speedup_vs_full"] > 1.2)},
        "reduced_linear": {"target": f"speed-up >= {TARGET_REDUCED_SPEEDUP:g} at stroke error <= "
                                     f"{TARGET_REDUCED_ERR:g} (small-signal drive)",
                           "best_speedup_at_target_error": max(lin_ok) if lin_ok else None,
                           "met": bool(lin_ok and max(lin_ok) >= TARGET_REDUCED_SPEEDUP)},
    }
    return summary


def reduction_table(rows) -> list[dict]:
    """Every reduction's speed-up and error side by side (issue 19 item 3): the fixed-step rows (ros2/j10 at
    1 ms), the adaptive ones (rodas3 at one tolerance, and at matched error), the linear model's (small-signal
    drives, the real-time path)."""
    out = []
    for r in rows:
        if r.variant in ("", "full") or r.kind not in ("reduced", "reduced_adaptive", "reduced_linear"):
            continue
        if r.kind == "reduced":
            path = f"fixed {r.solver}" + (f"/j{r.jac_every}" if r.jac_every and r.jac_every > 1 else "") + \
                f" @ {r.dt_s:g} s"
        elif r.kind == "reduced_adaptive":
            path = f"{r.solver} rtol {r.rtol:g}"
        else:
            path = f"zoh @ {r.dt_s:g} s vs {REDUCED_SOLVER[0]}/j{REDUCED_SOLVER[1]}"
        m = _matched_reduction(rows, r) if r.kind == "reduced_adaptive" else {}
        out.append({"scene": r.scene, "reduction": r.variant, "path": path, "speedup_vs_full": r.speedup_vs_full,
                    "speedup_vs_full_matched_error": m.get("speedup_vs_full_matched_error"),
                    "stroke_error_rel": r.stroke_error_rel, "energy_error_rel": r.energy_error_rel,
                    "energy_observable": r.energy_observable, "n_states": r.n_states})
    return out


def format_reduction_table(table) -> str:
    lines = ["| scene | reduction | path | speed-up vs full | at matched error | stroke error | energy error |",
             "|---|---|---|---|---|---|---|"]
    for e in table:
        me = e["speedup_vs_full_matched_error"]
        lines.append(f"| {e['scene']} | {e['reduction']} | {e['path']} | {e['speedup_vs_full']:.2f} | "
                     f"{'' if me is None else f'{me:.2f}'} | {e['stroke_error_rel']:.2g} | "
                     f"{e['energy_error_rel']:.2g} ({e['energy_observable']}) |")
    return "\n".join(lines)


def simulator_cost(dt=1e-3, solver="ros2", jac_every=JAC_REUSE, n=2000) -> float:
    """Wall seconds per simulated second of the real-time path: Simulator.advance per 1 ms
    (Python call, labelled Outputs) on leg_energy_recovery."""
    from sim_core.scene import load_scene
    from sim_core.simulator import Simulator

    sim = Simulator(load_scene("leg_energy_recovery"), solver, jac_every=jac_every)
    sim.advance((3000.0, 0.0), dt)

    def go():
        for k in range(n):
            sim.advance((3000.0, 0.0), dt)

    wall, _ = _best_time(go, 0.5, 3)
    return wall / (n * dt)


# ------------------------------------------------------------------------------------ output
def write_csv(rows, path: Path) -> None:
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow(r.to_dict())


def plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = []
    for r in rows:
        if r.kind in ("fixed", "adaptive") and r.scene not in scenes:
            scenes.append(r.scene)
    if not scenes:
        return
    ncol = min(3, len(scenes))
    nrow = int(math.ceil(len(scenes) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 4.2 * nrow), squeeze=False)
    for ax, scene in zip(axes.flat, scenes):
        curves = {}
        for r in rows:
            if r.scene != scene or r.kind not in ("fixed", "adaptive"):
                continue
            key = r.solver if r.kind == "adaptive" else r.solver + ("" if r.jac_every == 1 else f"/j{r.jac_every}")
            curves.setdefault(key, []).append(r)
        for key, rs in curves.items():
            rs = sorted(rs, key=lambda r: r.wall_s_per_sim_s)
            x = [r.wall_s_per_sim_s for r in rs if r.stable and np.isfinite(r.stroke_error_rel)
                 and r.stroke_error_rel > 0]
            y = [r.stroke_error_rel for r in rs if r.stable and np.isfinite(r.stroke_error_rel)
                 and r.stroke_error_rel > 0]
            style = "s--" if key.startswith("solve_ivp") else "o-"
            ax.loglog(x, y, style, ms=4, label=key)
            for r in rs:
                if r.stable and r.dt_s == 1e-3:
                    ax.annotate("1 ms", (r.wall_s_per_sim_s, r.stroke_error_rel), fontsize=6)
        ax.axhline(TARGET_STROKE_ERR, color="grey", lw=0.6, ls=":")
        ax.axvline(1.0 / TARGET_RTF, color="grey", lw=0.6, ls=":")
        ax.set_title(scene)
        ax.set_xlabel("cost [wall s per simulated s]")
        ax.set_ylabel("stroke error (RMS / p-p, last period)")
        ax.legend(fontsize=6)
        ax.grid(True, which="both", lw=0.3)
    for ax in list(axes.flat)[len(scenes):]:
        ax.axis("off")
    fig.suptitle("work-precision: fixed-step (dt) and solve_ivp (rtol); unstable runs omitted")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def format_table(rows) -> str:
    head = f"{'kind':8s} {'scene':20s} {'variant':34s} {'solver':16s} {'dt/rtol':>8s} {'ms/sim s':>9s} " \
           f"{'RTF':>8s} {'err_d':>9s} {'err_E':>9s} stable"
    lines = [head]
    for r in rows:
        solver = r.solver + ("" if r.jac_every in (None, 1) else f"/j{r.jac_every}")
        step = f"{r.dt_s:g}" if r.dt_s is not None else f"{r.rtol:g}"
        lines.append(f"{r.kind:8s} {r.scene:20s} {r.variant:34s} {solver:16s} {step:>8s} "
                     f"{r.wall_s_per_sim_s * 1e3:9.3f} {r.real_time_factor:8.0f} {r.stroke_error_rel:9.2e} "
                     f"{r.energy_error_rel:9.2e} {'yes' if r.stable else 'NO'}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="dcdea bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 scenes, 3 step sizes, fewer tolerances (< 1 min)")
    ap.add_argument("--json", action="store_true", help='print {"rows": [...], "summary": {...}} on stdout')
    ap.add_argument("--out", default="out/bench", help="output directory (CSV, PNG, JSON)")
    ap.add_argument("--scenes", nargs="*", default=None, help="scene names (default: all, or the quick set)")
    ap.add_argument("--no-sweep", action="store_true", help="skip the 30x30x2 batch sweep")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    ap.add_argument("--regions", action="store_true", help="also measure each solver's stable step-size region "
                    "(default in full mode)")
    ap.add_argument("--no-regions", action="store_true", help="skip the stability regions")
    args = ap.parse_args(argv)
    import numba

    t_start = time.perf_counter()
    load_start = os.getloadavg()
    quiet = args.quiet
    scenes = tuple(args.scenes) if args.scenes else (SCENES_QUICK if args.quick else SCENES_FULL)
    dts = DT_QUICK if args.quick else DT_FULL
    rtols = RTOL_QUICK if args.quick else RTOL_FULL
    budget = 0.15 if args.quick else 0.6
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    old_threads = numba.get_num_threads()
    numba.set_num_threads(1)  # per-run timing on one core (kernels.run is serial anyway)
    try:
        rows, truths = bench_rows(scenes, dts, rtols, budget, quiet,
                                  adaptive_rtols=ADAPTIVE_RTOL_QUICK if args.quick else ADAPTIVE_RTOL_FULL)
        labels = REDUCTIONS_QUICK if args.quick else tuple(lbl for _, lbl, _ in REDUCTIONS)
        rows += reduced_rows(labels, budget, quiet, truths)
        rows += reduced_adaptive_rows(labels, budget, quiet, truths)
        if LINEAR_SCENE in scenes:
            rows += linear_rows(budget, quiet)
        extra = {"mode": "quick" if args.quick else "full", "dts": list(dts), "rtols": rtols}
        extra["simulator_advance_wall_s_per_sim_s_1ms"] = simulator_cost()
        from sim_core.scene import load_scene

        extra["rhs_call_cost"] = {name: rhs_call_cost(load_scene(name)) for name in scenes if name in truths}
        if not args.quick and "leg_energy_recovery" in truths:
            leg = load_scene("leg_energy_recovery")
            radau = _truth(leg, "Radau", 1e-10)
            tr = truths["leg_energy_recovery"]
            extra["reference_check"] = {
                "scene": leg.name, "radau_rtol": 1e-10, "radau_wall_s": radau.wall_s,
                "stroke_rms_diff_rel": float(np.sqrt(np.mean((radau.stroke - tr.stroke) ** 2))
                                             / np.ptp(tr.stroke))}
    finally:
        numba.set_num_threads(old_threads)
    sw = None
    if not args.no_sweep:
        sw = sweep()
        sw["w_out_error_rel_vs_finer"] = sweep_accuracy(sw)
        _log(f"[bench] sweep {sw['n_scenarios']} scenarios on {sw['threads']} threads: {sw['sweep_wall_s']:.2f} s "
             f"(W_out within {sw['w_out_error_rel_vs_finer']:.1%} of 4x steps / 3x cycles)", quiet)
    if not args.no_sweep:
        swa = sweep(solver=SWEEP_ADAPTIVE[0], rtol=SWEEP_ADAPTIVE[1])
        swa["w_out_error_rel_vs_finer"] = sweep_accuracy(swa)
        extra["sweep_adaptive"] = {k: v for k, v in swa.items() if not k.startswith("_")}
        _log(f"[bench] adaptive sweep ({SWEEP_ADAPTIVE[0]} rtol {SWEEP_ADAPTIVE[1]:g}): {swa['sweep_wall_s']:.2f} s "
             f"(W_out within {swa['w_out_error_rel_vs_finer']:.1%} of the fixed 4x steps / 3x cycles)", quiet)
    if (args.regions or not args.quick) and not args.no_regions:
        extra["stability_regions"] = stability_regions(quiet=quiet)
    summary = summarize(rows, sw, extra)
    summary["bench_wall_s"] = time.perf_counter() - t_start
    summary["load_average_1min"] = {"start": load_start[0], "end": os.getloadavg()[0], "cores": os.cpu_count()}
    obj = _jsonable({"rows": [r.to_dict() for r in rows], "summary": summary})
    write_csv(rows, out / "bench.csv")
    (out / "bench.json").write_text(json.dumps(obj, indent=1))
    try:
        plot(rows, out / "work_precision.png")
    except Exception as exc:  # a plotting failure must not lose the measurements
        _log(f"[bench] plot failed: {exc}", quiet)
    if args.json:
        print(json.dumps(obj))
    else:
        print(format_table(rows))
        print(format_reduction_table(summary["reductions_table"]))
        print(json.dumps(_jsonable({k: summary[k] for k in ("speedup_vs_solve_ivp", "speedup_vs_solve_ivp_solver",
                                                            "speedup_vs_solve_ivp_worst_cell",
                                                            "speedup_vs_solve_ivp_fixed", "speedup_solver",
                                                            "sweep_wall_s", "reduced_adaptive",
                                                            "targets", "bench_wall_s", "load_average_1min")}),
                         indent=1))
        print(f"wrote {out / 'bench.csv'}, {out / 'work_precision.png'}, {out / 'bench.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
