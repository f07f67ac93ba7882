"""What the history of a mission says about the velocity during an outage: dead reckoning from the
last full DVL fixes with the IMU since then (the inputs of the `history` network, models/history.py).

Per mission, u(j) = v_n(j) - S(t_j) at every ping j with four beams, where v_n is the LS-4 velocity
rotated to NED with the attitude channel and S(t) = sum (C_nb f_b + g) dt the velocity the IMU
integrates (C_nb between the attitude pings from the gyro, corrected to meet each next ping). Without
IMU errors u is constant; a constant accelerometer bias b (body axes) makes it u(t) = a - K(t) b with
K(t) = sum C_nb dt, a line in t only while the heading holds. Fitted to u over the ``lead_s`` before the fix ping k0 (the last full ping
before an outage; 6 unknowns a, b), it extrapolates the velocity to any later ping k:
v_n(k) = S(t_k) + a - K(t_k) b. Only pings at or before k0 enter the fit, so nothing after the fix
is used but the IMU up to t_k and the attitude channel at the pings up to k (no look-ahead).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..physics.beams import least_squares
from ..physics.rotations import dcm


@dataclass
class Mission:
    """One mission's pings and the IMU integral at them (all float64)."""

    time: np.ndarray  # (N,) ping times
    S: np.ndarray  # (N, 3) IMU velocity integral at the pings, NED
    K: np.ndarray  # (N, 3, 3) sum C_nb dt at the pings: what a body-frame accelerometer bias integrates to
    u: np.ndarray  # (N, 3) v_n - S at full pings, NaN elsewhere
    C_bn: np.ndarray  # (N, 3, 3) NED -> body at the pings
    omega: np.ndarray  # (N, 3) body rate at the pings


def _attitude_at_samples(imu, imu_time, ping_time, attitude) -> np.ndarray:
    """(M, 3, 3) C_nb at the IMU samples: from each attitude ping the gyro's rotation, corrected linearly
    in time to end at the next ping's attitude (the wave motion inside a second, which a linear
    interpolation of the 1-Hz attitude misses). A sample uses the pings around it only, so S at a ping
    needs nothing after it."""
    R_ping = Rotation.from_matrix(dcm(attitude[:, 0], attitude[:, 1], attitude[:, 2]))
    k = np.clip(np.searchsorted(ping_time, imu_time, side="right") - 1, 0, len(ping_time) - 1)
    start = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])  # each segment's first sample
    seg = np.repeat(np.arange(len(start)), np.diff(np.r_[start, len(k)]))
    offset = np.arange(len(k)) - start[seg]
    dt = np.diff(imu_time, append=imu_time[-1])
    quat = R_ping[k[start]].as_quat()[seg]  # offset 0: the segment's ping
    for o in range(1, offset.max() + 1):  # all segments' o-th samples at once
        j = np.flatnonzero(offset == o)
        quat[j] = (Rotation.from_quat(quat[j - 1]) * Rotation.from_rotvec(imu[j - 1, 3:6] * dt[j - 1, None])).as_quat()
    gyro = Rotation.from_quat(quat)
    last = np.r_[start[1:] - 1, len(k) - 1]
    end = gyro[last] * Rotation.from_rotvec(imu[last, 3:6] * dt[last, None])
    nxt = np.minimum(k[last] + 1, len(ping_time) - 1)
    delta = (end.inv() * R_ping[nxt]).as_rotvec() * (nxt > k[last])[:, None]  # body-frame miss at the next ping
    span = np.maximum(ping_time[nxt] - ping_time[k[last]], 1e-9)
    frac = np.clip((imu_time - ping_time[k]) / span[seg], 0.0, 1.0)
    return (gyro * Rotation.from_rotvec(delta[seg] * frac[:, None])).as_matrix()


def _imu_integral(imu, imu_time, ping_time, attitude, g: float) -> tuple[np.ndarray, np.ndarray]:
    """(S, K) at the pings: cumulative (C_nb f_b + g_n) dt and C_nb dt with C_nb at the IMU samples
    (_attitude_at_samples), up to the last IMU sample at or before each ping."""
    C = _attitude_at_samples(imu, imu_time, ping_time, attitude)
    a_n = np.einsum("mij,mj->mi", C, imu[:, 0:3]) + np.array([0.0, 0.0, g])
    dt = np.diff(imu_time, prepend=imu_time[0])
    at = np.clip(np.searchsorted(imu_time, ping_time, side="right") - 1, 0, len(imu_time) - 1)  # causal
    return np.cumsum(a_n * dt[:, None], axis=0)[at], np.cumsum(C * dt[:, None, None], axis=0)[at]


def mission_history(imu, imu_time, ping_time, beams, attitude, H, R, lever, g: float) -> Mission:
    """beams (N, 4) measured (NaN = absent); R (3, 3) DVL axes in the body; lever (3,) m."""
    S, K = _imu_integral(imu, imu_time, ping_time, attitude, g)
    C_nb = dcm(attitude[:, 0], attitude[:, 1], attitude[:, 2])
    k = np.clip(np.searchsorted(imu_time, ping_time, side="right") - 1, 0, len(imu_time) - 1)
    omega = imu[k, 3:6]
    full = np.isfinite(beams).all(axis=1)
    v_dvl = least_squares(H, np.where(full[:, None], beams, 0.0))
    v_b = v_dvl @ R.T - np.cross(omega, lever)  # at the IMU, body axes
    u = np.einsum("nij,nj->ni", C_nb, v_b) - S
    u[~full] = np.nan
    return Mission(ping_time, S, K, u, np.transpose(C_nb, (0, 2, 1)), omega)


def extrapolate(m: Mission, fix: np.ndarray, query: np.ndarray, lead_s: float) -> np.ndarray:
    """(len(query), 3) NED velocity at pings ``query`` from u = a - (K - K_fix) b fitted to the full pings
    in [t_fix - lead_s, t_fix] (one fix ping per query; least squares, 3 equations per ping, a and the
    body-frame bias b unknown). Fewer than two such pings: the last u, no bias."""
    out = np.empty((len(query), 3))
    for f in np.unique(fix):
        rows = np.flatnonzero(fix == f)
        sel = np.flatnonzero((m.time >= m.time[f] - lead_s) & (m.time <= m.time[f]) & np.isfinite(m.u[:, 0]))
        a, b = (m.u[sel[-1]] if len(sel) else np.zeros(3)), np.zeros(3)
        if len(sel) >= 2 and np.ptp(m.time[sel]) > 0:
            A = np.concatenate([np.tile(np.eye(3), (len(sel), 1)), -(m.K[sel] - m.K[f]).reshape(-1, 3)], axis=1)
            coef = np.linalg.lstsq(A, m.u[sel].reshape(-1), rcond=None)[0]  # (6,): a (value at the fix), b
            a, b = coef[:3], coef[3:]
        out[rows] = m.S[query[rows]] + a - (m.K[query[rows]] - m.K[f]) @ b
    return out


def dvl_frame(m: Mission, query, v_n: np.ndarray, R, lever) -> np.ndarray:
    """(len(query), 3) the NED velocities ``v_n`` of the IMU at pings ``query`` as the DVL's velocity in
    its own axes (attitude at the ping, lever-arm term from the body rate)."""
    v_b = np.einsum("nij,nj->ni", m.C_bn[query], v_n) + np.cross(m.omega[query], lever)
    return v_b @ R


def dead_reckoned_beams(m: Mission, fix, query, lead_s, H, R, lever) -> np.ndarray:
    """(len(query), 4) the beams the dead-reckoned velocity would give at the query pings."""
    v_n = extrapolate(m, np.asarray(fix), np.asarray(query), lead_s)
    return dvl_frame(m, query, v_n, R, lever) @ H.T
