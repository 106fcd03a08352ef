"""Fixed-step integrators: observed convergence order of every method on a smooth problem,
the factor-once W solve against the eliminate-every-stage one, tableau consistency."""
from __future__ import annotations

import numba as nb
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_core import integrators, runs
from sim_core.integrators import METHODS, tableau_arrays
from sim_core.scene import load_scene
from sim_core.waveforms import constant_pair

T_END = 0.064
DRIVE = constant_pair(3000.0, 0.0)  # held input: the vector field is smooth for t > 0
STEPS = {  # in the asymptotic range and well above the reference's accuracy
    "euler": (1e-3, 5e-4, 2.5e-4, 1.25e-4),
    "heun": (1e-3, 5e-4, 2.5e-4, 1.25e-4),
    "rk4": (2e-3, 1e-3, 5e-4, 2.5e-4),
    "lie": (1e-3, 5e-4, 2.5e-4, 1.25e-4),
    "ros2": (1e-3, 5e-4, 2.5e-4, 1.25e-4),
}


@pytest.fixture(scope="module")
def smooth():
    """The leg scene (full fidelity, 6 states) stepped from rest under a constant 3 kV on the top
    membrane; reference DOP853 at rtol 1e-13 on the same rhs."""
    scene = load_scene("leg_energy_recovery")
    ref = runs.reference(scene, np.array([0.0, T_END]), drive=DRIVE, method="DOP853", rtol=1e-13)
    return scene, ref.x_final


def _observed_order(scene, x_ref, solver, steps, jac_every=1):
    scale = np.maximum(np.abs(x_ref), 1e-12)
    errs = []
    for h in steps:
        run = runs.simulate(scene, solver, h, duration_s=T_END, drive=DRIVE, record_every=10**9,
                            jac_every=jac_every)
        assert run.stable, (solver, h, run.events)
        errs.append(np.max(np.abs(run.x_final - x_ref) / scale))
    slope = np.polyfit(np.log(steps), np.log(errs), 1)[0]
    return slope, errs


@pytest.mark.parametrize("solver", sorted(METHODS))
def test_convergence_order(smooth, solver):
    scene, x_ref = smooth
    order, errs = _observed_order(scene, x_ref, solver, STEPS[solver])
    assert abs(order - METHODS[solver].order) <= 0.3, (solver, order, errs)


@pytest.mark.parametrize("solver", ["lie", "ros2"])
def test_w_method_keeps_its_order_with_a_stale_jacobian(smooth, solver):
    """ROS2 is a W-method: order 2 with any W, so refreshing J every 4 steps keeps it."""
    scene, x_ref = smooth
    order, errs = _observed_order(scene, x_ref, solver, STEPS[solver], jac_every=4)
    assert abs(order - METHODS[solver].order) <= 0.3, (solver, order, errs)


def test_order_test_can_fail(smooth):
    """The order estimate separates the methods: Euler's slope is far from RK4's order."""
    scene, x_ref = smooth
    order, _ = _observed_order(scene, x_ref, "euler", STEPS["euler"])
    assert abs(order - METHODS["rk4"].order) > 0.3


@nb.njit(cache=False, error_model="numpy")
def _eliminating_solve(M, bvec):
    """Solve M z = bvec for small dense M by Gaussian elimination with partial pivoting.

    M and bvec are overwritten; the solution is returned in bvec.
    """
    n = bvec.shape[0]
    for col in range(n):
        piv = col
        big = abs(M[col, col])
        for r in range(col + 1, n):
            if abs(M[r, col]) > big:
                big = abs(M[r, col])
                piv = r
        if piv != col:
            for j in range(n):
                tmp = M[col, j]
                M[col, j] = M[piv, j]
                M[piv, j] = tmp
            tmp = bvec[col]
            bvec[col] = bvec[piv]
            bvec[piv] = tmp
        inv = 1.0 / M[col, col]
        for r in range(col + 1, n):
            fac = M[r, col] * inv
            if fac != 0.0:
                for j in range(col, n):
                    M[r, j] -= fac * M[col, j]
                bvec[r] -= fac * bvec[col]
    for r in range(n - 1, -1, -1):
        acc = bvec[r]
        for j in range(r + 1, n):
            acc -= M[r, j] * bvec[j]
        bvec[r] = acc / M[r, r]


@settings(max_examples=60, deadline=None)
@given(st.integers(min_value=1, max_value=7), st.integers(min_value=0, max_value=2**31 - 1))
def test_lu_factor_then_apply_is_bitwise_the_eliminating_solve(n, seed):
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n)) + n * np.eye(n) * rng.choice([0.0, 1.0])
    b = rng.normal(size=n)
    M1, b1 = M.copy(), b.copy()
    _eliminating_solve(M1, b1)
    M2, b2 = M.copy(), b.copy()
    piv = np.zeros(n, dtype=np.int64)
    integrators._lu_factor_inplace(M2, piv)
    integrators._lu_apply(M2, piv, b2)
    assert np.array_equal(b1, b2, equal_nan=True)
    if np.all(np.isfinite(b1)) and abs(np.linalg.det(M)) > 1e-8:
        np.testing.assert_allclose(M @ b1, b, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("solver", sorted(METHODS))
def test_step_ws_is_bitwise_step_w(solver):
    """Preallocated workspace + cached factorisation give the allocating path bit-for-bit,
    including a step with a reused (stale) Jacobian."""
    scene = load_scene("mass_dashpot")
    kind, A, w, C, gamma = tableau_arrays(METHODS[solver])
    u = np.array([3000.0, 0.0])
    n = scene.n_states
    x = scene.x0.copy()
    ws = integrators.workspace(n, 4)
    J1 = np.zeros((n, n))
    J2 = np.zeros((n, n))
    x1 = x.copy()
    x2 = x.copy()
    for k in range(6):
        refresh = k % 3 == 0
        y1 = np.empty(n)
        y2 = np.empty(n)
        integrators.step_w(kind, A, w, C, gamma, x1, u, scene.P, scene.F, 1e-4, y1, J1, refresh)
        integrators.step_ws(kind, A, w, C, gamma, x2, u, scene.P, scene.F, 1e-4, y2, J2, refresh, *ws)
        assert np.array_equal(y1, y2)
        x1, x2 = y1, y2


@pytest.mark.parametrize("name", sorted(METHODS))
def test_tableau_consistency(name):
    m = METHODS[name]
    kind, A, w, C, gamma = tableau_arrays(m)
    assert np.allclose(np.triu(A), 0.0)  # explicit stage coupling
    if kind == 0:
        assert np.isclose(w.sum(), 1.0)  # consistency (order >= 1)
    else:
        assert gamma > 0 and np.allclose(np.triu(C), 0.0)
        # as h -> 0 (W -> I) stage i tends to e_i f with e_i = 1 + sum_j c_ij e_j: sum m_i e_i = 1
        e = np.ones(len(w))
        for i in range(len(w)):
            e[i] = 1.0 + C[i, :i] @ e[:i]
        assert np.isclose(w @ e, 1.0)
    if m.order >= 2 and kind == 0:
        c = A.sum(axis=1)
        assert np.isclose(w @ c, 0.5)
