"""Rotation helpers in the conventions of ``data.frames`` (docs/frames.md): Rz and the DVL mounting
matrix, the ZYX direction cosine matrix C_nb (body -> NED) and the same attitude as a scipy Rotation
and back, the Earth's turn of the NED frame, the integrated gyro (``GyroPath``) and attitude samples
bridged to other times with it. The simulator, the filter and the history models share this geometry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

EARTH_RATE = 7.292115e-5  # rad/s (WGS-84)


def rz(deg: float) -> np.ndarray:
    """Rotation about z by ``deg`` degrees (right-handed, positive from x towards y).

    Parameters
    ----------
    deg : float
        Angle, deg.

    Returns
    -------
    ndarray, shape (3, 3)
        [[cos, -sin, 0], [sin, cos, 0], [0, 0, 1]].
    """
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def mounting_matrix(yaw_deg: float) -> np.ndarray:
    """The DVL's mounting rotation: a yaw about the body z axis (the DVL is mounted level).

    Parameters
    ----------
    yaw_deg : float
        Mounting yaw of the DVL frame against the body frame, deg (the simulator's DVL: 45).

    Returns
    -------
    ndarray, shape (3, 3)
        R, whose columns are the DVL axes in body coordinates: ``v_dvl = R.T @ v_body`` and
        ``v_body = R @ v_dvl`` (row vectors: ``v_dvl = v_body @ R``), m/s in both frames.
    """
    return rz(yaw_deg)


def dcm(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Direction cosine matrices C_nb (body -> NED) of ZYX Euler angles: C = Rz(yaw) Ry(pitch) Rx(roll).

    Parameters
    ----------
    roll, pitch, yaw : ndarray, shape (M,), rad
        Euler angles of the body frame (x forward, y starboard, z down) against NED.

    Returns
    -------
    ndarray, shape (M, 3, 3)
        C_nb per sample: ``v_ned = C_nb @ v_body``. The same matrices as
        ``attitude_rotation(np.stack([roll, pitch, yaw], -1)).as_matrix()``, without scipy's overhead.
    """
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )


def attitude_rotation(attitude) -> Rotation:
    """(N, 3) roll, pitch, yaw -> C_nb as a Rotation (intrinsic ZYX = Rz Ry Rx)."""
    return Rotation.from_euler("ZYX", np.asarray(attitude, dtype=float)[:, ::-1])


def euler(rot: Rotation) -> np.ndarray:
    """C_nb -> (N, 3) roll, pitch, yaw."""
    return rot.as_euler("ZYX")[:, ::-1]


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of scalar-last quaternions (scipy's layout): R(a b) = R(a) R(b)."""
    x1, y1, z1, w1 = a.T
    x2, y2, z2, w2 = b.T
    return np.stack(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ],
        1,
    )


def earth_turn(dt, latitude_rad: float | None) -> Rotation:
    """Rotation of the NED frame over dt [s] seen from inertial space, applied on the left of C_nb:
    C_nb(t + dt) = E(dt) C_nb(t) B (B: body rotation from the gyro). Identity without a latitude."""
    dt = np.atleast_1d(np.asarray(dt, dtype=float))
    if latitude_rad is None:
        return Rotation.identity(len(dt))
    w_in = EARTH_RATE * np.array([np.cos(latitude_rad), 0.0, -np.sin(latitude_rad)])
    return Rotation.from_rotvec(-dt[:, None] * w_in)


@dataclass(frozen=True)
class GyroPath:
    """The gyro integrated once: body rotation P(t) since the first sample (P(time[0]) = I). Samples
    are taken as instantaneous rates, linear in between (trapezoid): holding each sample over the next
    interval would delay the integrated attitude by half a sample (5 ms, measurable on the simulator)."""

    time: np.ndarray
    gyro: np.ndarray
    cum: Rotation

    @classmethod
    def integrate(cls, gyro, time) -> GyroPath:
        gyro, time = np.asarray(gyro, dtype=float), np.asarray(time, dtype=float)
        q = Rotation.from_rotvec(0.5 * (gyro[:-1] + gyro[1:]) * np.diff(time)[:, None]).as_quat()
        s = 1
        while s < len(q):  # inclusive prefix product in log2(M) vectorised passes (Hillis-Steele scan)
            q = np.concatenate([q[:s], _qmul(q[:-s], q[s:])])
            s *= 2
        cum = Rotation.from_quat(np.concatenate([[[0.0, 0.0, 0.0, 1.0]], q]))
        return cls(time, gyro, cum)

    def at(self, t) -> Rotation:
        """P at arbitrary times (the rate linear between samples, held beyond the last one)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        i = np.clip(np.searchsorted(self.time, t, "right") - 1, 0, len(self.time) - 2)
        tau = (t - self.time[i])[:, None]
        slope = (self.gyro[i + 1] - self.gyro[i]) / (self.time[i + 1] - self.time[i])[:, None]
        w_t = self.gyro[i] + slope * np.minimum(tau, (self.time[i + 1] - self.time[i])[:, None])
        return self.cum[i] * Rotation.from_rotvec(0.5 * (self.gyro[i] + w_t) * tau)


def bridge(att: Rotation, t_att, path: GyroPath, t, latitude_rad: float | None = None) -> Rotation:
    """C_nb at times t from attitude samples (att at t_att): the nearest sample propagated with the gyro.
    Linear interpolation between 1 Hz samples would miss the wave roll (up to 10 deg/s on A-KIT)."""
    t_att, t = np.asarray(t_att, dtype=float), np.atleast_1d(np.asarray(t, dtype=float))
    k = np.clip(np.searchsorted(t_att, t), 1, len(t_att) - 1)
    k = np.where(np.abs(t - t_att[k - 1]) <= np.abs(t_att[k] - t), k - 1, k)
    return earth_turn(t - t_att[k], latitude_rad) * att[k] * path.at(t_att[k]).inv() * path.at(t)
