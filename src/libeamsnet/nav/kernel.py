"""The batched filter loop (numba): one IMU stream, S scenarios of beams, one state per scenario.

Scenarios run in parallel (prange) and never share a value, so a batch gives bit for bit the numbers
of each scenario run alone. Per scenario: from its initialisation ping on, the nominal state follows
every IMU increment; the covariance is propagated every ``cov_step`` seconds and at every ping with
the transition matrix of the mean attitude and specific force over that step; at each ping the
attitude channel and then each present beam give a scalar update.
"""

from __future__ import annotations

from collections import namedtuple

import numba
import numpy as np

from .measurements import attitude_update, beam_updates, dvl_velocity, inject, record, restart_pseudo_errors
from .strapdown import State, new_state, orthonormalize, step

# A (4, 3) = (1 + s) H R^T, Rt = R^T (body -> DVL), lever (3,), err = [beam bias, beam variance, gate],
# att_var (3,) attitude-channel variances [rad^2], w_ie (3,) the Earth rate compensated at the start
# (NED; the leveling mode estimates its horizontal part), g_n (3,),
# qd = [gyro, acc, acc-bias walk, gyro-bias walk] noise densities, cov_step [s], n_nav: the navigation error
# states (12, or 14 in the leveling mode); with pseudo-beam errors (bias_var) 4, 2 or 6 more follow them
# (per beam, a NED velocity, or both: err[3] = 0, 1, 2; Gauss-Markov, correlation time bias_tau).
Model = namedtuple("Model", "A Rt lever err att_var w_ie g_n qd cov_step n_nav")
# inc (M - 1, 7) [dt, theta, dv]; ping_k (N,) IMU sample at or before each ping, ping_a (N,) fraction
# of the next increment before the ping; att (N, 3) [rad]; att_ok (N,) use that attitude row.
Stream = namedtuple("Stream", "inc ping_k ping_a att att_ok")
# ping (S,) initialisation ping (-1: never), C (S, 3, 3), v (S, 3), P (S, n, n) at that ping.
Init = namedtuple("Init", "ping C v P")


@numba.njit(cache=True)
def skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


@numba.njit(cache=True)
def _mm3(Q: np.ndarray, a: tuple, b: tuple, o: tuple) -> None:
    """The 3 x 3 blocks of Q at corners a, b, o: Q[o] <- Q[a] @ Q[b] (indices, not views: no allocation)."""
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += Q[a[0] + i, a[1] + k] * Q[b[0] + k, b[1] + j]
            Q[o[0] + i, o[1] + j] = acc


# Corners of the 3 x 3 blocks in st.Q2 (scratch until the product) that Phi is made of.
CM, X_, W_, WW, WC, XW, XC = (0, 0), (0, 3), (0, 6), (3, 0), (3, 3), (3, 6), (6, 0)


@numba.njit(cache=True)
def _blocks(st: State, T: float) -> None:
    """Cm = mean C_nb, X = [f_n x], W = -[w x] and the products W W, W Cm, X W, X Cm into st.Q2 (the same
    arithmetic as the matrix expressions)."""
    acc, w, Q = st.acc, st.w, st.Q2
    for i in range(3):
        for j in range(3):
            Q[i, j] = acc[1 + 3 * i + j] / T
    f0, f1, f2 = acc[10] / T, acc[11] / T, acc[12] / T
    Q[0, 3], Q[0, 4], Q[0, 5] = 0.0, -f2, f1
    Q[1, 3], Q[1, 4], Q[1, 5] = f2, 0.0, -f0
    Q[2, 3], Q[2, 4], Q[2, 5] = -f1, f0, 0.0
    Q[0, 6], Q[0, 7], Q[0, 8] = -0.0, w[2], -w[1]  # -skew(w), signed zeros included
    Q[1, 6], Q[1, 7], Q[1, 8] = -w[2], -0.0, w[0]
    Q[2, 6], Q[2, 7], Q[2, 8] = w[1], -w[0], -0.0
    _mm3(Q, W_, W_, WW)
    _mm3(Q, W_, CM, WC)
    _mm3(Q, X_, W_, XW)
    _mm3(Q, X_, CM, XC)


@numba.njit(cache=True)
def phi_pattern(st: State, n_nav: int) -> None:
    """Once per scenario: st.Phi <- I and st.nz <- per row the columns ``transition`` writes (the rest of
    Phi stays I and zero)."""
    Phi, nz, n = st.Phi, st.nz, st.P.shape[0]
    Phi[:] = 0.0
    for i in range(n):
        Phi[i, i] = 1.0
        c = 0
        for k in range(n):
            nav = i < 6 and k < n_nav  # rows of phi and dv, navigation columns
            if k == i or (nav and (k < 3 or k >= 9 or (i >= 3 and 6 <= k < 9))):
                nz[i, 1 + c] = k
                c += 1
        nz[i, 0] = c


@numba.njit(cache=True)
def transition(st: State, n_nav: int, T: float) -> None:
    """st.Phi <- I + F T + (F T)^2 / 2 over the step T (cov_propagate); only its first six rows change."""
    _blocks(st, T)
    Q, Phi = st.Q2, st.Phi
    T2 = 0.5 * T * T
    for i in range(3):
        for j in range(3):
            Phi[i, j] = (1.0 if i == j else 0.0) + (Q[i, 6 + j] * T + Q[3 + i, j] * T2)  # W, W W
            Phi[i, 9 + j] = -Q[i, j] * T - Q[3 + i, 3 + j] * T2  # Cm, W Cm
            Phi[3 + i, j] = -Q[i, 3 + j] * T - Q[3 + i, 6 + j] * T2  # X, X W
            Phi[3 + i, 6 + j] = -Q[i, j] * T  # Cm
            Phi[3 + i, 9 + j] = Q[6 + i, j] * T2  # X Cm
    if n_nav > 12:  # phi' = ... - w_h: the columns of -E, E = I[:, :2]
        for i in range(3):
            for j in range(2):
                Phi[i, 12 + j] = -Q[i, 6 + j] * T2  # W
                Phi[3 + i, 12 + j] = Q[i, 3 + j] * T2  # X
        Phi[0, 12] -= T
        Phi[1, 13] -= T


# Phi is mostly identity and zeros (54 of its 144 navigation entries can be non-zero): the two products
# skip the structural zeros. Each sum still runs over k in ascending order, and adding an exact zero
# changes nothing, so the result is bit for bit that of the dense product (for a finite P).
@numba.njit(cache=True)
def phi_left(Phi: np.ndarray, nz: np.ndarray, b: np.ndarray, out: np.ndarray, rows: int) -> None:
    """out[:rows] <- Phi[:rows] @ b (each out[i, j] summed over k in order; j innermost: independent sums)."""
    m = b.shape[1]
    for i in range(rows):
        for j in range(m):
            out[i, j] = 0.0
        for t in range(nz[i, 0]):
            k = nz[i, 1 + t]
            c = Phi[i, k]
            for j in range(m):
                out[i, j] += c * b[k, j]


@numba.njit(cache=True)
def transpose_into(src: np.ndarray, dst: np.ndarray) -> None:
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dst[j, i] = src[i, j]


@numba.njit(cache=True)
def decay_rows(P: np.ndarray, out: np.ndarray, ptau: np.ndarray, a: int, T: float) -> None:
    """out[a + i] <- P[a + i] exp(-T / ptau[i]): the pseudo-beam errors are Gauss-Markov, diagonal rows of
    Phi (1 for a constant), so their rows are scaled, not multiplied."""
    for i in range(P.shape[0] - a):
        f = np.exp(-T / ptau[i])
        for j in range(P.shape[1]):
            out[a + i, j] = P[a + i, j] * f


@numba.njit(cache=True)
def cov_propagate(st: State, m: Model) -> None:
    """P <- Phi P Phi^T + Q T over the accumulated step T, Phi = I + F T + (F T)^2 / 2 with
    F = [[-[w x], 0, 0, -C, -E], [-[f_n x], 0, -C, 0, 0], 0, 0, 0] at the step's mean C_nb and f_n
    (E: the horizontal frame-rate error, leveling mode only)."""
    acc, P, Q2, Phi, nz = st.acc, st.P, st.Q2, st.Phi, st.nz
    T = acc[0]
    if T <= 0.0:
        return
    transition(st, m.n_nav, T)
    n, a = P.shape[0], m.n_nav
    # P Phi^T = (Phi (Phi P)^T)^T: both products from the left, j innermost (independent sums; the right
    # product's column walk is 2.5x slower)
    phi_left(Phi, nz, P, Q2, a)
    decay_rows(P, Q2, st.ptau, a, T)
    transpose_into(Q2, P)
    phi_left(Phi, nz, P, Q2, a)
    decay_rows(P, Q2, st.ptau, a, T)
    transpose_into(Q2, P)
    for i in range(n - a):
        f = np.exp(-T / st.ptau[i])
        P[a + i, a + i] += st.pq[i] * (1.0 - f * f)  # keeps the stationary variance pq
        st.pb[i] *= f  # the nominal error decays with it
    qd = m.qd
    for i in range(3):
        P[i, i] += qd[0] * T
        P[3 + i, 3 + i] += qd[1] * T
        P[6 + i, 6 + i] += qd[2] * T
        P[9 + i, 9 + i] += qd[3] * T
    acc[:] = 0.0


@numba.njit(cache=True)
def body_rate(st: State, stream: Stream, m: Model, p: int) -> np.ndarray:
    """Bias-corrected body rate w.r.t. the nav frame over the increment that holds ping p."""
    j = min(stream.ping_k[p], stream.inc.shape[0] - 1)
    inc, C, w = stream.inc[j], st.C, st.w
    out = np.empty(3)
    for i in range(3):
        out[i] = inc[1 + i] / inc[0] - st.bg[i] - (C[0, i] * w[0] + C[1, i] * w[1] + C[2, i] * w[2])
    return out


@numba.njit(cache=True)
def symmetrize(P: np.ndarray) -> None:
    """P <- (P + P^T) / 2 in place (the same numbers as the array expression, without its temporaries)."""
    for i in range(P.shape[0]):
        for j in range(i, P.shape[0]):
            P[i, j] = P[j, i] = 0.5 * (P[i, j] + P[j, i])


@numba.njit(cache=True)
def ping_update(
    st: State,
    stream: Stream,
    m: Model,
    beams: np.ndarray,
    var: np.ndarray,
    bias: np.ndarray,
    tau: np.ndarray,
    p: int,
    out: np.ndarray,
) -> None:
    """Everything that happens at ping p: propagate P, attitude update, beam updates, feed back, record.
    ``bias`` (4,): the prior variance that restarts a pseudo-beam's error (NaN: no restart), ``tau`` (4,)
    its correlation time there [s] (inf: constant)."""
    cov_propagate(st, m)
    if stream.att_ok[p]:
        attitude_update(st, stream.att[p], m.att_var)
    if st.x.shape[0] > m.n_nav:
        restart_pseudo_errors(st, bias, tau, m.n_nav, m.A, m.err[3])
    omega = body_rate(st, stream, m, p)
    dvl_velocity(st, omega, m.lever)
    beam_updates(st, beams, var, m.A, m.err, m.n_nav, out)
    inject(st, m.n_nav)
    orthonormalize(st)
    symmetrize(st.P)
    dvl_velocity(st, body_rate(st, stream, m, p), m.lever)
    record(st, m.Rt, out)


@numba.njit(cache=True)
def run_one(
    stream: Stream,
    m: Model,
    beams: np.ndarray,
    var: np.ndarray,
    bias: np.ndarray,
    tau: np.ndarray,
    init: Init,
    s: int,
    out: np.ndarray,
) -> None:
    """Scenario s from its initialisation ping to the last ping; beams / var / bias / tau (N, 4) and ``out``
    (N, OUT_WIDTH) are its rows."""
    p = init.ping[s]
    st = new_state(init.C[s], init.v[s], init.P[s], m.w_ie)
    phi_pattern(st, m.n_nav)
    dvl_velocity(st, body_rate(st, stream, m, p), m.lever)
    record(st, m.Rt, out[p])  # the initial state (from these beams: no update with them again)
    inc, ping_k, ping_a, acc, g_n = stream.inc, stream.ping_k, stream.ping_a, st.acc, m.g_n
    n_pings, n_inc, cov_due = len(ping_k), inc.shape[0], m.cov_step * (1.0 - 1e-9)
    frac = ping_a[p]  # where the state stands inside increment ping_k[p]
    p += 1
    for j in range(ping_k[p - 1], n_inc):
        while p < n_pings and ping_k[p] == j:
            if ping_a[p] > frac:
                step(st, inc[j], ping_a[p] - frac, g_n)
                frac = ping_a[p]
            ping_update(st, stream, m, beams[p], var[p], bias[p], tau[p], p, out[p])
            p += 1
        if frac < 1.0:
            step(st, inc[j], 1.0 - frac, g_n)
        frac = 0.0
        if acc[0] >= cov_due:
            cov_propagate(st, m)
    while p < n_pings:  # pings on the last IMU sample
        ping_update(st, stream, m, beams[p], var[p], bias[p], tau[p], p, out[p])
        p += 1


@numba.njit(cache=True, parallel=True)
def run_all(
    stream: Stream,
    m: Model,
    beams: np.ndarray,
    var: np.ndarray,
    bias: np.ndarray,
    tau: np.ndarray,
    init: Init,
    out: np.ndarray,
) -> None:
    """beams, var, bias, tau (S, N, 4) (var NaN: a measured beam; bias NaN: no restart of a pseudo-beam
    error; tau: its correlation time where it restarts, inf: constant),
    out (S, N, OUT_WIDTH) pre-filled with NaN (and 0 for the gated flags)."""
    for s in numba.prange(beams.shape[0]):
        if init.ping[s] >= 0:
            run_one(stream, m, beams[s], var[s], bias[s], tau[s], init, s, out[s])
