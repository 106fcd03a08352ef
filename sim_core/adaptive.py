"""Adaptive, compiled, edge-aware integrators for offline work (issue 11).

A method is data (as scipy's ``_ivp/rk.py``): an embedded explicit Runge-Kutta pair
(Butcher A, b and the error weights E = b - b_hat) or an embedded Rosenbrock pair in the
Hairer-Wanner form used by KPP/RODAS,

    (I / (h gamma) - J) k_i = f(x + sum_j a_ij k_j) + sum_j (c_ij / h) k_j,
    x+ = x + sum_i m_i k_i,    err = sum_i e_i k_i,

with J the forward-difference Jacobian at the step start (fresh at every step; a rejected step
reuses it). Error control is the standard one: err_norm = RMS over states of
err_q / (atol_q + rtol max(|x_q|, |x+_q|)), accept when <= 1, next h = h min(5, max(0.2,
0.9 err_norm^(-1/(p_hat + 1)))) with p_hat the lower of the two orders.

Edges: the drive is cut into segments on which the input is held (a square drive's switching
edges, exactly as ``runs.reference`` does; a sine is held over sub-intervals of 1/(200 f)).
Every segment is integrated on its own and its last step lands exactly on the segment end, so
**no step straddles an edge**; the step size carries over (the next step is bounded by the
segment length and by the size the previous segment's first step proposed: a size carried over
from a smooth stretch was rejected two or three times at the edge's transient). Samples
at requested times come from the method's own continuous extension where it has one
(``AdaptiveMethod.dense``: Rodas5P's, of order 4, from the step's stages) and otherwise from cubic
Hermite interpolation on the accepted step (x, f(x), x+, f(x+): f(x+) is the next step's first
stage, so it costs nothing). The Hermite's O(h^4) error exceeds an order-5 method's own at the
steps it takes: Rodas5P sampled that way is 100x less accurate on the 1 ms grid than at its steps.

Health: the validity events of ``health.check_step`` after every accepted step; ``non_finite``
ends the run; a step size driven below ``H_MIN_REL`` times the time scale (or a non-finite
error norm that no step reduction cures) is ``step_size_collapse`` (fatal). The explicit
pairs control the error of a stiff mode by shrinking the step to their stability limit (a cost,
not an event); the Rosenbrock ones are A-stable (``ros3p``) or L-stable (``rodas3``).
"""
from __future__ import annotations

import math
import dataclasses as _dc
from dataclasses import dataclass

import numba as nb
import numpy as np

from . import health, kernels, model
from .integrators import _workspace, pivot_rows, tableau_arrays
from .layout import MODEL_JIT, MethodKind
from .waveforms import KIND_CONSTANT, KIND_SINE_HALF, KIND_SINE_OFFSET, KIND_SQUARE, wave_value

__all__ = ["AdaptiveMethod", "ADAPTIVE_METHODS", "adaptive_arrays", "dense_array", "integrate", "integrate_switching",
           "held_inputs", "H_MIN_REL", "STATS_NAMES", "N_STATS"]

SAMPLE_STRIDE = 4  # batch: in the sampled cycle a step spans at most this many grid intervals
H_MIN_REL = 1e-12  # step-size floor relative to max(|t|, segment length); below it: step_size_collapse

# ``integrate``'s stats[N_STATS] (``runs.Run.stats`` takes its keys from these names)
STATS_NAMES = ("accepted", "rejected", "nfev", "njev", "h_min", "h_max", "explicit")
N_STATS = len(STATS_NAMES)
ST_ACCEPTED, ST_REJECTED, ST_NFEV, ST_NJEV, ST_H_MIN, ST_H_MAX, ST_EXPLICIT = range(N_STATS)

# A switching method (``AdaptiveMethod.partner``, issue 19; as LSODA switches Adams/BDF): the explicit
# partner takes an attempt when h times the Jacobian's spectral radius rho is at most SW_GO (from a
# Rosenbrock stretch) and keeps it while h rho <= SW_CAP (its step is capped there, inside DP5's real-axis
# limit of 3.3); rho is refreshed every SW_RHO_EVERY accepted explicit steps and at every segment start.
SW_GO = 1.0
SW_CAP = 1.5
SW_RHO_EVERY = 4


@dataclass(frozen=True)
class AdaptiveMethod:
    """An embedded pair as coefficients. kind: ``MethodKind.EXPLICIT_RK`` (A, b, E = b - b_hat) or
    ``MethodKind.ROSENBROCK_KPP`` (A, C, m, E, gamma)."""

    name: str
    kind: MethodKind
    order: int
    error_order: int  # order of the embedded solution
    A: tuple
    weights: tuple  # b (explicit) or m (Rosenbrock)
    E: tuple  # error weights
    gamma: float = 0.0
    C: tuple = ()
    fsal: bool = False  # explicit: the last stage is f(x+)
    l_stable: bool = False
    description: str = ""
    partner: str = ""  # a switching method: the explicit pair it hands non-stiff stretches to (SW_GO)
    partner_tol: float = 1.0  # the partner's tolerances are these times the run's
    dense: tuple = ()  # Rosenbrock: rows of the continuous extension's H (x(t + theta h) from the stages; ``_dense``)


_S3 = math.sqrt(3.0)


def _tri(sub, s):
    """Rows of a strictly lower-triangular s x s matrix from its subdiagonal entries in row order
    (the KPP/RODAS storage: A(2,1), A(3,1), A(3,2), ...)."""
    rows = []
    k = 0
    for i in range(s):
        rows.append(tuple(sub[k:k + i]) + (0.0,) * (s - i))
        k += i
    return tuple(rows)
# Rodas5P (G. Steinebach, "Construction of Rosenbrock-Wanner method Rodas5P and numerical benchmarks within
# the Julia Differential Equations package", BIT 63 (2023) 27), in the KPP form of this module: a_ij (rows 2-6),
# C_ij (rows 2-8) and the continuous extension's H (3 rows over the 8 stages), as the paper and
# OrdinaryDiffEq.jl's tableau give them
_R5P_A = (3.0,
          2.849394379747939, 0.45842242204463923,
          -6.954028509809101, 2.489845061869568, -10.358996098473584,
          2.8029986275628964, 0.5072464736228206, -0.3988312541770524, -0.04721187230404641,
          -7.502846399306121, 2.561846144803919, -11.627539656261098, -0.18268767659942256, 0.030198172008377946)
_R5P_C = (-14.155112264123755,
          -17.97296035885952, -2.859693295451294,
          147.12150275711716, -1.41221402718213, 71.68940251302358,
          165.43517024871676, -0.4592823456491126, 42.90938336958603, -5.961986721573306,
          24.854864614690072, -3.0009227002832186, 47.4931110020768, 5.5814197821558125, -0.6610691825249471,
          30.91273214028599, -3.1208243349937974, 77.79954646070892, 34.28646028294783, -19.097331116725623,
          -28.087943162872662,
          37.80277123390563, -3.2571969029072276, 112.26918849496327, 66.9347231244047, -40.06618937091002,
          -54.66780262877968, -9.48861652309627)
_R5P_H = ((25.948786856663858, -2.5579724845846235, 10.433815404888879, -2.3679251022685204, 0.524948541321073,
           1.1241088310450404, 0.4272876194431874, -0.17202221070155493),
          (-9.91568850695171, -0.9689944594115154, 3.0438037242978453, -24.495224566215796, 20.176138334709044,
           15.98066361424651, -6.789040303419874, -6.710236069923372),
          (11.419903575922262, 2.8879645146136994, 72.92137995996029, 80.12511834622643, -52.072871366152654,
           -59.78993625266729, -0.15582684282751913, 4.883087185713722))
ADAPTIVE_METHODS = {
    "bs32": AdaptiveMethod(
        "bs32", MethodKind.EXPLICIT_RK, 3, 2,
        ((0, 0, 0, 0), (1 / 2, 0, 0, 0), (0, 3 / 4, 0, 0), (2 / 9, 1 / 3, 4 / 9, 0)),
        (2 / 9, 1 / 3, 4 / 9, 0),
        (2 / 9 - 7 / 24, 1 / 3 - 1 / 4, 4 / 9 - 1 / 3, -1 / 8),
        fsal=True, description="Bogacki-Shampine 3(2), FSAL (scipy RK23)",
    ),
    "dp54": AdaptiveMethod(
        "dp54", MethodKind.EXPLICIT_RK, 5, 4,
        ((0, 0, 0, 0, 0, 0, 0),
         (1 / 5, 0, 0, 0, 0, 0, 0),
         (3 / 40, 9 / 40, 0, 0, 0, 0, 0),
         (44 / 45, -56 / 15, 32 / 9, 0, 0, 0, 0),
         (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0, 0, 0),
         (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656, 0, 0),
         (35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0)),
        (35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0),
        (71 / 57600, 0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40),
        fsal=True, description="Dormand-Prince 5(4), FSAL (scipy RK45)",
    ),
    "ros3p": AdaptiveMethod(
        "ros3p", MethodKind.ROSENBROCK_KPP, 3, 2,
        ((0, 0, 0), (1.267949192431123, 0, 0),
         (1.267949192431123, 0, 0)),
        (2.0, 0.5773502691896258, 0.4226497308103742),
        (2.0 - 2.113248654051871, 0.5773502691896258 - 1.0, 0.0),
        gamma=0.5 + _S3 / 6,
        C=((0, 0, 0), (-1.607695154586736, 0, 0), (-3.464101615137755, -1.732050807568877, 0)),
        description="ROS3P of Lang & Verwer (2001), 3(2), A-stable",
    ),
    "rodas3": AdaptiveMethod(
        "rodas3", MethodKind.ROSENBROCK_KPP, 3, 2,
        ((0, 0, 0, 0), (0, 0, 0, 0), (2, 0, 0, 0), (2, 0, 1, 0)),
        (2.0, 0.0, 1.0, 1.0),
        (0.0, 0.0, 0.0, 1.0),
        gamma=0.5,
        C=((0, 0, 0, 0), (4, 0, 0, 0), (1, -1, 0, 0), (1, -1, -8 / 3, 0)),
        l_stable=True, description="RODAS3 (Sandu et al. 1997), 3(2), stiffly accurate, L-stable",
    ),
    "rodas4": AdaptiveMethod(
        "rodas4", MethodKind.ROSENBROCK_KPP, 4, 3,
        _tri((0.1544000000000000e+01, 0.9466785280815826, 0.2557011698983284, 0.3314825187068521e+01,
              0.2896124015972201e+01, 0.9986419139977817, 0.1221224509226641e+01, 0.6019134481288629e+01,
              0.1253708332932087e+02, -0.6878860361058950, 0.1221224509226641e+01, 0.6019134481288629e+01,
              0.1253708332932087e+02, -0.6878860361058950, 1.0), 6),
        (0.1221224509226641e+01, 0.6019134481288629e+01, 0.1253708332932087e+02, -0.6878860361058950, 1.0, 1.0),
        (0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
        gamma=0.25,
        C=_tri((-0.5668800000000000e+01, -0.2430093356833875e+01, -0.2063599157091915, -0.1073529058151375,
                -0.9594562251023355e+01, -0.2047028614809616e+02, 0.7496443313967647e+01, -0.1024680431464352e+02,
                -0.3399990352819905e+02, 0.1170890893206160e+02, 0.8083246795921522e+01, -0.7981132988064893e+01,
                -0.3152159432874371e+02, 0.1631930543123136e+02, -0.6058818238834054e+01), 6),
        l_stable=True, description="RODAS4 of Hairer & Wanner (1996), 4(3), stiffly accurate, L-stable",
    ),
    "rodas5p": AdaptiveMethod(
        "rodas5p", MethodKind.ROSENBROCK_KPP, 5, 4,
        # stages 7 and 8 at x + sum_j a_6j k_j + k_6 (+ k_7), x+ = that + k_8 (stiffly accurate, as RODAS4)
        _tri(_R5P_A + _R5P_A[10:] + (1.0,) + _R5P_A[10:] + (1.0, 1.0), 8),
        _R5P_A[10:] + (1.0, 1.0, 1.0),
        (0.0,) * 7 + (1.0,),
        gamma=0.21193756319429014,
        C=_tri(_R5P_C, 8),
        l_stable=True, dense=_R5P_H,
        description="Rodas5P of Steinebach (2023), 5(4), stiffly accurate, L-stable, dense output of order 4",
    ),
}
# rodas4 where the step is stiffness-bound, dp54 where h rho(J) is inside DP5's region (SW_GO, SW_CAP);
# dp54 at 3x the tolerances: at one rtol its stroke error is ~ 5x below rodas4's (issue 19, SOLVERS.md)
ADAPTIVE_METHODS["rodas4dp54"] = _dc.replace(
    ADAPTIVE_METHODS["rodas4"], name="rodas4dp54", partner="dp54", partner_tol=3.0,
    description=f"rodas4 switching to dp54 where h rho(J) <= {SW_GO:g} (back when h rho > {SW_CAP:g}); "
                "L-stable where stiff")


def adaptive_arrays(method: AdaptiveMethod):
    """(kind, A[s,s], w[s], E[s], C[s,s], gamma, fsal, q) for the compiled loop; q = the
    exponent order p_hat + 1 of the step-size rule."""
    kind, A, w, C, gamma = tableau_arrays(method)  # the same packing as the fixed-step methods
    return (kind, A, w, np.array(method.E, dtype=float), C, gamma, bool(method.fsal),
            float(min(method.order, method.error_order) + 1))


def dense_array(method: AdaptiveMethod):
    """H[m, s]: the rows of the method's continuous extension (``AdaptiveMethod.dense``), the sampling
    argument of ``integrate``; m = 0: cubic Hermite on the step's end points and slopes."""
    H = np.zeros((len(method.dense), len(method.weights)))
    for r, row in enumerate(method.dense):
        H[r, : len(row)] = row
    return H


def stage_times(method: AdaptiveMethod):
    """(alpha[s], gamma_i[s]): the time of each stage, t + alpha_i h, and, for Rosenbrock methods,
    the weight of h df/dt in its equation (KPP's ros_Alpha, ros_Gamma), derived from the
    tableau: with Gamma = (diag(1/gamma) - C)^-1 (the untransformed gamma_ij), alpha_i = the row
    sums of A Gamma and gamma_i those of Gamma (explicit: alpha_i = sum_j a_ij, no df/dt)."""
    kind, A, w, C, gamma = tableau_arrays(method)
    s = len(w)
    if kind == MethodKind.EXPLICIT_RK:
        return A.sum(axis=1), np.zeros(s)
    G = np.linalg.inv(np.diag(np.full(s, 1.0 / gamma)) - C)
    return (A @ G).sum(axis=1), G.sum(axis=1)


_jit = nb.njit(**MODEL_JIT)
_jit_inline = nb.njit(inline="always", **MODEL_JIT)


@nb.njit(_nrt=False, **MODEL_JIT)  # called, not inlined: an inlined call takes a reference count on each array
def _try_step(kind, A, w, E, C, gamma, fsal, x, f_x, u, P, F, h, x_new, err, K, xs, J, LU, piv, xp, fp,
              wp, t, alpha, gam_i, f_t, u_st, bord, dinv):
    """One attempted step from x (f_x = f(x, u)); x_new, err filled. Returns rhs calls.

    Time-dependent input when wp[0] >= 0 (a packed waveform, ``stage_times``' alpha, gam_i):
    stage i sees the input at t + alpha_i h (into u_st) and, for Rosenbrock methods, the term
    h gamma_i df/dt (f_t: df/dt at (t, x)); wp[0] < 0: the input u held over the step.
    Rosenbrock: bord (``_find_border`` of J) says whether G = I/(h gamma) - J is bordered-diagonal;
    then every stage is solved through its 2 x 2 Schur complement (dinv: work [n]), else G is inverted."""
    n = x.shape[0]
    s = w.shape[0]
    calls = 0
    timed = wp[0] >= 0.0
    ui = u
    if kind == MethodKind.EXPLICIT_RK:
        for q in range(n):
            K[0, q] = f_x[q]
        for i in range(1, s):
            for q in range(n):
                acc = x[q]
                for j in range(i):
                    acc += h * A[i, j] * K[j, q]
                xs[q] = acc
            if timed:
                wave_value(wp, t + alpha[i] * h, u_st)
                ui = u_st
            model.rhs(xs, ui, P, F, K[i])
            calls += 1
        for q in range(n):
            acc = x[q]
            e = 0.0
            for i in range(s):
                acc += h * w[i] * K[i, q]
                e += h * E[i] * K[i, q]
            x_new[q] = acc
            err[q] = e
        return calls
    # Rosenbrock (KPP form): G = I/(h gamma) - J, factorised once per attempt: by its Schur complement
    # on the border when bordered-diagonal (``_find_border``), else inverted (LU holds G^-1; each stage
    # is then one matrix-vector product instead of a triangular solve with its divisions)
    arrow = bord[0] == 1
    s00 = s01 = s10 = s11 = 0.0
    if arrow:  # read from J itself (G's off-diagonal entries are -J's)
        s00, s01, s10, s11 = _schur_factor(J, 1.0 / (h * gamma), bord, dinv)
    else:
        for r in range(n):
            for q in range(n):
                LU[r, q] = -J[r, q]
            LU[r, r] += 1.0 / (h * gamma)
        _invert_inplace(LU, piv)
    inv_h = 1.0 / h
    for i in range(s):
        new_f = True
        if i == 0:
            for q in range(n):
                xp[q] = f_x[q]
            new_f = False
        else:
            same = alpha[i] == alpha[i - 1]  # a stage at the previous stage's point reuses its f (RODAS3's 2nd)
            for j in range(i):
                if A[i, j] != A[i - 1, j]:
                    same = False
            for q in range(n):
                acc = x[q]
                for j in range(i):
                    acc += A[i, j] * K[j, q]
                xs[q] = acc
            if same:
                for q in range(n):
                    xp[q] = fp[q]
                new_f = False
        if new_f:
            if timed:
                wave_value(wp, t + alpha[i] * h, u_st)
                ui = u_st
            model.rhs(xs, ui, P, F, xp)
            calls += 1
        for q in range(n):
            fp[q] = xp[q]  # the field at this stage point (for a following stage at the same point)
        for j in range(i):
            cij = C[i, j] * inv_h
            if cij != 0.0:
                for q in range(n):
                    xp[q] += cij * K[j, q]
        if timed and gam_i[i] != 0.0:
            for q in range(n):
                xp[q] += h * gam_i[i] * f_t[q]
        if arrow:  # K[i] = G^-1 (f + sum_j c_ij / h K[j] + h gamma_i df/dt)
            _schur_solve(J, bord, dinv, s00, s01, s10, s11, xp, K[i])
        else:
            for r in range(n):
                acc = 0.0
                for q in range(n):
                    acc += LU[r, q] * xp[q]
                K[i, r] = acc
    for q in range(n):
        acc = x[q]
        e = 0.0
        for i in range(s):
            acc += w[i] * K[i, q]
            e += E[i] * K[i, q]
        x_new[q] = acc
        err[q] = e
    return calls


@_jit_inline
def _find_border(J, bord):
    """Whether G = I/(h gamma) - J is bordered-diagonal: two border states (the two with the most
    off-diagonal entries in their row and column) and every other state coupled only to itself and
    to the border (its row and column zero off the diagonal and the border). bord[0] = 1 if so,
    bord[1:3] = the border, bord[3:n+1] = the others; 0 otherwise (n < 3, or a coupling among the
    others). A mechanical system's d and v and its self-relaxing internal states are such a matrix."""
    n = J.shape[0]
    bord[0] = 0
    if n < 3:
        return
    b0 = -1
    b1 = -1
    c0 = -1
    c1 = -1
    for i in range(n):
        c = 0
        for j in range(n):
            if j != i:
                if J[i, j] != 0.0:
                    c += 1
                if J[j, i] != 0.0:
                    c += 1
        if c > c0:
            b1, c1 = b0, c0
            b0, c0 = i, c
        elif c > c1:
            b1, c1 = i, c
    m = 3
    for i in range(n):
        if i == b0 or i == b1:
            continue
        for j in range(n):
            if j != i and j != b0 and j != b1 and J[i, j] != 0.0:
                return
        bord[m] = i
        m += 1
    bord[1] = b0
    bord[2] = b1
    bord[0] = 1


@_jit_inline
def _schur_factor(J, sigma, bord, dinv):
    """The 2 x 2 Schur complement S = G_BB - G_BN D^-1 G_NB of a bordered-diagonal G = sigma I - J
    (border B = bord[1:3], D = the diagonal of the others), read from J; dinv[i] = 1 / G[i, i] of the
    others. Returns S^-1."""
    n = J.shape[0]
    b0 = bord[1]
    b1 = bord[2]
    a00 = sigma - J[b0, b0]
    a01 = -J[b0, b1]
    a10 = -J[b1, b0]
    a11 = sigma - J[b1, b1]
    for k in range(3, n + 1):
        i = bord[k]
        di = 1.0 / (sigma - J[i, i])
        dinv[i] = di
        g0 = J[b0, i] * di
        g1 = J[b1, i] * di
        a00 -= g0 * J[i, b0]
        a01 -= g0 * J[i, b1]
        a10 -= g1 * J[i, b0]
        a11 -= g1 * J[i, b1]
    rdet = 1.0 / (a00 * a11 - a01 * a10)
    return a11 * rdet, -a01 * rdet, -a10 * rdet, a00 * rdet


@_jit_inline
def _schur_solve(J, bord, dinv, s00, s01, s10, s11, b, out):
    """out = G^-1 b for a bordered-diagonal G = sigma I - J factorised by ``_schur_factor`` (S^-1 = s..)."""
    n = J.shape[0]
    b0 = bord[1]
    b1 = bord[2]
    r0 = b[b0]
    r1 = b[b1]
    for k in range(3, n + 1):
        i = bord[k]
        y = b[i] * dinv[i]
        out[i] = y
        r0 += J[b0, i] * y
        r1 += J[b1, i] * y
    k0 = s00 * r0 + s01 * r1
    k1 = s10 * r0 + s11 * r1
    out[b0] = k0
    out[b1] = k1
    for k in range(3, n + 1):
        i = bord[k]
        out[i] += dinv[i] * (J[i, b0] * k0 + J[i, b1] * k1)


@_jit_inline
def _spectral_radius(J, bord):
    """An estimate of max |lambda(J)| for the switching test: for a bordered-diagonal J (``_find_border``)
    the larger of the border's 2 x 2 block's eigenvalue moduli and the other states' diagonal entries
    (their coupling through the border moves the eigenvalues little when the modes are apart, as the rod
    mode and the RC / Maxwell ones are); else the infinity norm of J (an upper bound)."""
    n = J.shape[0]
    if bord[0] == 1:
        b0 = bord[1]
        b1 = bord[2]
        a = J[b0, b0]
        b = J[b0, b1]
        c = J[b1, b0]
        d = J[b1, b1]
        half = 0.5 * (a + d)
        disc = half * half - (a * d - b * c)
        if disc >= 0.0:
            r = math.sqrt(disc)
            rho = max(abs(half + r), abs(half - r))
        else:
            rho = math.sqrt(half * half - disc)  # |lambda|^2 = det for a complex pair
        for k in range(3, n + 1):
            i = bord[k]
            rho = max(rho, abs(J[i, i]))
        return rho
    rho = 0.0
    for i in range(n):
        r = 0.0
        for j in range(n):
            r += abs(J[i, j])
        rho = max(rho, r)
    return rho


@_jit_inline
def _invert_inplace(M, piv):
    """M <- M^-1 by Gauss-Jordan elimination with partial pivoting, in place (the row swaps are
    undone as column swaps of the inverse at the end); piv: int work [n]."""
    n = M.shape[0]
    for col in range(n):
        piv[col] = pivot_rows(M, col, 0)
        d = 1.0 / M[col, col]
        M[col, col] = 1.0
        for j in range(n):
            M[col, j] *= d
        for r in range(n):
            if r != col:
                f = M[r, col]
                if f != 0.0:
                    M[r, col] = 0.0
                    for j in range(n):
                        M[r, j] -= f * M[col, j]
    for col in range(n - 1, -1, -1):  # row swaps of the input are column swaps of the inverse
        p = piv[col]
        if p != col:
            for r in range(n):
                tmp = M[r, col]
                M[r, col] = M[r, p]
                M[r, p] = tmp


@_jit_inline
def _hermite(x0, f0, x1, f1, h, theta, out):
    t2 = theta * theta
    t3 = t2 * theta
    h00 = 2 * t3 - 3 * t2 + 1
    h10 = t3 - 2 * t2 + theta
    h01 = -2 * t3 + 3 * t2
    h11 = t3 - t2
    for q in range(x0.shape[0]):
        out[q] = h00 * x0[q] + h10 * h * f0[q] + h01 * x1[q] + h11 * h * f1[q]


@_jit
def _dense_coefficients(H, K, D):
    """D[r] = d_r = sum_i H[r, i] k_i: the continuous extension's coefficients of the accepted step (stages
    K), once per step that has a sample (``_dense``). Compiled on its own, as ``_dense``: inlined into the
    loop, fastmath reordered the other methods' arithmetic there (a different last bit)."""
    for r in range(H.shape[0]):
        for q in range(D.shape[1]):
            acc = 0.0
            for i in range(H.shape[1]):
                acc += H[r, i] * K[i, q]
            D[r, q] = acc


@_jit
def _dense(D, x0, x1, theta, out):
    """A Rosenbrock method's continuous extension on the accepted step x0 -> x1 (D: ``_dense_coefficients``):
    x(theta) = (1 - theta) x0 + theta (x1 + (1 - theta) (d_0 + theta (d_1 + theta (...)))), the form of
    Hairer & Wanner's RODAS dense output."""
    m = D.shape[0]
    n = x0.shape[0]
    om = 1.0 - theta
    for q in range(n):
        inner = D[m - 1, q]
        for r in range(m - 2, -1, -1):
            inner = D[r, q] + theta * inner
        out[q] = om * x0[q] + theta * (x1[q] + om * inner)


@_jit
def integrate(kind, A, w, E, C, gamma, fsal, qexp, H, x0, P, F, bounds, U, t_out, Y, rtol, atol, h_first,
              ev_time, stats, x_final):
    """Integrate from x0 at bounds[0] over the segments [bounds[k], bounds[k+1]) with the input
    U[k] held; Y[j] = outputs at t_out[j] (sorted, within [bounds[0], bounds[-1]]); ev_time[k]
    = first time of event k (NaN if none); stats = (accepted, rejected, rhs calls, Jacobians,
    smallest h, largest h); H: the sampling (``dense_array``). Returns the number of rows written (all
    unless a fatal event)."""
    return _integrate(kind, A, w, E, C, gamma, fsal, qexp, H, kind, A, w, E, C, gamma, fsal, qexp, 1.0, False,
                      x0, P, F, bounds, U, t_out, Y, rtol, atol, h_first, ev_time, stats, x_final)


@_jit
def integrate_switching(kind, A, w, E, C, gamma, fsal, qexp, H, kind2, A2, w2, E2, C2, gamma2, fsal2, qexp2, tol2,
                        x0, P, F, bounds, U, t_out, Y, rtol, atol, h_first, ev_time, stats, x_final):
    """``integrate`` with two methods (``AdaptiveMethod.partner``): the Rosenbrock pair (kind, A, ...)
    where the step is stiffness-bound, the explicit pair (kind2, A2, ...; its tolerances times tol2)
    where h times the Jacobian's spectral radius is inside the explicit pair's region (SW_GO / SW_CAP).
    stats[ST_EXPLICIT] = the accepted explicit steps; H samples the Rosenbrock pair's steps (the explicit
    pair's: cubic Hermite)."""
    return _integrate(kind, A, w, E, C, gamma, fsal, qexp, H, kind2, A2, w2, E2, C2, gamma2, fsal2, qexp2, tol2,
                      True, x0, P, F, bounds, U, t_out, Y, rtol, atol, h_first, ev_time, stats, x_final)


@_jit
def _integrate(kind, A, w, E, C, gamma, fsal, qexp, H, kind2, A2, w2, E2, C2, gamma2, fsal2, qexp2, tol2, switching,
               x0, P, F, bounds, U, t_out, Y, rtol, atol, h_first, ev_time, stats, x_final):
    """The loop of ``integrate`` (switching False: the second method is never used) and of
    ``integrate_switching``: allocates its buffers and calls ``_integrate_loop``, compiled without the
    reference-counting runtime (with it, the arrays handed to the step, the Jacobian and the health
    check took atomic counts at every step)."""
    n = x0.shape[0]
    s = w.shape[0]
    return _integrate_loop(kind, A, w, E, C, gamma, fsal, qexp, H, kind2, A2, w2, E2, C2, gamma2, fsal2, qexp2, tol2,
                           switching, x0.copy(), P, F, bounds, U, t_out, Y, rtol, atol, h_first, ev_time, stats,
                           x_final, _workspace(n, max(s, w2.shape[0])), np.zeros((n, n)),
                           np.zeros(n + 1, dtype=np.int64), np.empty(n), np.zeros(health.HIST_SIZE),
                           np.zeros(health.N_EVENTS, dtype=np.int64), np.empty(n), np.empty(n), np.empty(n),
                           np.empty(n), np.empty(n), np.full(1, -1.0), np.empty(model.N_MH),
                           np.empty((max(H.shape[0], 1), n)), np.zeros(max(s, w2.shape[0])), np.zeros(n),
                           np.empty(2), np.empty((2, model.N_MB)), np.empty(n), np.empty(n))


@nb.njit(_nrt=False, **MODEL_JIT)
def _integrate_loop(kind, A, w, E, C, gamma, fsal, qexp, H, kind2, A2, w2, E2, C2, gamma2, fsal2, qexp2, tol2,
                    switching, x, P, F, bounds, U, t_out, Y, rtol, atol, h_first, ev_time, stats, x_final,
                    ws, J, bord, dinv, hist, flags, x_new, f_x, f_new, err, xo, held, mh, D, alpha, f_t, u_st, out_m,
                    dy, xq):
    """``_integrate``'s loop, in place on x (a copy of x0), in the buffers it allocated: ws
    (``integrators._workspace``), J [n, n], bord [n + 1] (``_find_border`` of J), dinv, hist, flags (the
    health check's), x_new ... xo [n], held [1] = -1 (the input held over each segment: no stage times),
    mh [N_MH] (the membranes at x, ``model.rhs_health``: the health check and the Jacobian read them),
    D (the continuous extension's d_r of the accepted step, ``_dense``), alpha [s] 0, f_t [n] 0, u_st [2],
    out_m, dy, xq (``model.outputs_buf``'s)."""
    n = x.shape[0]
    s = w.shape[0]
    K = ws[0]
    xs = ws[1]
    xp = ws[3]
    fp = ws[4]
    LU = ws[5]
    piv = ws[6]
    for k in range(ev_time.shape[0]):
        ev_time[k] = np.nan
    for k in range(stats.shape[0]):
        stats[k] = 0.0
    stats[ST_H_MIN] = 1e300
    j_out = 0
    n_out = t_out.shape[0]
    h = h_first
    h_seg0 = 1e300  # the step the previous segment's first step proposed (a segment starts at the input's jump)
    t_end = bounds[bounds.shape[0] - 1]
    expl = False  # switching: the explicit pair takes the steps
    rho = 0.0  # switching: the spectral radius of the last Jacobian (_spectral_radius)
    n_since_j = 0  # switching, explicit: accepted steps since that Jacobian
    for seg in range(bounds.shape[0] - 1):
        t = bounds[seg]
        t1 = bounds[seg + 1]
        if t1 - t <= 0.0:
            continue
        u = U[seg]
        model.rhs_health(x, u, P, F, f_x, mh)
        stats[ST_NFEV] += 1
        last_seg = seg == bounds.shape[0] - 2
        h_floor = H_MIN_REL * max(abs(t1), t1 - t, 1e-300)
        have_j = False
        have_mh = True  # mh holds the membranes at x (else f_x is an explicit pair's last stage)
        first_step = True
        h = min(h, h_seg0)
        n_since_j = SW_RHO_EVERY  # switching: the spectral radius again after the input's jump
        while True:
            if switching:  # which pair takes this attempt (no stage of either straddles the decision)
                if expl and n_since_j >= SW_RHO_EVERY:  # a fresh spectral radius along the explicit stretch
                    if have_mh:
                        stats[ST_NFEV] += model.jacobian_mh(x, u, P, F, f_x, mh, J, xp, fp)
                    else:
                        stats[ST_NFEV] += model.jacobian(x, u, P, F, f_x, J, xp, fp)
                    _find_border(J, bord)
                    stats[ST_NJEV] += 1
                    rho = _spectral_radius(J, bord)
                    n_since_j = 0
                if expl and h * rho > SW_CAP:  # the stiffness bounds the explicit step: back to Rosenbrock
                    expl = False
                    have_j = False
                    if not have_mh:
                        model.rhs_health(x, u, P, F, f_x, mh)
                        stats[ST_NFEV] += 1
                        have_mh = True
                if not expl:
                    if not have_j:
                        stats[ST_NFEV] += model.jacobian_mh(x, u, P, F, f_x, mh, J, xp, fp)
                        _find_border(J, bord)
                        stats[ST_NJEV] += 1
                        have_j = True
                        rho = _spectral_radius(J, bord)
                    if h * rho <= SW_GO:
                        expl = True
                        n_since_j = 0
                if expl:
                    h = min(h, SW_CAP / max(rho, 1e-300))
            remaining = t1 - t
            land = False
            if h >= remaining * (1.0 - 1e-12):
                h = remaining
                land = True
            if expl:
                stats[ST_NFEV] += _try_step(kind2, A2, w2, E2, C2, gamma2, fsal2, x, f_x, u, P, F, h, x_new, err, K,
                                            xs, J, LU, piv, xp, fp, held, t, alpha, alpha, f_t, u_st, bord, dinv)
                q_now, tol_now = qexp2, tol2
            else:
                if kind == MethodKind.ROSENBROCK_KPP and not have_j:
                    stats[ST_NFEV] += model.jacobian_mh(x, u, P, F, f_x, mh, J, xp, fp)
                    _find_border(J, bord)
                    stats[ST_NJEV] += 1
                    have_j = True
                stats[ST_NFEV] += _try_step(kind, A, w, E, C, gamma, fsal, x, f_x, u, P, F, h, x_new, err, K, xs, J,
                                            LU, piv, xp, fp, held, t, alpha, alpha, f_t, u_st, bord, dinv)
                q_now, tol_now = qexp, 1.0  # (x 1.0 is exact: the single methods' norm bit for bit)
            acc = 0.0
            for q in range(n):
                sc = tol_now * (atol[q] + rtol * max(abs(x[q]), abs(x_new[q])))
                acc += (err[q] / sc) ** 2
            en = math.sqrt(acc / n)
            if not (en <= 1.0):  # reject (a NaN error norm too)
                stats[ST_REJECTED] += 1
                if math.isfinite(en):
                    h *= max(0.2, 0.9 * en ** (-1.0 / q_now))
                else:
                    h *= 0.2
                if h < h_floor:
                    ev_time[health.EV_STEP_COLLAPSE] = t
                    for q in range(n):
                        x_final[q] = x[q]
                    return j_out
                continue
            # accepted
            seg_first = first_step
            first_step = False
            stats[ST_ACCEPTED] += 1
            stats[ST_H_MIN] = min(stats[ST_H_MIN], h)
            stats[ST_H_MAX] = max(stats[ST_H_MAX], h)
            t_new = t1 if land else t + h
            for k in range(flags.shape[0]):
                flags[k] = 0
            if expl:  # FSAL: the last stage is f(x_new)
                stats[ST_EXPLICIT] += 1
                n_since_j += 1
                for q in range(n):
                    f_new[q] = K[w2.shape[0] - 1, q]
                health.check_step(kind2, A2, w2, C2, gamma2, x, x_new, h, u, P, F, ws, J, True, hist, flags)
                have_mh = False
            elif fsal and kind == MethodKind.EXPLICIT_RK:  # the last stage is f(x_new) bit for bit (same terms)
                for q in range(n):
                    f_new[q] = K[s - 1, q]
                health.check_step(kind, A, w, C, gamma, x, x_new, h, u, P, F, ws, J, True, hist, flags)
            else:
                # the next step's first stage (and the Hermite end slope); its membranes give the health check
                model.rhs_health(x_new, u, P, F, f_new, mh)
                stats[ST_NFEV] += 1
                health.check_state(x_new, P, F, mh, flags)
                have_mh = True
            for k in range(health.N_EVENTS):
                if flags[k] and math.isnan(ev_time[k]):
                    ev_time[k] = t_new
            if flags[health.EV_NON_FINITE]:
                for q in range(n):
                    x_final[q] = x[q]
                return j_out
            final = land and last_seg
            dense = H.shape[0] > 0 and not expl  # the Rosenbrock step's own extension, else cubic Hermite
            have_d = False  # D holds this step's coefficients
            while j_out < n_out and (t_out[j_out] < t_new or (final and t_out[j_out] <= t_end * (1 + 1e-12))):
                theta = (t_out[j_out] - t) / h
                theta = min(max(theta, 0.0), 1.0)
                if dense:
                    if not have_d:
                        _dense_coefficients(H, K, D)
                        have_d = True
                    _dense(D, x, x_new, theta, xo)
                else:
                    _hermite(x, f_x, x_new, f_new, h, theta, xo)
                model.outputs_buf(xo, u, P, F, Y[j_out], out_m, dy, xq)
                j_out += 1
            for q in range(n):
                x[q] = x_new[q]
                f_x[q] = f_new[q]
            have_j = False
            t = t_new
            h *= min(5.0, max(0.2, 0.9 * max(en, 1e-10) ** (-1.0 / q_now)))
            if seg_first:  # the next segment starts from what this segment's first step proposed
                h_seg0 = h
            if land:
                break
    for q in range(n):
        x_final[q] = x[q]
    return j_out


@_jit
def fixed_steps(kind, A, w, E, C, gamma, fsal, qexp, x0, u, P, F, h, n_steps, err_out):
    """n_steps steps of size h without error control (the order tests); err_out = the last
    step's error estimate. Returns the final state."""
    n = x0.shape[0]
    ws = _workspace(n, w.shape[0])
    J = np.zeros((n, n))
    bord = np.zeros(n + 1, dtype=np.int64)  # _find_border of J
    dinv = np.empty(n)
    x = x0.copy()
    x_new = np.empty(n)
    f_x = np.empty(n)
    held = np.full(1, -1.0)
    alpha = np.zeros(w.shape[0])
    f_t = np.zeros(n)
    u_st = np.empty(2)
    for _ in range(n_steps):
        model.rhs(x, u, P, F, f_x)
        if kind == MethodKind.ROSENBROCK_KPP:
            model.jacobian(x, u, P, F, f_x, J, ws[3], ws[4])
            _find_border(J, bord)
        _try_step(kind, A, w, E, C, gamma, fsal, x, f_x, u, P, F, h, x_new, err_out, ws[0], ws[1], J, ws[5], ws[6],
                  ws[3], ws[4], held, 0.0, alpha, alpha, f_t, u_st, bord, dinv)
        for q in range(n):
            x[q] = x_new[q]
    return x


@_jit
def held_inputs(wp, times, U):
    """U[k] = the packed waveform wp at times[k] (``runs.segments``: the input held on each segment)."""
    for k in range(times.shape[0]):
        wave_value(wp, times[k], U[k])


# ------------------------------------------------------------------------------------ batch
@_jit_inline
def _next_break(wp, t, t_max):
    """The end of the held-input segment that starts at t: a square drive's next switching edge,
    a sine's next 1/(200 f) sub-interval end (as ``runs.segments``), capped at t_max."""
    kind = int(wp[0])
    if kind == KIND_CONSTANT:
        return t_max
    f = wp[2]
    best = t_max
    tiny = 1e-12 / f
    if kind == KIND_SQUARE:
        for k in range(2):
            dr = wp[3 + k]
            if dr <= 0.0 or dr >= 1.0:
                continue
            for off in (wp[5 + k], wp[5 + k] + dr):
                m = math.floor(t * f - off) + 1.0
                te = (m + off) / f
                while te <= t + tiny:
                    m += 1.0
                    te = (m + off) / f
                best = min(best, te)
        return best
    dt = 1.0 / (200.0 * f)
    m = math.floor(t / dt) + 1.0
    te = m * dt
    while te <= t + tiny:
        m += 1.0
        te = m * dt
    return min(best, te)


@_jit
def cycle_metrics(kind, A, w, E, C, gamma, fsal, qexp, x0, P, F, wp, n_cycles, steps_per_cycle, rtol, atol, res,
                  alpha, gam_i):
    """kernels.BATCH_NAMES metrics of the last of n_cycles under wp, integrated adaptively and
    sampled by Hermite interpolation on the same grid of steps_per_cycle points per cycle as the
    fixed-step batch (trapezoids there). A square drive is integrated segment by segment between
    its switching edges (an input switch at a grid point closes the interval on its left limit).
    A sine drive is a smooth input: each stage sees it at its own time (``stage_times`` alpha,
    gam_i: t + alpha_i h, and h gamma_i df/dt for the Rosenbrock methods, df/dt by a forward
    difference in time), steps land on the half-wave's kinks (every half period), and the
    step is free between them -- not held at every grid point (the fixed batch's zero-order hold;
    a 1/(f spc) hold makes the step no longer than the grid, a coarser one puts current spikes
    into the peak current). In the sampled last cycle a step spans at most SAMPLE_STRIDE grid
    intervals (a cubic Hermite sample of a long Rosenbrock step misses the fast velocity
    transients that W_out = int c v^2 sums). res[R_STABLE] = 0 on a fatal event (then NaN metrics)."""
    n = x0.shape[0]
    _cycle_metrics_loop(kind, A, w, E, C, gamma, fsal, qexp, x0.copy(), P, F, wp, n_cycles, steps_per_cycle, rtol,
                        atol, res, alpha, gam_i, np.empty(kernels.N_ACC), _workspace(n, w.shape[0]), np.zeros((n, n)),
                        np.zeros(n + 1, dtype=np.int64), np.empty(n), np.zeros(health.HIST_SIZE),
                        np.zeros(health.N_EVENTS, dtype=np.int64), np.empty(n), np.empty(n), np.empty(n), np.empty(n),
                        np.empty(n), np.zeros(model.N_OUT), np.zeros(model.N_OUT), np.empty(2), np.zeros(2),
                        np.zeros(2), np.empty(2), np.zeros(n), np.full(1, -1.0))


@nb.njit(_nrt=False, **MODEL_JIT)
def _cycle_metrics_loop(kind, A, w, E, C, gamma, fsal, qexp, x, P, F, wp, n_cycles, steps_per_cycle, rtol, atol, res,
                        alpha, gam_i, metrics, ws, J, bord, dinv, hist, flags, x_new, f_x, f_new, err, xo, y, y_left,
                        u, u_prev, u_seg_prev, u_st, f_t, held):
    """``cycle_metrics``' loop, in place on x (a copy of x0), in the buffers it allocated: metrics [N_ACC] (the
    running state of kernels.metrics_sample), ws (``integrators._workspace``), J [n, n] 0, bord [n + 1]
    (``_find_border`` of J), dinv, hist, flags (the health check's), x_new ... xo [n], y, y_left [N_OUT] 0
    (cycle_observables fills the entries read), u [2], u_prev [2] 0, u_seg_prev [2] 0 (the previous segment's
    level: a square's edge's left limit), u_st [2], f_t [n] 0, held [1] = -1."""
    n = x.shape[0]
    s = w.shape[0]
    K = ws[0]
    xs = ws[1]
    xp = ws[3]
    fp = ws[4]
    LU = ws[5]
    piv = ws[6]
    f = wp[2]
    hg = 1.0 / (f * steps_per_cycle)
    first = (n_cycles - 1) * steps_per_cycle
    total = n_cycles * steps_per_cycle
    t_end = total * hg
    kernels.metrics_start(res, metrics)
    sine = int(wp[0]) == KIND_SINE_HALF or int(wp[0]) == KIND_SINE_OFFSET
    dt_ft = 1e-6 / f  # the forward difference of the input in time
    j_grid = first
    h = min(1e-4, hg)
    t = 0.0
    seg_start = True
    t_first = first * hg
    while t < t_end:
        if sine:  # a smooth input: only the half-wave's kinks (every half period) are segment ends
            t1 = t_end
            if int(wp[0]) == KIND_SINE_HALF:
                t1 = min(t_end, (math.floor(2.0 * f * t + 1e-9) + 1.0) / (2.0 * f))
        else:
            t1 = _next_break(wp, t, t_end)
        if t >= t_first - 1e-9 * hg:  # the sampled cycle: land every SAMPLE_STRIDE grid points (Hermite between)
            t1 = min(t1, (math.floor(t / (SAMPLE_STRIDE * hg) + 1e-9) + 1.0) * SAMPLE_STRIDE * hg)
        elif t1 > t_first:
            t1 = t_first
        wave_value(wp, t if sine else 0.5 * (t + t1), u)  # square: the level between its edges
        model.rhs(x, u, P, F, f_x)
        h_floor = H_MIN_REL * max(t1, 1e-300)
        have_j = False
        seg_start = True
        while True:
            remaining = t1 - t
            land = False
            if h >= remaining * (1.0 - 1e-12):
                h = remaining
                land = True
            if kind == MethodKind.ROSENBROCK_KPP and not have_j:
                model.jacobian(x, u, P, F, f_x, J, xp, fp)
                _find_border(J, bord)
                if sine:  # df/dt at (t, x): the input's rate through the vector field
                    wave_value(wp, t + dt_ft, u_st)
                    model.rhs(x, u_st, P, F, f_t)
                    for q in range(n):
                        f_t[q] = (f_t[q] - f_x[q]) / dt_ft
                have_j = True
            _try_step(kind, A, w, E, C, gamma, fsal, x, f_x, u, P, F, h, x_new, err, K, xs, J, LU, piv, xp, fp,
                      wp if sine else held, t, alpha, gam_i, f_t, u_st, bord, dinv)
            acc = 0.0
            for q in range(n):
                sc = atol[q] + rtol * max(abs(x[q]), abs(x_new[q]))
                acc += (err[q] / sc) ** 2
            en = math.sqrt(acc / n)
            if not (en <= 1.0):
                h *= max(0.2, 0.9 * en ** (-1.0 / qexp)) if math.isfinite(en) else 0.2
                if h < h_floor:
                    for k in range(res.shape[0]):
                        res[k] = np.nan
                    res[kernels.R_STABLE] = 0.0
                    return
                continue
            t_new = t1 if land else t + h
            u_prev[0] = u[0]  # the input over the step start (the left limit of a square's edge)
            u_prev[1] = u[1]
            if sine:
                wave_value(wp, t_new, u)  # the input at the step end: f(x+) is the next step's f(x)
            if fsal and kind == MethodKind.EXPLICIT_RK and not sine:
                for q in range(n):
                    f_new[q] = K[s - 1, q]
            else:
                model.rhs(x_new, u, P, F, f_new)
            for k in range(flags.shape[0]):
                flags[k] = 0
            health.check_step(kind, A, w, C, gamma, x, x_new, h, u, P, F, ws, J, True, hist, flags)
            if flags[health.EV_NON_FINITE]:
                for k in range(res.shape[0]):
                    res[k] = np.nan
                res[kernels.R_STABLE] = 0.0
                return
            final = land and t1 >= t_end
            while j_grid <= total:
                tg = j_grid * hg
                if not (tg < t_new or (final and j_grid == total)):
                    break
                theta = min(max((tg - t) / h, 0.0), 1.0)
                _hermite(x, f_x, x_new, f_new, h, theta, xo)
                ug = u
                if sine:
                    wave_value(wp, tg, u_st)
                    ug = u_st
                else:
                    ug = u_prev  # the square's level over this step
                # a square's edge at a segment start: the interval ends on its left limit
                edge = (not sine and seg_start and theta == 0.0
                        and (ug[0] != u_seg_prev[0] or ug[1] != u_seg_prev[1]))
                kernels.metrics_sample(xo, ug, P, F, y, res, metrics, j_grid > first, hg, edge, u_seg_prev, y_left,
                                       False)
                j_grid += 1
            seg_start = False
            for q in range(n):
                x[q] = x_new[q]
                f_x[q] = f_new[q]
            have_j = False
            t = t_new
            h *= min(5.0, max(0.2, 0.9 * max(en, 1e-10) ** (-1.0 / qexp)))
            if land:
                break
        u_seg_prev[0] = u_prev[0]
        u_seg_prev[1] = u_prev[1]
    kernels.metrics_finish(res, metrics, 1.0)


@nb.njit(cache=True, parallel=True, error_model="numpy")
def run_batch(kind, A, w, E, C, gamma, fsal, qexp, X0, PP, F, WP, n_cycles, steps_per_cycle, rtol, ATOL, RES,
              alpha, gam_i):
    """RES[j] = last-cycle metrics (kernels.BATCH_NAMES) of scenario j, adaptive (alpha, gam_i:
    ``stage_times`` of the method)."""
    for j in nb.prange(PP.shape[0]):
        cycle_metrics(kind, A, w, E, C, gamma, fsal, qexp, X0[j], PP[j], F, WP[j], n_cycles, steps_per_cycle, rtol,
                      ATOL, RES[j], alpha, gam_i)
