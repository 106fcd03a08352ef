"""dcdea bench: its error metrics and its output contract (no wall-clock assertions)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from dcdea_programs import bench


def _truth(observable="w_out"):
    t = np.arange(6.0, 8.0 + 1e-9, 1e-3)
    k = np.rint(t / bench.SAMPLE_S).astype(np.int64)
    stroke = 1e-3 * np.sin(2 * np.pi * 0.5 * t)
    energy = 1e-3 * (1.0 + np.cos(2 * np.pi * 0.5 * t))
    return bench._Truth(t, k, stroke, energy, observable, (), 0.0, None)


def test_errors_vanish_on_the_reference_and_measure_an_offset():
    tr = _truth()
    assert bench._errors(tr, tr.t, tr.stroke, tr.energy) == (0.0, 0.0)
    delta = 2e-5
    e_d, e_w = bench._errors(tr, tr.t, tr.stroke + delta, tr.energy * 1.03)
    assert e_d == pytest.approx(delta / np.ptp(tr.stroke), rel=1e-9)
    assert e_w == pytest.approx(0.03, rel=1e-9)


def test_errors_on_a_coarser_grid_and_of_a_short_run():
    tr = _truth("strain_energy")
    coarse = slice(None, None, 10)  # a 10 ms run samples every 10th reference point
    e_d, e_e = bench._errors(tr, tr.t[coarse], tr.stroke[coarse], tr.energy[coarse])
    assert e_d == 0.0 and e_e == 0.0
    short = slice(None, len(tr.t) // 2)  # the run stopped in the middle of the last period
    assert all(np.isnan(bench._errors(tr, tr.t[short], tr.stroke[short], tr.energy[short])))


def test_lsoda_cost_interpolates_in_log_log():
    rows = [bench.Row("adaptive", "s", "solve_ivp:LSODA", c, e, 0.0, "w_out", True, rtol=r)
            for c, e, r in ((1e-3, 1e-3, 1e-3), (4e-3, 1e-7, 1e-7))]
    cost, status = bench._lsoda_cost_at(rows, "s", 1e-5)
    assert status == "matched" and cost == pytest.approx(2e-3, rel=1e-9)
    assert bench._lsoda_cost_at(rows, "s", 1e-9)[1] == "below_range"
    assert bench._lsoda_cost_at(rows, "s", 1e-1)[1] == "above_range"


def test_matched_cells_are_medians_of_the_timing_passes():
    """adaptive_speedups: each cell the median over the passes of LSODA's interpolated cost over the method's
    (both curves two points with the same errors: the ratio is exact), spread = (min, max); the method's
    figure the worst cell's median."""
    lsoda = [(1e-3, 1e-3), (1e-7, 1e-7)]
    walls_l = [[1e-3, 2e-3, 1.5e-3], [4e-3, 8e-3, 6e-3]]
    walls_m = [[1e-4, 1e-4, 5e-5], [1e-4, 2e-4, 1e-4]]
    rows = []
    for (e, r), wl, wm in zip(lsoda, walls_l, walls_m):
        rows.append(bench.Row("adaptive", "s", "solve_ivp:LSODA", wl[0], e, 0.0, "w_out", True, rtol=r,
                              wall_repeats=list(wl)))
        rows.append(bench.Row("adaptive", "s", "rodas4", wm[0], e, 0.0, "w_out", True, rtol=r, wall_repeats=list(wm)))
    ad = bench.adaptive_speedups(rows)["rodas4"]
    cell = ad["by_scene"]["s"]["0.001"]
    assert cell["speedup_repeats"] == pytest.approx([10.0, 20.0, 30.0])
    assert cell["speedup"] == pytest.approx(20.0) and cell["spread"] == pytest.approx([10.0, 30.0])
    tight = ad["by_scene"]["s"]["1e-07"]
    assert tight["speedup_repeats"] == pytest.approx([40.0, 40.0, 60.0]) and tight["speedup"] == pytest.approx(40.0)
    assert ad["worst_matched_speedup"] == pytest.approx(20.0) and ad["repeats"] == 3
    assert ad["worst_cell"]["stroke_error"] == 1e-3
    assert ad["worst_with_bounds"] == pytest.approx(20.0) and cell["bound"] is None


def test_a_matched_cell_splits_into_rhs_calls_and_cost_per_call():
    """adaptive_speedups: a matched cell's speed-up = nfev_ratio (LSODA's rhs calls over the method's at that
    error, interpolated as the costs are) x per_call_cost_ratio; rhs_only_bound prices the method's calls at the
    given rhs cost alone."""
    rows = []
    for e, r, wl, nl, wm, nm in ((1e-3, 1e-3, 1e-3, 1000, 1e-4, 100), (1e-7, 1e-7, 4e-3, 4000, 2e-4, 200)):
        rows.append(bench.Row("adaptive", "s", "solve_ivp:LSODA", wl, e, 0.0, "w_out", True, rtol=r, nfev=nl,
                              wall_repeats=[wl] * 3))
        rows.append(bench.Row("adaptive", "s", "rodas4", wm, e, 0.0, "w_out", True, rtol=r, nfev=nm,
                              wall_repeats=[wm] * 3))
    rhs = {"s": {"rhs_call_s": 1e-7, "duration_s": 8.0}}
    cells = bench.adaptive_speedups(rows, rhs)["rodas4"]["by_scene"]["s"]
    loose, tight, mid = cells["0.001"], cells["1e-07"], cells["1e-05"]
    assert loose["speedup"] == pytest.approx(10.0) and loose["nfev_ratio"] == pytest.approx(10.0)
    assert loose["per_call_cost_ratio"] == pytest.approx(1.0)
    assert tight["speedup"] == pytest.approx(20.0) and tight["nfev_ratio"] == pytest.approx(20.0)
    # at 1e-5, halfway in log error: LSODA 2000 calls and 2e-3 s/s, the method 141.4 calls and 1.414e-4 s/s
    assert mid["nfev_ratio"] == pytest.approx(2000 / (100 * 200) ** 0.5, rel=1e-9)
    assert mid["speedup"] == pytest.approx(mid["nfev_ratio"] * mid["per_call_cost_ratio"], rel=1e-12)
    assert tight["rhs_only_bound"] == pytest.approx(4e-3 / (200 * 1e-7 / 8.0))
    assert bench.adaptive_speedups(rows)["rodas4"]["by_scene"]["s"]["1e-07"]["rhs_only_bound"] != \
        tight["rhs_only_bound"]  # NaN without an rhs cost


def test_rhs_call_cost_prices_one_call_of_the_scene():
    """bench.rhs_call_cost: a positive, finite time per rhs call (the loop ran) and the scene's own duration."""
    from sim_core.scene import load_scene

    scene = load_scene("mass_dashpot")
    c = bench.rhs_call_cost(scene, n=200, repeats=2)
    assert c["duration_s"] == scene.duration_s
    assert np.isfinite(c["rhs_call_s"]) and 0.0 < c["rhs_call_s"] < 1e-3


def test_a_cell_too_loose_for_the_method_is_a_bound():
    """A method whose loosest run is more accurate than a cell's error is unmatched there (no speed-up);
    the cell's bound is LSODA's cost at that error over the method's cost at its loosest run (median of
    the passes), and it enters the worst-with-bounds figure, not the matched one."""
    rows = []
    for e, r, wl in ((1e-2, 1e-2, [2e-3, 2e-3, 2e-3]), (1e-4, 1e-4, [4e-3, 4e-3, 4e-3]), (1e-7, 1e-7, [8e-3] * 3)):
        rows.append(bench.Row("adaptive", "s", "solve_ivp:LSODA", wl[0], e, 0.0, "w_out", True, rtol=r,
                              wall_repeats=list(wl)))
    for e, r, wm in ((1e-5, 1e-2, [4e-4, 2e-4, 1e-4]), (1e-7, 1e-4, [2e-4, 2e-4, 2e-4])):
        rows.append(bench.Row("adaptive", "s", "rodas5p", wm[0], e, 0.0, "w_out", True, rtol=r, wall_repeats=list(wm)))
    ad = bench.adaptive_speedups(rows)["rodas5p"]
    loose = ad["by_scene"]["s"]["0.0001"]
    assert loose["speedup"] != loose["speedup"] and loose["method"] == "above_range"  # NaN: unmatched
    assert loose["bound"] == pytest.approx(20.0)  # 4e-3 over 4e-4, 2e-4, 1e-4: 10, 20, 40
    assert ad["worst_matched_speedup"] > 20.0
    # at 1e-3 LSODA's cost is 2e-3 x sqrt(2) (log-log between its 1e-2 and 1e-4 runs): bound 10 sqrt(2)
    assert ad["by_scene"]["s"]["0.001"]["bound"] == pytest.approx(10 * 2 ** 0.5)
    assert ad["worst_with_bounds"] == pytest.approx(10 * 2 ** 0.5)


def test_interleaved_timing_alternates_and_keeps_each_functions_own_rule():
    now = [0.0]  # a clock that only the timed functions move: a run of fn i advances it by its cost

    def clock():
        return now[0]

    calls = []

    def fn(i, cost):
        def run():
            calls.append(i)
            now[0] += cost[calls.count(i) - 1] if isinstance(cost, list) else cost
        return run

    # fn 0 is dear (0.04 s a run: the budget 0.1 s is spent after 3 runs), fn 1 and 2 cheap (stopped by the
    # 25-run cap); fn 2's third run is its fastest
    fns = [fn(0, 0.04), fn(1, 1e-3), fn(2, [3e-3, 2e-3, 1e-3] + [4e-3] * 30)]
    best, runs = bench._best_times_interleaved(fns, 0.1, max_repeats=25, burst=2, clock=clock)
    assert runs == [3, 25, 25]
    assert best == pytest.approx([0.04, 1e-3, 1e-3])
    # the rounds: every fn still timed runs a burst of 2 per round, fn after fn, the order reversed every other
    # round; fn 0 stops in its second burst, after the run that meets its rule
    assert calls[:12] == [0, 0, 1, 1, 2, 2, 2, 2, 1, 1, 0, 1]
    assert calls[12:16] == [1, 2, 2, 2]
    # _best_time's own rule for a single fn: the same number of runs and the same best
    for cost in (0.04, 1e-3, 0.5):
        now[0] = 0.0
        b1, n1 = bench._best_times_interleaved([fn(9, cost)], 0.1, clock=clock)
        assert n1 == [{0.04: 3, 1e-3: 25, 0.5: 1}[cost]] and b1 == [pytest.approx(cost)]


@pytest.mark.slow
def test_main_json_contract(tmp_path, capsys):
    rc = bench.main(["--quick", "--scenes", "leg_energy_recovery", "--no-sweep", "--json", "--quiet",
                     "--out", str(tmp_path)])
    assert rc == 0
    obj = json.loads(capsys.readouterr().out)
    assert {"rows", "summary"} <= set(obj)
    need = {"scene", "solver", "dt_s", "rtol", "wall_s_per_sim_s", "real_time_factor", "stroke_error_rel",
            "energy_error_rel", "stable"}
    assert all(need <= set(r) for r in obj["rows"])
    assert {"speedup_vs_solve_ivp", "sweep_wall_s", "targets", "speedup_vs_solve_ivp_worst_cell",
            "reductions_table"} <= set(obj["summary"])
    adaptive = [r for r in obj["rows"] if r["kind"] == "adaptive"]
    assert adaptive and all(len(r["wall_repeats"]) == bench.MATCH_REPEATS for r in adaptive)
    # every adaptive row's cost is the median of its interleaved passes, each of at least 3 runs
    assert all(r["wall_s_per_sim_s"] == np.median(r["wall_repeats"]) and r["repeats"] >= 3 * bench.MATCH_REPEATS
               for r in adaptive)
    at_1ms = [r for r in obj["rows"] if r["kind"] == "fixed" and r["dt_s"] == 1e-3 and r["solver"] == "ros2"]
    assert at_1ms and all(r["stable"] and r["stroke_error_rel"] < 0.01 for r in at_1ms)
    for name in ("bench.csv", "bench.json", "work_precision.png"):
        assert (tmp_path / name).stat().st_size > 0
