"""Nominal-state strapdown mechanisation (flat Earth, NED, Earth rate removed from the gyros).

The IMU readings become attitude / velocity increments once per mission with pyins (coning and
sculling corrections, rotation during the sample), shared by every scenario; the per-sample update
    C_nb <- C_nb exp([theta - (b_g + C_bn w_ie) dt] x),   v_n <- v_n + C_nb (dv - b_a dt) + g_n dt
runs in numba. Coriolis and transport rate are neglected (docs/ekf.md gives the numbers).
"""

from __future__ import annotations

from collections import namedtuple

import numba
import numpy as np
import pandas as pd
from pyins import strapdown as pyins_strapdown
from pyins.util import ACCEL_COLS, GYRO_COLS

EARTH_RATE = 7.292115e-5  # rad/s (WGS84; the simulator uses the same value)

# The filter state of one scenario. Arrays, so the numba kernels update them in place:
#   C (3, 3) C_nb, v (3,) NED velocity, ba / bg (3,) bias estimates, w (3,) the nav-frame rate taken out
#   of the gyros (Earth rate), P (n, n), x (n,) error estimate [attitude, velocity, acc bias, gyro bias
#   (, horizontal frame-rate error: n = 14, leveling only)], acc (13,) sums over the current covariance
#   step: [dt, C_nb dt (9), C_nb dv (3)]; pb (6,) the estimated errors of the pseudo-measurements (hybrid
#   with ekf.run_filter(bias_var=...): up to 6 more error states after the others, per beam and/or a NED
#   velocity), first-order Gauss-Markov processes of stationary variance pq (6,) and correlation time
#   ptau (6,) [s] (inf: a constant),
#   both set when the error restarts; the rest is scratch space (no allocation in the 100 Hz loop), nz (n, n + 1)
#   among it: per row of Phi the count and the columns of its non-zero entries (kernel.cov_propagate).
State = namedtuple("State", "C v ba bg w P x acc R tmp th dv h ph J vb Phi Q2 pb pq ptau nz")


def increments(imu: np.ndarray, imu_time: np.ndarray) -> np.ndarray:
    """(M - 1, 7) rows [dt, theta (3), dv (3)] from the (M, 6) readings [acc, gyro] (rate sensors)."""
    frame = pd.DataFrame(np.hstack([imu[:, 3:6], imu[:, 0:3]]), index=imu_time, columns=GYRO_COLS + ACCEL_COLS)
    return np.ascontiguousarray(pyins_strapdown.compute_increments_from_imu(frame, "rate").to_numpy())


def earth_rate_n(latitude_deg: float, horizontal: bool = True) -> np.ndarray:
    """Earth rate in NED [rad/s]; ``horizontal=False`` keeps only the (heading-free) vertical part."""
    lat = np.deg2rad(latitude_deg)
    return EARTH_RATE * np.array([np.cos(lat) if horizontal else 0.0, 0.0, -np.sin(lat)])


@numba.njit(cache=True)
def new_state(C0: np.ndarray, v0: np.ndarray, P0: np.ndarray, w0: np.ndarray) -> State:
    n = P0.shape[0]
    z3 = np.zeros(3)
    return State(
        C0.copy(),
        v0.copy(),
        z3.copy(),
        z3.copy(),
        w0.copy(),
        P0.copy(),
        np.zeros(n),
        np.zeros(13),
        np.zeros((3, 3)),
        np.zeros((3, 3)),
        z3.copy(),
        z3.copy(),
        np.zeros(n),
        np.zeros(n),
        np.zeros((3, n)),
        z3.copy(),
        np.zeros((n, n)),
        np.zeros((n, n)),
        np.zeros(6),
        np.zeros(6),
        np.full(6, np.inf),
        np.zeros((n, n + 1), dtype=np.int64),
    )


@numba.njit(cache=True)
def dcm_from_rotvec(rv: np.ndarray, out: np.ndarray) -> None:
    """Rodrigues' formula, with series for small angles (the usual case: < 1e-2 rad per sample)."""
    n2 = rv[0] * rv[0] + rv[1] * rv[1] + rv[2] * rv[2]
    if n2 > 1e-6:
        n = np.sqrt(n2)
        c, k1, k2 = np.cos(n), np.sin(n) / n, (1.0 - np.cos(n)) / n2
    else:
        c, k1, k2 = 1.0 - n2 / 2.0 + n2 * n2 / 24.0, 1.0 - n2 / 6.0 + n2 * n2 / 120.0, 0.5 - n2 / 24.0
    for i in range(3):
        for j in range(3):
            out[i, j] = k2 * rv[i] * rv[j]
        out[i, i] += c
    out[0, 1] -= k1 * rv[2]
    out[0, 2] += k1 * rv[1]
    out[1, 0] += k1 * rv[2]
    out[1, 2] -= k1 * rv[0]
    out[2, 0] -= k1 * rv[1]
    out[2, 1] += k1 * rv[0]


# Small dense products as loops: at these sizes (3..14) they run as fast as BLAS calls and numba
# compiles them several times faster than the ``@`` operator.
@numba.njit(cache=True)
def mm(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out <- a @ b (pass b.T for a @ b.T)."""
    for i in range(a.shape[0]):
        for j in range(b.shape[1]):
            acc = 0.0
            for k in range(a.shape[1]):
                acc += a[i, k] * b[k, j]
            out[i, j] = acc


@numba.njit(cache=True)
def rotate_left(st: State, rv: np.ndarray) -> None:
    """C <- exp([rv x]) C (the attitude correction: rv is the error estimate in the nav frame)."""
    dcm_from_rotvec(rv, st.R)
    mm(st.R, st.C, st.tmp)
    st.C[:] = st.tmp


@numba.njit(cache=True)
def orthonormalize(st: State) -> None:
    """One step of C <- C (3 I - C^T C) / 2: removes the rounding drift of many small products."""
    mm(st.C.T, st.C, st.R)  # C^T C
    for i in range(3):
        for j in range(3):
            st.R[i, j] = (1.5 if i == j else 0.0) - 0.5 * st.R[i, j]
    mm(st.C, st.R, st.tmp)
    st.C[:] = st.tmp


@numba.njit(cache=True)
def euler_from_dcm(C: np.ndarray) -> tuple:
    """ZYX roll, pitch, yaw [rad] of C_nb = Rz(yaw) Ry(pitch) Rx(roll) (physics.rotations.dcm's convention)."""
    pitch = -np.arcsin(min(1.0, max(-1.0, C[2, 0])))
    return np.arctan2(C[2, 1], C[2, 2]), pitch, np.arctan2(C[1, 0], C[0, 0])


@numba.njit(cache=True)
def step(st: State, inc: np.ndarray, frac: float, g_n: np.ndarray) -> None:
    """Advance the nominal state by ``frac`` (0..1] of the increment ``inc`` = [dt, theta, dv]."""
    # the State's arrays as locals: numba re-reads a namedtuple field at every use (~3x slower at 100 Hz)
    C, w_ie, th, dv, acc, v, bg, ba, R, tmp = st.C, st.w, st.th, st.dv, st.acc, st.v, st.bg, st.ba, st.R, st.tmp
    dt = inc[0] * frac
    for i in range(3):  # C_bn w_ie: the Earth rate seen in the body axes
        wb = C[0, i] * w_ie[0] + C[1, i] * w_ie[1] + C[2, i] * w_ie[2]
        th[i] = inc[1 + i] * frac - (bg[i] + wb) * dt
        dv[i] = inc[4 + i] * frac - ba[i] * dt
    acc[0] += dt
    for i in range(3):
        dvn = C[i, 0] * dv[0] + C[i, 1] * dv[1] + C[i, 2] * dv[2]
        v[i] += dvn + g_n[i] * dt
        acc[10 + i] += dvn
        for j in range(3):
            acc[1 + 3 * i + j] += C[i, j] * dt
    dcm_from_rotvec(th, R)
    mm(C, R, tmp)
    C[:] = tmp


def level(f_b: np.ndarray) -> tuple[float, float]:
    """Roll and pitch [rad] from a mean specific force (body) at rest or in steady motion: f = -C_bn g."""
    fx, fy, fz = f_b
    return float(np.arctan2(-fy, -fz)), float(np.arctan2(fx, np.hypot(fy, fz)))
