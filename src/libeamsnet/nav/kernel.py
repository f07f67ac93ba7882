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
from .strapdown import State, mm, new_state, orthonormalize, step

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
def cov_propagate(st: State, m: Model) -> None:
    """P <- Phi P Phi^T + Q T over the accumulated step T, Phi = I + F T + (F T)^2 / 2 with
    F = [[-[w x], 0, 0, -C, -E], [-[f_n x], 0, -C, 0, 0], 0, 0, 0] at the step's mean C_nb and f_n
    (E: the horizontal frame-rate error, leveling mode only)."""
    T = st.acc[0]
    if T <= 0.0:
        return
    n = st.P.shape[0]
    Cm = st.acc[1:10].reshape(3, 3) / T
    X = skew(st.acc[10:13] / T)
    W = -skew(st.w)
    WW, WC, XW, XC = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    mm(W, W, WW)
    mm(W, Cm, WC)
    mm(X, W, XW)
    mm(X, Cm, XC)
    T2 = 0.5 * T * T
    Phi = st.Phi
    Phi[:] = 0.0
    for i in range(n):
        Phi[i, i] = 1.0
    Phi[0:3, 0:3] += W * T + WW * T2
    Phi[0:3, 9:12] = -Cm * T - WC * T2
    Phi[3:6, 0:3] = -X * T - XW * T2
    Phi[3:6, 6:9] = -Cm * T
    Phi[3:6, 9:12] = XC * T2
    if m.n_nav > 12:  # phi' = ... - w_h: the columns of -E, E = I[:, :2]
        Phi[0:3, 12:14] = -W[:, :2] * T2
        Phi[0, 12] -= T
        Phi[1, 13] -= T
        Phi[3:6, 12:14] = X[:, :2] * T2
    a = m.n_nav
    if n > a:  # the pseudo-beam errors are Gauss-Markov: diagonal rows of Phi (decay f_i = exp(-T / tau_i),
        # 1 for a constant), so only the navigation block is multiplied and the rest scaled
        mm(Phi[:a, :a], st.P[:a, :], st.Q2[:a, :])
        for i in range(n - a):
            st.Q2[a + i, :] = st.P[a + i, :] * np.exp(-T / st.ptau[i])
        mm(st.Q2[:, :a], Phi[:a, :a].T, st.P[:, :a])
        for i in range(n - a):
            f = np.exp(-T / st.ptau[i])
            st.P[:, a + i] = st.Q2[:, a + i] * f
            st.P[a + i, a + i] += st.pq[i] * (1.0 - f * f)  # keeps the stationary variance pq
            st.pb[i] *= f  # the nominal error decays with it
    else:
        mm(Phi, st.P, st.Q2)
        mm(st.Q2, Phi.T, st.P)
    for i in range(3):
        st.P[i, i] += m.qd[0] * T
        st.P[3 + i, 3 + i] += m.qd[1] * T
        st.P[6 + i, 6 + i] += m.qd[2] * T
        st.P[9 + i, 9 + i] += m.qd[3] * T
    st.acc[:] = 0.0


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
def ping_update(st: State, stream: Stream, m: Model, beams: np.ndarray, var: np.ndarray, bias: np.ndarray,
                tau: np.ndarray, p: int, out: np.ndarray) -> None:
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
    st.P[:] = 0.5 * (st.P + st.P.T)
    dvl_velocity(st, body_rate(st, stream, m, p), m.lever)
    record(st, m.Rt, out)


@numba.njit(cache=True)
def run_one(stream: Stream, m: Model, beams: np.ndarray, var: np.ndarray, bias: np.ndarray, tau: np.ndarray,
            init: Init, s: int, out: np.ndarray) -> None:
    """Scenario s from its initialisation ping to the last ping; beams / var / bias / tau (N, 4) and ``out``
    (N, OUT_WIDTH) are its rows."""
    p = init.ping[s]
    st = new_state(init.C[s], init.v[s], init.P[s], m.w_ie)
    dvl_velocity(st, body_rate(st, stream, m, p), m.lever)
    record(st, m.Rt, out[p])  # the initial state (from these beams: no update with them again)
    n_pings, n_inc = len(stream.ping_k), stream.inc.shape[0]
    frac = stream.ping_a[p]  # where the state stands inside increment ping_k[p]
    p += 1
    for j in range(stream.ping_k[p - 1], n_inc):
        while p < n_pings and stream.ping_k[p] == j:
            if stream.ping_a[p] > frac:
                step(st, stream.inc[j], stream.ping_a[p] - frac, m.g_n)
                frac = stream.ping_a[p]
            ping_update(st, stream, m, beams[p], var[p], bias[p], tau[p], p, out[p])
            p += 1
        if frac < 1.0:
            step(st, stream.inc[j], 1.0 - frac, m.g_n)
        frac = 0.0
        if st.acc[0] >= m.cov_step * (1.0 - 1e-9):
            cov_propagate(st, m)
    while p < n_pings:  # pings on the last IMU sample
        ping_update(st, stream, m, beams[p], var[p], bias[p], tau[p], p, out[p])
        p += 1


@numba.njit(cache=True, parallel=True)
def run_all(stream: Stream, m: Model, beams: np.ndarray, var: np.ndarray, bias: np.ndarray, tau: np.ndarray,
            init: Init, out: np.ndarray) -> None:
    """beams, var, bias, tau (S, N, 4) (var NaN: a measured beam; bias NaN: no restart of a pseudo-beam
    error; tau: its correlation time where it restarts, inf: constant),
    out (S, N, OUT_WIDTH) pre-filled with NaN (and 0 for the gated flags)."""
    for s in numba.prange(beams.shape[0]):
        if init.ping[s] >= 0:
            run_one(stream, m, beams[s], var[s], bias[s], tau[s], init, s, out[s])
