"""Measurement models of the filter: per-beam scalar DVL updates and the attitude channel (numba).

Error state x = [phi (3), dv (3), dba (3), dbg (3)] with true = estimate (+) error:
    C_nb = (I + [phi x]) C_nb_hat,  v_n = v_hat + dv,  b_a = ba_hat + dba,  b_g = bg_hat + dbg
(+ dw_h (2), the horizontal frame-rate error, in the leveling mode only; no measurement sees it
directly, so its Jacobian columns are 0 here).
Beam i:  y_i = a_i . (C_bn v_n + w_b x l) + b + n,  a_i = (1 + s) R b_i  (a row of A = (1 + s) H R^T),
    dy_i / dx = a_i [C_bn [v x],  C_bn,  0,  [l x]]     (w_b = gyro - b_g - C_bn w_ie).
Attitude channel: (roll, pitch, yaw) = Euler(C_nb) + n, d euler / d phi = M^-1 (rows below).
Each update is scalar and sequential; the error estimate x accumulates over one ping and is fed back
into the nominal state (``inject``) once the ping is done.
"""

from __future__ import annotations

import numba
import numpy as np

from .strapdown import State, euler_from_dcm, mm, rotate_left

# Columns of the per-ping output row written by the kernel (ekf.py unpacks them).
V, COV, INNOV, NIS, BA, BG, EUL, GATED = 0, 3, 12, 16, 20, 23, 26, 29
OUT_WIDTH = 33


@numba.njit(cache=True)
def dvl_velocity(st: State, omega: np.ndarray, lever: np.ndarray) -> None:
    """st.vb <- C_bn v + omega x l (the velocity at the DVL, body axes), st.J <- its Jacobian (3, 12)."""
    C, v = st.C, st.v
    wxl = (
        omega[1] * lever[2] - omega[2] * lever[1],
        omega[2] * lever[0] - omega[0] * lever[2],
        omega[0] * lever[1] - omega[1] * lever[0],
    )
    for i in range(3):
        st.vb[i] = C[0, i] * v[0] + C[1, i] * v[1] + C[2, i] * v[2] + wxl[i]
        # row i of C_bn [v x], [v x] = [[0, -v2, v1], [v2, 0, -v0], [-v1, v0, 0]]
        st.J[i, 0] = C[1, i] * v[2] - C[2, i] * v[1]
        st.J[i, 1] = C[2, i] * v[0] - C[0, i] * v[2]
        st.J[i, 2] = C[0, i] * v[1] - C[1, i] * v[0]
        for j in range(3):
            st.J[i, 3 + j] = C[j, i]
            st.J[i, 6 + j] = 0.0
    # d(w x l)/d(dbg) = [l x] (w = w_hat - dbg)
    st.J[0, 9], st.J[0, 10], st.J[0, 11] = 0.0, -lever[2], lever[1]
    st.J[1, 9], st.J[1, 10], st.J[1, 11] = lever[2], 0.0, -lever[0]
    st.J[2, 9], st.J[2, 10], st.J[2, 11] = -lever[1], lever[0], 0.0
    st.J[:, 12:] = 0.0


@numba.njit(cache=True)
def scalar_update(st: State, resid: float, r: float, gate: float) -> tuple:
    """One scalar Kalman update with the row st.h; ``resid`` = measured - predicted at the nominal
    state. Returns (innovation, its variance S, applied). With gate > 0 an update whose NIS exceeds
    it is skipped (the innovation is still reported)."""
    x, h, P, ph = st.x, st.h, st.P, st.ph  # locals: numba re-reads a namedtuple field at every use
    n = x.shape[0]
    nu, s = resid, r
    for i in range(n):
        nu -= h[i] * x[i]
        acc = 0.0
        for j in range(n):
            acc += P[i, j] * h[j]
        ph[i] = acc
        s += h[i] * acc
    if gate > 0.0 and nu * nu / s > gate:
        return nu, s, False
    for i in range(n):
        x[i] += ph[i] * (nu / s)
        for j in range(n):
            P[i, j] -= ph[i] * ph[j] / s
    return nu, s, True


@numba.njit(cache=True)
def wrap(a: float) -> float:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


@numba.njit(cache=True)
def attitude_rows(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """M^-1 (3, 3): d (roll, pitch, yaw) / d phi. phi = M [d roll, d pitch, d yaw] with M's columns
    the nav-frame axes of the three rotations: [cy cp, sy cp, -sp], [-sy, cy, 0], [0, 0, 1]."""
    cy, sy, cp, tp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.tan(pitch)
    return np.array([[cy / cp, sy / cp, 0.0], [-sy, cy, 0.0], [cy * tp, sy * tp, 1.0]])


@numba.njit(cache=True)
def attitude_update(st: State, meas: np.ndarray, var: np.ndarray) -> None:
    """Three scalar updates from a measured (roll, pitch, yaw) [rad] with variances ``var``."""
    roll, pitch, yaw = euler_from_dcm(st.C)
    rows = attitude_rows(roll, pitch, yaw)
    hat = (roll, pitch, yaw)
    h = st.h
    for k in range(3):
        h[:] = 0.0
        for j in range(3):
            h[j] = rows[k, j]
        scalar_update(st, wrap(meas[k] - hat[k]), var[k], 0.0)


@numba.njit(cache=True)
def ned_offset(frame: float) -> int:
    """Where the NED pseudo-error states start after n_nav: frame 0 "beam" (4 per-beam states, no NED),
    1 "ned" (2 NED states only), 2 "both" (4 per-beam states, then the 2 NED)."""
    return 0 if frame == 1.0 else 4


@numba.njit(cache=True)
def restart_pseudo_errors(
    st: State, bias: np.ndarray, tau: np.ndarray, n_nav: int, A: np.ndarray, frame: float
) -> None:
    """The error of beam i's pseudo-measurements restarts (estimate 0, variance bias[i], no correlation,
    correlation time tau[i]) where bias[i] is finite: at the first pseudo ping of an outage
    (inputs.pseudo_restarts). With ``frame`` ned / both the error also has (or is) one horizontal NED
    velocity d shared by the pseudo beams (y_i = ... + A_i C^T d: a current the memoryless network cannot
    see, which turns with the vehicle in the beams' frame), prior variance per axis the mean of
    bias[i] / |A_i horizontal|^2 (a velocity that alone would explain the beams' MSE)."""
    prior, n, t = 0.0, 0, np.inf
    for i in range(4):
        if np.isnan(bias[i]):
            continue
        n += 1
        t = tau[i]
        prior += bias[i] / (A[i, 0] ** 2 + A[i, 1] ** 2)
        if frame != 1.0:
            _restart_state(st, n_nav + i, i, bias[i], tau[i])
    if n > 0 and frame != 0.0:
        o = ned_offset(frame)
        for k in range(2):
            _restart_state(st, n_nav + o + k, o + k, prior / n, t)


@numba.njit(cache=True)
def _restart_state(st: State, j: int, k: int, var: float, tau: float) -> None:
    st.pq[k] = var
    st.ptau[k] = tau
    st.P[j, :] = 0.0
    st.P[:, j] = 0.0
    st.P[j, j] = var
    st.x[j] = 0.0
    st.pb[k] = 0.0


@numba.njit(cache=True)
def beam_updates(
    st: State, beams: np.ndarray, var: np.ndarray, A: np.ndarray, err: np.ndarray, n_nav: int, out: np.ndarray
) -> int:
    """Scalar updates of the present (finite) beams of one ping; st.vb / st.J must be current.
    err = [beam bias, beam noise variance, gate]; var (4,): NaN for a measured beam (variance err[1]),
    else the variance of a pseudo-measurement (a regressed beam, which holds the bias like a measured
    one, plus its constant error state when the state has them). Writes innovation, NIS and gated flags
    to ``out``."""
    n = 0
    h, J, vb = st.h, st.J, st.vb
    augmented = st.x.shape[0] > n_nav
    for i in range(4):
        y = beams[i]
        if np.isnan(y):
            continue
        r = err[1] if np.isnan(var[i]) else var[i]
        for k in range(h.shape[0]):
            h[k] = A[i, 0] * J[0, k] + A[i, 1] * J[1, k] + A[i, 2] * J[2, k]
        y_hat = A[i, 0] * vb[0] + A[i, 1] * vb[1] + A[i, 2] * vb[2] + err[0]
        if augmented and not np.isnan(var[i]) and err[3] != 1.0:  # y = H v + b + e_i + n: its own error e_i
            h[n_nav + i] = 1.0
            y_hat += st.pb[i]
        if augmented and not np.isnan(var[i]) and err[3] != 0.0:  # + A_i C^T d: the NED error d
            o = ned_offset(err[3])
            for k in range(2):
                g = A[i, 0] * st.C[k, 0] + A[i, 1] * st.C[k, 1] + A[i, 2] * st.C[k, 2]
                h[n_nav + o + k] = g
                y_hat += g * st.pb[o + k]
        nu, s, applied = scalar_update(st, y - y_hat, r, err[2])
        out[INNOV + i] = nu
        out[NIS + i] = nu * nu / s
        out[GATED + i] = 0.0 if applied else 1.0
        n += 1
    return n


@numba.njit(cache=True)
def inject(st: State, n_nav: int) -> None:
    """Feed the error estimate back into the nominal state and zero it (reset Jacobian taken as I)."""
    x, v, ba, bg = st.x, st.v, st.ba, st.bg
    rotate_left(st, x[0:3])
    for i in range(3):
        v[i] += x[3 + i]
        ba[i] += x[6 + i]
        bg[i] += x[9 + i]
    if n_nav > 12:  # the horizontal frame rate estimated in the leveling mode
        st.w[0] += x[12]
        st.w[1] += x[13]
    for i in range(x.shape[0] - n_nav):  # the pseudo-beams' errors
        st.pb[i] += x[n_nav + i]
    x[:] = 0.0


@numba.njit(cache=True)
def record(st: State, Rt: np.ndarray, out: np.ndarray) -> None:
    """Posterior outputs of one ping (st.vb / st.J current, x = 0): DVL-frame velocity and covariance,
    biases, Euler angles."""
    Q = st.Q2  # scratch outside cov_propagate: no allocation per ping
    Jd, JP, cov = Q[0:3], Q[3:6], Q[6:9, 0:3]
    mm(Rt, st.J, Jd)
    mm(Jd, st.P, JP)
    mm(JP, Jd.T, cov)
    for i in range(3):
        out[V + i] = Rt[i, 0] * st.vb[0] + Rt[i, 1] * st.vb[1] + Rt[i, 2] * st.vb[2]
        for j in range(3):
            out[COV + 3 * i + j] = cov[i, j]
    out[BA : BA + 3] = st.ba
    out[BG : BG + 3] = st.bg
    out[EUL], out[EUL + 1], out[EUL + 2] = euler_from_dcm(st.C)
