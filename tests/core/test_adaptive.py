"""Adaptive edge-aware integrators (issue 11): order of each method and of its error estimate,
error control honoured against a tight reference, exact restarts at the drive's edges, the
step-size collapse event, and the registry every list derives from."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim_core import adaptive, health, runs, solvers
from sim_core.adaptive import ADAPTIVE_METHODS, adaptive_arrays
from sim_core.scene import load_scene
from sim_core.waveforms import constant_pair, square_pair

T_END = 0.064
DRIVE = constant_pair(3000.0, 0.0)
ADAPTIVE = solvers.names("adaptive")
# the fixed-step tests take one tableau: a switching method's own is its Rosenbrock pair's (tested there)
SINGLE = [n for n in ADAPTIVE if not ADAPTIVE_METHODS[n].partner]


@pytest.fixture(scope="module")
def smooth():
    scene = load_scene("leg_energy_recovery")
    ref = runs.reference(scene, np.array([0.0, T_END]), drive=DRIVE, method="DOP853", rtol=1e-13)
    return scene, ref.x_final


def _fixed(scene, name, h):
    tab = adaptive_arrays(ADAPTIVE_METHODS[name])
    err = np.empty(scene.n_states)
    x = adaptive.fixed_steps(*tab, scene.x0.copy(), np.array([3000.0, 0.0]), scene.P, scene.F, h,
                             int(round(T_END / h)), err)
    return x, err


STEPS = {"bs32": (2e-3, 1e-3, 5e-4), "dp54": (2e-3, 1e-3, 5e-4), "ros3p": (4e-3, 2e-3, 1e-3),
         "rodas3": (4e-3, 2e-3, 1e-3), "rodas4": (4e-3, 2e-3, 1e-3), "rodas5p": (2e-3, 1e-3, 5e-4)}


@pytest.mark.parametrize("name", SINGLE)
def test_convergence_order(smooth, name):
    """Global order of the propagated solution (fixed steps, no error control)."""
    scene, x_ref = smooth
    scale = np.maximum(np.abs(x_ref), 1e-12)
    errs = [np.max(np.abs(_fixed(scene, name, h)[0] - x_ref) / scale) for h in STEPS[name]]
    slope = np.polyfit(np.log(STEPS[name]), np.log(errs), 1)[0]
    assert abs(slope - ADAPTIVE_METHODS[name].order) <= 0.35, (name, slope, errs)


@pytest.mark.parametrize("name", SINGLE)
def test_error_estimate_order(smooth, name):
    """The embedded estimate of one step from the same state scales as h^(p_hat + 1)."""
    scene, _ = smooth
    tab = adaptive_arrays(ADAPTIVE_METHODS[name])
    x0 = runs.simulate(scene, "rk4", 1e-5, duration_s=0.01, drive=DRIVE, record_every=10**9).x_final
    hs = np.array([1e-3, 5e-4, 2.5e-4] if name in ("rodas4", "rodas5p") else [2e-4, 1e-4, 5e-5])  # above round-off
    est = []
    for h in hs:
        err = np.empty(scene.n_states)
        adaptive.fixed_steps(*tab, x0, np.array([3000.0, 0.0]), scene.P, scene.F, h, 1, err)
        est.append(np.linalg.norm(err / runs.default_atol(scene, 1.0)))
    slope = np.polyfit(np.log(hs), np.log(est), 1)[0]
    p_hat = ADAPTIVE_METHODS[name].error_order
    assert abs(slope - (p_hat + 1)) <= 0.5, (name, slope, est)


@pytest.mark.parametrize("name", ADAPTIVE)
@pytest.mark.parametrize("scene_name", ["mass_dashpot", "leg_energy_recovery"])
def test_error_control_is_honoured(name, scene_name):
    """Measured RMS stroke error (over the peak-to-peak) against LSODA at rtol 1e-11 shrinks with
    rtol and stays within a small factor of it (square drive: the edges are restarts)."""
    scene = load_scene(scene_name)
    T = 2.0
    t = np.arange(0.0, T + 5e-4, 1e-3)
    ref = runs.reference(scene, t, method="LSODA", rtol=1e-11)
    errs = []
    for rtol in (1e-4, 1e-6):
        run = runs.simulate(scene, name, 1e-3, duration_s=T, rtol=rtol)
        assert run.stable, run.events
        assert len(run.t_s) == len(t) and np.allclose(run.t_s, t)
        errs.append(np.sqrt(np.mean((run["stroke_m"] - ref["stroke_m"]) ** 2)) / np.ptp(ref["stroke_m"]))
    assert errs[1] < errs[0] / 10, errs
    assert errs[0] <= 30 * 1e-4 and errs[1] <= 30 * 1e-6, errs


def test_no_step_straddles_an_edge():
    """A square drive with edges that are not on any sample or step grid: each accepted step lies
    inside one held-input segment (the last step of a segment lands exactly on its end): the
    segments are the drive's edges, and the run agrees with a reference restarted there."""
    scene = load_scene("mass_dashpot")
    wave = square_pair(3000.0, 7.3, 0.37, 0.21, 0.013, 0.5)
    bounds, U = runs.segments(wave, 1.0)
    edges = wave.edges(0.0, 1.0)
    assert len(edges) > 10 and np.allclose(bounds[1:-1], edges)
    for k in range(len(U)):  # each segment's input is the drive's on its whole interior
        for tt in np.linspace(bounds[k], bounds[k + 1], 7)[1:-1]:
            assert tuple(U[k]) == wave.value(tt)
    t = np.arange(0.0, 1.0 + 5e-4, 1e-3)
    ref = runs.reference(scene, t, drive=wave, method="LSODA", rtol=1e-11)
    run = runs.simulate(scene, "rodas3", 1e-3, duration_s=1.0, drive=wave, rtol=1e-8)
    err = np.max(np.abs(run["stroke_m"] - ref["stroke_m"])) / np.ptp(ref["stroke_m"])
    assert err < 1e-5, err
    assert run.stats["accepted"] >= len(bounds) - 1  # at least one step per held segment


def test_segments_are_the_callers_own_copies():
    """runs.segments is computed once per (drive, t_end, hold, t0): what it returns is a copy, so a
    caller that writes into it changes neither the next caller's segments nor a run's."""
    wave = square_pair(3000.0, 7.3, 0.37, 0.21, 0.013, 0.5)
    b0, U0 = runs.segments(wave, 1.0)
    expect_b, expect_U = b0.copy(), U0.copy()
    b0[:] = -1.0
    U0[:] = -1.0
    b1, U1 = runs.segments(wave, 1.0)
    assert np.array_equal(b1, expect_b) and np.array_equal(U1, expect_U)
    assert b1 is not b0 and U1 is not U0
    # another horizon or start is other segments, not the cached ones
    b2, _ = runs.segments(wave, 0.5)
    b3, _ = runs.segments(wave, 1.0, t0=0.25)
    assert b2[-1] == 0.5 and b3[0] == 0.25 and np.all(b3[1:] > 0.25)


def test_edges_are_landed_on_exactly():
    """The loop's time reaches each segment end exactly: a segment list cut at arbitrary times
    with the same input on both sides gives the same result as one segment up to the tolerance."""
    scene = load_scene("leg_energy_recovery")
    tab = adaptive_arrays(ADAPTIVE_METHODS["dp54"])
    t_out = np.array([0.0, 0.1234567, 0.3])
    out = []
    for bounds in (np.array([0.0, 0.3]), np.array([0.0, 0.0333, 0.1234567, 0.2, 0.3])):
        U = np.tile([3000.0, 0.0], (len(bounds) - 1, 1))
        Y = np.empty((3, len(runs.model.OUT_NAMES)))
        ev = np.empty(health.N_EVENTS)
        st = np.zeros(6)
        xf = np.empty(scene.n_states)
        n = adaptive.integrate(*tab, adaptive.dense_array(ADAPTIVE_METHODS["dp54"]), scene.x0.copy(), scene.P,
                               scene.F, bounds, U, t_out, Y, 1e-10,
                               runs.default_atol(scene, 1e-10), 1e-4, ev, st, xf)
        assert n == 3
        out.append(xf.copy())
    assert np.allclose(out[0], out[1], rtol=1e-7, atol=1e-12)


def test_step_size_collapse_is_a_named_fatal_event():
    """An absurd tolerance that no step can meet in double precision drives h below its floor:
    'step_size_collapse' is raised (fatal), with its time, never an endless loop."""
    scene = load_scene("mass_dashpot")
    run = runs.simulate(scene, "dp54", 1e-3, duration_s=0.1, rtol=1e-30, atol=1e-300)
    names = [n for n, _ in run.events]
    assert "step_size_collapse" in names and not run.stable
    assert "step_size_collapse" in health.FATAL


def test_adaptive_agrees_with_the_fixed_step_solution():
    """At a tight tolerance every adaptive method agrees with RK4 at 10 us on the leg scene."""
    scene = load_scene("leg_energy_recovery")
    fine = runs.simulate(scene, "rk4", 1e-5, duration_s=1.0, record_every=100)
    for name in ADAPTIVE:
        run = runs.simulate(scene, name, 1e-3, duration_s=1.0, rtol=1e-9)
        assert np.max(np.abs(run["stroke_m"] - fine["stroke_m"])) < 1e-6 * np.ptp(fine["stroke_m"]) + 1e-12, name


def test_registry_is_the_one_list():
    assert set(solvers.names("fixed")) == set(runs.METHODS)
    assert set(solvers.names("adaptive")) == set(ADAPTIVE_METHODS)
    assert solvers.names(realtime=True) == solvers.names("fixed")
    with pytest.raises(ValueError, match="solver: 'nope' is not one of"):
        runs.simulate(load_scene("bare"), "nope", 1e-3, duration_s=0.01)
    with pytest.raises(ValueError, match="rtol"):
        runs.simulate(load_scene("bare"), "dp54", 1e-3, duration_s=0.01, rtol=-1.0)


@pytest.mark.parametrize("name", ["rodas3", "bs32"])
def test_batch_switches_with_one_argument(name):
    """runs.run_batch with an adaptive solver name (same call otherwise): the last-cycle W_out
    and stroke agree with the fixed-step batch at 4x its steps and 3x its cycles within 1 %
    (square and half-wave sine, 0.1 and 10 Hz)."""
    from sim_core import kernels
    from sim_core.waveforms import sine_pair

    scene = load_scene("mass_dashpot")
    iw, isd, ist = (kernels.BATCH_NAMES.index(k) for k in ("w_out_j", "stroke_pp_m", "stable"))
    for f, nc, spc in ((0.1, 2, 2000), (10.0, 11, 200)):
        for wave in (square_pair(3000.0, f), sine_pair(3000.0, f, "half_wave")):
            P = scene.P[None, :].copy()
            fine = runs.run_batch(scene, P, [wave], "ros2", 3 * nc, 4 * spc)[0]
            got = runs.run_batch(scene, P, [wave], name, nc, spc, rtol=1e-4)[0]
            assert got[ist] == 1.0
            assert abs(got[iw] - fine[iw]) <= 0.01 * abs(fine[iw]), (f, wave.kind, got[iw], fine[iw])
            assert abs(got[isd] - fine[isd]) <= 0.01 * fine[isd]


def test_stage_times_are_the_published_ones():
    """stage_times derives each stage's time and df/dt weight from the transformed tableau; for
    RODAS3 and RODAS4 they are the published ros_Alpha / ros_Gamma (KPP, Hairer & Wanner)."""
    from sim_core.adaptive import stage_times

    alpha, gam = stage_times(ADAPTIVE_METHODS["rodas3"])
    np.testing.assert_allclose(alpha, [0.0, 0.0, 1.0, 1.0], atol=1e-14)
    np.testing.assert_allclose(gam, [0.5, 1.5, 0.0, 0.0], atol=1e-14)
    alpha, gam = stage_times(ADAPTIVE_METHODS["rodas4"])
    np.testing.assert_allclose(alpha, [0.0, 0.386, 0.21, 0.63, 1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(gam, [0.25, -0.1043, 0.1035, -0.0362, 0.0, 0.0], atol=1e-12)
    alpha, gam = stage_times(ADAPTIVE_METHODS["dp54"])
    np.testing.assert_allclose(alpha, [0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1, 1], atol=1e-14)
    assert not gam.any()


@pytest.mark.parametrize("scene_name", ["bare", "mass_dashpot", "leg_energy_recovery", "payload", "leg_squat"])
def test_bordered_solve_is_the_dense_solve(scene_name):
    """A Rosenbrock stage solved through the 2 x 2 Schur complement of a bordered-diagonal
    G = I/(h gamma) - J equals numpy's dense solve, on the model's Jacobian part-way through a run
    (every dynamic full-fidelity scene is such a matrix); a coupling among the other states (a
    dense matrix) is refused, so the dense inverse is used there."""
    from sim_core import model

    scene = load_scene(scene_name)
    run = runs.simulate(scene, "rodas4", 0.05, duration_s=0.3, rtol=1e-6)
    x = run.x_final
    n = x.size
    u = np.array([3000.0, 0.0])
    f0 = np.empty(n)
    model.rhs(x, u, scene.P, scene.F, f0)
    J = np.empty((n, n))
    model.jacobian(x, u, scene.P, scene.F, f0, J, np.empty(n), np.empty(n))
    bord = np.zeros(n + 1, dtype=np.int64)
    adaptive._find_border(J, bord)
    assert bord[0] == 1
    assert set(bord[1:3]) == {scene.F[model.F_I_D], scene.F[model.F_I_V]}
    rng = np.random.default_rng(3)
    for h in (1e-6, 1e-3, 1.0):
        G = np.eye(n) / (h * 0.25) - J
        dinv = np.empty(n)
        s = adaptive._schur_factor(J, 1.0 / (h * 0.25), bord, dinv)
        b = rng.standard_normal(n)
        out = np.empty(n)
        adaptive._schur_solve(J, bord, dinv, *s, b, out)
        ref = np.linalg.solve(G, b)
        assert np.allclose(out, ref, rtol=1e-12, atol=1e-14 * np.abs(ref).max())
    dense = rng.standard_normal((n, n))
    adaptive._find_border(dense, bord)
    assert bord[0] == 0


@pytest.mark.parametrize("scene_name", ["mass_dashpot", "leg_energy_recovery"])
def test_switching_method_hands_non_stiff_stretches_to_its_partner(scene_name):
    """rodas4dp54: some accepted steps are dp54's (stats["explicit"]), fewer Jacobians than rodas4's
    steps, no event, and the stroke within a small factor of rodas4's error at the same rtol (square
    drive, against LSODA at 1e-11)."""
    scene = load_scene(scene_name)
    T = 2.0
    t = np.arange(0.0, T + 5e-4, 1e-3)
    ref = runs.reference(scene, t, method="LSODA", rtol=1e-11)
    out = {}
    for name in ("rodas4", "rodas4dp54"):
        run = runs.simulate(scene, name, 1e-3, duration_s=T, rtol=1e-7)
        assert run.stable and not run.events, (name, run.events)
        err = np.sqrt(np.mean((run["stroke_m"] - ref["stroke_m"]) ** 2)) / np.ptp(ref["stroke_m"])
        out[name] = (err, run.stats)
    (e4, s4), (ew, sw) = out["rodas4"], out["rodas4dp54"]
    assert sw["explicit"] > 0 and s4["explicit"] == 0
    assert sw["njev"] < s4["accepted"]
    assert ew < 3 * e4 + 1e-9, (ew, e4)


def _one_step_samples(scene, method, h, thetas, x0):
    """The stroke at t = theta h inside one accepted step of size h from x0 (bounds [0, h],
    h_first = h, a tolerance every step meets): the sampling of ``method`` (an AdaptiveMethod) on that step."""
    t_out = np.array(thetas) * h
    Y = np.empty((len(t_out), len(runs.model.OUT_NAMES)))
    st = np.zeros(adaptive.N_STATS)
    n = adaptive.integrate(*adaptive_arrays(method), adaptive.dense_array(method), x0.copy(), scene.P, scene.F,
                           np.array([0.0, h]), np.array([[3000.0, 0.0]]), t_out, Y, 1e3, np.full(scene.n_states, 1e3),
                           h, np.empty(health.N_EVENTS), st, np.empty(scene.n_states))
    assert n == len(t_out) and st[adaptive.ST_ACCEPTED] == 1 and st[adaptive.ST_REJECTED] == 0
    return Y[:, runs.model.OUT_NAMES.index("stroke_m")]


# the order in h of a sample's error inside one step: a continuous extension of order p_d is
# O(h^(p_d + 1)); the cubic Hermite on the end points and slopes O(h^4)
DENSE_ORDER = {"rodas5p": 4}


@pytest.mark.parametrize("name", sorted(DENSE_ORDER))
def test_continuous_extension_order(name):
    """A Rosenbrock method with H rows samples inside a step through its own continuous
    extension: the error at theta = 0.3 and 0.7 of one step (from the state 10 ms after 3 kV is
    switched on) scales as h^(p_d + 1) against DOP853 at rtol 1e-13, and at the step's ends it is
    the step itself; it is smaller than the cubic Hermite's on the same step by more than 10x."""
    method = ADAPTIVE_METHODS[name]
    assert method.dense
    scene = load_scene("mass_dashpot")
    x0 = runs.simulate(scene, "rk4", 1e-5, duration_s=0.01, drive=DRIVE, record_every=10**9).x_final
    thetas = np.array([0.3, 0.7])

    def ref(h):
        return runs.reference(scene, np.array([0.0, *(thetas * h)]), drive=DRIVE, method="DOP853", rtol=1e-13,
                              x0=x0)["stroke_m"][1:]

    hs = np.array([4e-4, 2e-4, 1e-4])
    errs = [np.max(np.abs(_one_step_samples(scene, method, h, thetas, x0) - ref(h))) for h in hs]
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert abs(slope - (DENSE_ORDER[name] + 1)) <= 0.5, (name, slope, errs)
    ends = _one_step_samples(scene, method, 2e-3, (0.0, 1.0), x0)
    x_end = adaptive.fixed_steps(*adaptive_arrays(method), x0.copy(), np.array([3000.0, 0.0]),
                                 scene.P, scene.F, 2e-3, 1, np.empty(scene.n_states))
    i_d = scene.F[runs.model.F_I_D]
    assert ends[0] == x0[i_d]
    assert ends[1] == pytest.approx(x_end[i_d], rel=1e-14, abs=1e-18)
    hermite = dataclasses.replace(method, name=f"{name}_hermite", dense=())  # the same steps, Hermite-sampled
    e_herm = np.max(np.abs(_one_step_samples(scene, hermite, hs[0], thetas, x0) - ref(hs[0])))
    assert errs[0] < e_herm / 10, (errs[0], e_herm)
