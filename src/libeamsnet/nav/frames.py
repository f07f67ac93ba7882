"""Frames, explicit sign/clock corrections and IMU / attitude / DVL consistency checks (docs/frames.md).

Conventions (those of the filter and the simulator):

- body: x forward, y starboard, z down. IMU rows: acc x, y, z [m/s^2] (specific force; at rest
  [0, 0, -g]), gyro x, y, z [rad/s] (angular rate w.r.t. inertial space, Earth rate included);
- navigation frame: local NED; attitude rows roll, pitch, yaw [rad], ZYX: C_nb = Rz(yaw) Ry(pitch) Rx(roll);
- DVL: velocity over ground in the DVL frame, whose x-y axes are rotated ``DvlMounting.yaw_deg`` about
  body z (v_body = Rz(yaw) v_dvl), measured at ``lever_arm_m`` (DVL minus IMU, body): v_dvl = v_imu + w x l.

A correction is never applied silently: it is a named ``FrameCorrection`` the caller passes, and the
checks say which correction looks missing. A-KIT loading (clock model, column layouts): ``nav.akit``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

from ..errors import DataError

EARTH_RATE = 7.292115e-5  # rad/s (WGS-84)
LAG_GRID_S = np.arange(-2.0, 2.0001, 0.01)  # clock offsets searched by the lag estimates
AKIT_HINT = "if these are A-KIT first-upload files, load them with correction=frames.AKIT_FIRST_UPLOAD"


@dataclass(frozen=True)
class FrameCorrection:
    """What to change in a data set before fusion; every field defaults to "leave as is".

    ``imu_signs`` / ``attitude_signs`` multiply the IMU columns (acc x, y, z, gyro x, y, z) and the
    attitude angles (roll, pitch, yaw). ``dvl_yaw_deg`` rotates the DVL velocity about z: v <- Rz(a) v.
    The lever arms are not applied to the data (that needs the rate at each DVL time); they travel with
    it to the checks and the filter. The clock fields (used by ``nav.akit.load_akit_run``) replace
    stretched file time stamps by ``i / rate + offset`` in the IMU clock; None keeps the file's times.
    """

    name: str
    imu_signs: tuple[float, float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    attitude_signs: tuple[float, float, float] = (1.0, 1.0, 1.0)
    dvl_yaw_deg: float = 0.0
    dvl_lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # DVL minus IMU, body
    gt_lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # GT velocity point minus IMU, body
    imu_rate_hz: float | None = None
    dvl_rate_hz: float | None = None
    gt_rate_hz: float | None = None
    dvl_time_offset_s: float = 0.0  # IMU-clock time of DVL sample 0
    gt_time_offsets_s: tuple[tuple[int, float], ...] = ()  # (run, IMU-clock time of GT sample 0)


NONE = FrameCorrection("none")  # identity: the simulator's data and anything already in these conventions

# The A-KIT first upload (ansfl/A-KIT c2168ed), runs 1-9, every value measured by bench/akit_frames.py
# (docs/frames.md): acc-y and gyro-y flipped and the GT pitch negated w.r.t. a right-handed x-fwd/z-down
# frame; the DVL/GT time column is linspace(0, 400, 400) while the samples are 1 s apart (and the IMU's
# linspace(0, 400, 40000) while it runs at 100 Hz): DVL sample k is at k + 1.030 s of the IMU clock in
# every run, GT sample k at k + a per-run offset (two groups); the DVL sits 0.21 m below the IMU, the GT
# velocity refers to a point 1.76 m ahead of it; the DVL velocity needs -0.2 deg about z (IMU-based
# estimate -0.24, GT-based -0.15, the same sign in all nine runs; the later upstream commit rotated it
# by ~0.19 deg).
AKIT_FIRST_UPLOAD = FrameCorrection(
    "akit-first-upload",
    imu_signs=(1.0, -1.0, 1.0, 1.0, -1.0, 1.0),
    attitude_signs=(1.0, -1.0, 1.0),
    dvl_yaw_deg=-0.2,
    dvl_lever_arm_m=(-0.08, -0.02, 0.21),
    gt_lever_arm_m=(1.76, 0.01, 0.11),
    imu_rate_hz=100.0, dvl_rate_hz=1.0, gt_rate_hz=1.0,
    dvl_time_offset_s=1.030,
    gt_time_offsets_s=((1, -0.415), (2, -0.455), (3, -0.465), (4, -0.425), (5, 0.495), (6, 0.435),
                       (7, -0.435), (8, -0.415), (9, -0.405)),
)


@dataclass(frozen=True)
class DvlMounting:
    """How the DVL sits on the body: v_body = Rz(yaw_deg) v_dvl, at lever_arm_m (DVL minus IMU, body)."""

    yaw_deg: float = 0.0
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


def rz(deg: float) -> np.ndarray:
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def apply_correction(imu, attitude, dvl_v, correction: FrameCorrection):
    """(imu (M, 6), attitude (N, 3), dvl_v (N, 3)) with the correction's signs and DVL rotation; new arrays."""
    imu = np.asarray(imu, dtype=float) * np.asarray(correction.imu_signs, dtype=float)
    attitude = np.asarray(attitude, dtype=float) * np.asarray(correction.attitude_signs, dtype=float)
    dvl_v = np.asarray(dvl_v, dtype=float) @ rz(correction.dvl_yaw_deg).T
    return imu, attitude, dvl_v


# ---------------------------------------------------------------- rotations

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
    return np.stack([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2], 1)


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


# ---------------------------------------------------------------- consistency checks

@dataclass(frozen=True)
class ConsistencyReport:
    """Measured residuals of one data set (docs/frames.md explains each); angles in deg, rates deg/s."""

    where: str
    n_dvl: int
    gravity_deg: float  # RMS angle: 1-s mean specific force vs attitude gravity + DVL kinematic accel
    gravity_flip_deg: dict[str, float]  # the same with one accelerometer axis negated
    gyro_dps: float  # worst axis: RMS over the DVL intervals of (gyro - attitude increment) / dt
    gyro_axis_dps: tuple[float, float, float]
    gyro_flip_dps: dict[str, float]  # the same with one gyro axis negated
    attitude_lag_s: float  # the attitude's time stamps are late by this w.r.t. the gyro (best fit)
    attitude_lag_gyro_dps: float  # gyro_dps at that lag
    dvl_mps: float  # worst NED axis: RMS of integral(C_nb f + g) - change of C_nb v_dvl over dvl_horizon_s,
    #                 after the least-squares accelerometer bias and DVL yaw below
    dvl_axis_mps: tuple[float, float, float]
    dvl_horizon_s: float
    dvl_yaw_deg: float  # least-squares rotation about z that the DVL velocity still needs
    acc_bias_mps2: tuple[float, float, float]  # least-squares constant body accelerometer bias
    dvl_lever_arm_fit_m: tuple[float, float, float]  # DVL-minus-IMU lever arm that fits best (not limited)
    dvl_lag_s: float  # the DVL's time stamps are late by this w.r.t. the IMU (best fit)
    dvl_lag_mps: float  # dvl_mps at that lag


@dataclass(frozen=True)
class ConsistencyLimits:
    """Pass limits, from bench/akit_frames.py (docs/frames.md): >= 3x the worst of the corrected A-KIT
    runs 1-9 and of the simulator (whose accelerometers have ~15x A-KIT's bias), gravity 2.6x."""

    gravity_deg: float = 0.3  # A-KIT 0.034, simulator 0.114; without the acc-y flip >= 1.56
    gyro_dps: float = 0.05  # A-KIT 0.0007, simulator 0.0016; without the gyro-y flip >= 0.53
    attitude_lag_s: float = 0.05  # A-KIT 1e-4, simulator 0; the A-KIT file times drift 0.0025 s/s
    dvl_mps: float = 0.03  # A-KIT 0.009, simulator 0.0007 (5 s horizon)
    dvl_yaw_deg: float = 1.0  # A-KIT 0.08 (0.28 without the preset's -0.2), simulator 0.003
    acc_bias_mps2: float = 0.05  # A-KIT 0.0015, simulator 0.020 (test-day bias draw)
    dvl_lag_s: float = 0.1  # A-KIT 0.016, simulator 0


DEFAULT_LIMITS = ConsistencyLimits()


@dataclass(frozen=True)
class _Data:
    imu: np.ndarray
    t_imu: np.ndarray
    v_body: np.ndarray  # DVL velocity turned into body axes (still at the DVL point)
    t_dvl: np.ndarray
    att: Rotation
    path: GyroPath
    lever: np.ndarray
    latitude: float | None
    g: float

    def attitude_at(self, t) -> Rotation:
        return bridge(self.att, self.t_dvl, self.path, t, self.latitude)

    def rate_at(self, t) -> np.ndarray:
        return self.imu[np.clip(np.searchsorted(self.t_imu, t), 0, len(self.t_imu) - 1), 3:]


def _valid(where: str, imu, imu_time, dvl_v, dvl_time, attitude) -> list[np.ndarray]:
    arrs = [np.asarray(a, dtype=float) for a in (imu, imu_time, dvl_v, dvl_time, attitude)]
    shapes = {"imu": (None, 6), "imu_time": (len(arrs[0]),), "dvl_v": (None, 3), "dvl_time": (len(arrs[2]),),
              "attitude": (len(arrs[2]), 3)}
    for (name, shape), a in zip(shapes.items(), arrs):
        if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
            raise DataError(where, name, f"expected shape {shape} (None: any), got {a.shape}")
        if not np.isfinite(a).all():
            raise DataError(where, name, "holds NaN/inf")
    for name, t in (("imu_time", arrs[1]), ("dvl_time", arrs[3])):
        if np.any(np.diff(t) <= 0):
            raise DataError(where, name, "times must increase strictly")
    if len(arrs[2]) < 20:
        raise DataError(where, "dvl_v", f"needs at least 20 DVL samples for the checks, got {len(arrs[2])}")
    return arrs


def _cumulative(t, x):
    """Trapezoid integral of the sampled x (M, ...) from t[0], at the samples."""
    steps = 0.5 * (x[1:] + x[:-1]) * np.diff(t).reshape(-1, *([1] * (x.ndim - 1)))
    return np.concatenate([np.zeros((1, *x.shape[1:])), np.cumsum(steps, 0)])


def _between(t, cum, t0, t1):
    """Integral over [t0, t1] (K,) from a cumulative integral (M, ...) sampled at t -> (K, ...)."""
    def at(x):  # linear interpolation of all columns at once (np.interp per column is 10x slower)
        i = np.clip(np.searchsorted(t, x), 1, len(t) - 1)
        w = ((x - t[i - 1]) / (t[i] - t[i - 1])).reshape(-1, *([1] * (cum.ndim - 1)))
        return cum[i - 1] + w * (cum[i] - cum[i - 1])
    return at(t1) - at(t0)


@dataclass(frozen=True)
class _Integrals:
    """Running integrals at the IMU samples, with the attitude propagated by the gyro between samples."""

    f_parts: np.ndarray  # (M, 3, 3): [i, :, j] = integral of C_nb[:, j] f_j (NED, per accelerometer axis)
    c: np.ndarray  # (M, 3, 3): integral of C_nb (maps a constant body accelerometer bias to NED)

    @classmethod
    def of(cls, d: _Data) -> _Integrals:
        c = d.attitude_at(d.t_imu).as_matrix()
        return cls(_cumulative(d.t_imu, c * d.imu[:, None, :3]), _cumulative(d.t_imu, c))


def _angle_deg(a, b):
    cos = np.sum(a * b, 1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _gravity(d: _Data, ints: _Integrals) -> tuple[float, dict[str, float]]:
    """Gravity direction: over [t_k-1, t_k+1] the mean of C_nb f equals the mean acceleration from the
    DVL (dv_n / dt, exact for a mean) minus g_n; their angle is the tilt error of the attitude as the
    accelerometers see it. The turns' centripetal term (~3 deg of apparent tilt on A-KIT) and the wave
    motion are in dv_n. Variants: one accelerometer axis negated (for the hint)."""
    k = np.arange(1, len(d.t_dvl) - 1)
    k = k[(d.t_dvl[k - 1] >= d.t_imu[0]) & (d.t_dvl[k + 1] <= d.t_imu[-1])]
    t0, t1 = d.t_dvl[k - 1], d.t_dvl[k + 1]
    v_n = d.att.apply(d.v_body - np.cross(d.rate_at(d.t_dvl), d.lever))  # at the IMU
    expected = (v_n[k + 1] - v_n[k - 1]) / (t1 - t0)[:, None] - [0.0, 0.0, d.g]
    parts = _between(d.t_imu, ints.f_parts, t0, t1) / (t1 - t0)[:, None, None]
    rms = {name: float(np.sqrt(np.mean(_angle_deg(parts @ np.asarray(s, dtype=float), expected) ** 2)))
           for name, s in (("", [1, 1, 1]), ("acc-x", [-1, 1, 1]), ("acc-y", [1, -1, 1]), ("acc-z", [1, 1, -1]))}
    return rms.pop(""), rms


def _gyro_residual(d: _Data, path: GyroPath, lag: float, k: np.ndarray) -> np.ndarray:
    """(K, 3) body rate [rad/s]: rotation of the attitude over DVL interval k minus the gyro's."""
    t0, t1 = d.t_dvl[k], d.t_dvl[k + 1]
    att_step = d.att[k].inv() * earth_turn(t1 - t0, d.latitude).inv() * d.att[k + 1]
    gyro_step = path.at(t0 - lag).inv() * path.at(t1 - lag)
    return (gyro_step.inv() * att_step).as_rotvec() / (t1 - t0)[:, None]


def _best_lag(cost) -> float:
    """Grid search on LAG_GRID_S (5x coarser), then a bounded scalar search around the best."""
    coarse = LAG_GRID_S[::5]
    best = coarse[int(np.argmin([cost(x) for x in coarse]))]
    step = LAG_GRID_S[5] - LAG_GRID_S[0]
    return float(minimize_scalar(cost, bounds=(best - step, best + step), method="bounded",
                                 options={"xatol": 1e-3}).x)


def _interior(d: _Data, span: int) -> np.ndarray:
    """DVL indices k whose [t_k, t_k+span] stays inside the IMU record for every searched lag."""
    k = np.arange(len(d.t_dvl) - span)
    reach = np.abs(LAG_GRID_S).max() + 0.06
    return k[(d.t_dvl[k] - reach >= d.t_imu[0]) & (d.t_dvl[k + span] + reach <= d.t_imu[-1])]


def _rms(r) -> np.ndarray:
    return np.sqrt(np.mean(np.asarray(r) ** 2, 0))


def _gyro(d: _Data) -> dict:
    k = _interior(d, 1)
    axes = np.degrees(_rms(_gyro_residual(d, d.path, 0.0, k)))
    flips = {}
    for j, name in enumerate(("gyro-x", "gyro-y", "gyro-z")):
        gyro = d.imu[:, 3:].copy()
        gyro[:, j] *= -1
        flips[name] = float(np.degrees(_rms(_gyro_residual(d, GyroPath.integrate(gyro, d.t_imu), 0.0, k)).max()))
    lag = _best_lag(lambda x: float(np.sum(_gyro_residual(d, d.path, x, k) ** 2)))
    return dict(gyro_dps=float(axes.max()), gyro_axis_dps=tuple(float(a) for a in axes), gyro_flip_dps=flips,
                attitude_lag_s=lag, attitude_lag_gyro_dps=float(np.degrees(_rms(_gyro_residual(d, d.path, lag, k)).max())))


def _dvl_fit(d: _Data, ints: _Integrals, lag: float, k: np.ndarray, m: int, lever: bool = False):
    """Velocity change over k -> k+m: integral of C_nb f + g minus the change of C_nb v (DVL sample k
    taken at t_k - lag, moved to the IMU point), after a least-squares body accelerometer bias, DVL yaw
    and (``lever``) lever-arm change. -> (residual (K, 3) [m/s], bias [m/s^2], yaw [rad], lever arm [m])."""
    t = d.t_dvl - lag
    c = d.attitude_at(t)
    w = d.rate_at(t)
    v_n, turn_n = c.apply(d.v_body - np.cross(w, d.lever)), c.apply(np.cross([0.0, 0.0, 1.0], d.v_body))
    t0, t1 = t[k], t[k + m]
    e = (_between(d.t_imu, ints.f_parts, t0, t1).sum(-1) + np.outer(t1 - t0, [0.0, 0.0, d.g])
         - (v_n[k + m] - v_n[k]))
    # e(b, yaw, dl) = e - (integral of C_nb) b - (change of C_nb z x v) yaw + (change of C_nb [w x]) dl
    cols = [_between(d.t_imu, ints.c, t0, t1), (turn_n[k + m] - turn_n[k])[:, :, None]]
    if lever:
        cw = c.as_matrix() @ np.cross(w[:, None, :], -np.eye(3))  # C_nb [w x], [w x] l = w x l
        cols.append(-(cw[k + m] - cw[k]))
    a = np.concatenate(cols, 2)
    x, *_ = np.linalg.lstsq(a.reshape(-1, a.shape[2]), e.reshape(-1), rcond=None)
    return e - a @ x, x[:3], float(x[3]), d.lever + (x[4:] if lever else 0.0)


def _dvl(d: _Data, ints: _Integrals, horizon_s: float) -> dict:
    step = float(np.median(np.diff(d.t_dvl)))
    m = max(1, int(round(horizon_s / step)))
    k = _interior(d, m)
    r, bias, yaw, _ = _dvl_fit(d, ints, 0.0, k, m)
    lever = _dvl_fit(d, ints, 0.0, k, m, lever=True)[3]
    lag = _best_lag(lambda x: float(np.sum(_dvl_fit(d, ints, x, k, m)[0] ** 2)))
    axes = _rms(r)
    return dict(dvl_mps=float(axes.max()), dvl_axis_mps=tuple(float(a) for a in axes), dvl_horizon_s=m * step,
                dvl_yaw_deg=float(np.degrees(yaw)), acc_bias_mps2=tuple(float(b) for b in bias),
                dvl_lever_arm_fit_m=tuple(float(v) for v in lever), dvl_lag_s=lag,
                dvl_lag_mps=float(_rms(_dvl_fit(d, ints, lag, k, m)[0]).max()))


def check_consistency(imu, imu_time, dvl_v, dvl_time, attitude, gravity: float = 9.81, where: str = "data", *,
                      mounting: DvlMounting = DvlMounting(), latitude_rad: float | None = None,
                      horizon_s: float = 5.0) -> ConsistencyReport:
    """Measure how well IMU (M, 6), DVL velocity (N, 3, DVL frame) and attitude (N, 3, at the DVL times)
    agree in this module's conventions; nothing is corrected. ``latitude_rad`` enables the Earth-rate
    term of the gyro check (0.004 deg/s at Haifa); ``gravity`` is the local magnitude [m/s^2]."""
    imu, imu_time, dvl_v, dvl_time, attitude = _valid(where, imu, imu_time, dvl_v, dvl_time, attitude)
    d = _Data(imu, imu_time, dvl_v @ rz(mounting.yaw_deg).T, dvl_time, attitude_rotation(attitude),
              GyroPath.integrate(imu[:, 3:], imu_time), np.asarray(mounting.lever_arm_m, dtype=float),
              latitude_rad, float(gravity))
    ints = _Integrals.of(d)
    grav, grav_flips = _gravity(d, ints)
    return ConsistencyReport(where=where, n_dvl=len(dvl_time), gravity_deg=grav, gravity_flip_deg=grav_flips,
                             **_gyro(d), **_dvl(d, ints, horizon_s))


# ---------------------------------------------------------------- verdicts

_AXIS_PARTNER = {"acc-x": "pitch", "acc-y": "roll", "acc-z": "gravity sign (z up?)",
                 "gyro-x": "roll", "gyro-y": "pitch", "gyro-z": "yaw"}


def _flip(value: float, flips: dict[str, float]) -> tuple[str, float] | None:
    """The single negated axis that at least halves the residual, with the residual it leaves."""
    axis, best = min(flips.items(), key=lambda kv: kv[1])
    return (axis, best) if best <= 0.5 * value else None


def _lag_hint(what: str, lag: float) -> str:
    return f"the {what} time stamps are {lag:+.3f} s late relative to the IMU: align the clocks"


def _flip_text(flip, unit: str) -> str:
    return f"with {flip[0]} negated it is {flip[1]:.3g} {unit}"


def _sign_hints(acc, gyr, grav_bad: bool, gyro_bad: bool) -> tuple[str, str]:
    """(gravity hint, gyro hint) from the single-axis flips that explain each check. An attitude angle
    negated shows in both checks (accelerometer and gyro axis about it); a sensor axis in one only."""
    gravity = "the attitude's roll/pitch disagree with the accelerometers (IMU misaligned, another frame?)"
    gyro = "gyro and attitude disagree (attitude of another frame, gyro units?)"
    if acc:
        partner = _AXIS_PARTNER[acc[0]]
        gravity = (f"{acc[0]} sign looks flipped (the gyro agrees with the attitude): {_flip_text(acc, 'deg')}"
                   if not gyro_bad else f"the attitude's {partner} looks negated (the gyro disagrees with it "
                   f"too) or {acc[0]} is flipped: {_flip_text(acc, 'deg')}")
    if gyr:
        partner = _AXIS_PARTNER[gyr[0]]
        gyro = (f"{gyr[0]} sign looks flipped (the accelerometers agree with the attitude): "
                f"{_flip_text(gyr, 'deg/s')}" if not grav_bad else f"the attitude's {partner} looks negated "
                f"(gravity fails too) or {gyr[0]} is flipped: {_flip_text(gyr, 'deg/s')}")
        if grav_bad and not acc:
            gravity = f"consistent with the attitude's {partner} negated (gyro_dps: {_flip_text(gyr, 'deg/s')})"
    return gravity, gyro


def _hints(r: ConsistencyReport, lim: ConsistencyLimits) -> dict[str, str]:
    """Likely cause per check, from the report's side measurements. A clock offset spoils the sign
    variants and IMU/attitude faults spoil the DVL fit, so the upstream cause is named first; the
    gravity check takes its kinematic acceleration from the DVL, so a rotated DVL can fail it too."""
    lag = _lag_hint("attitude", r.attitude_lag_s)
    grav_bad, gyro_bad = r.gravity_deg > lim.gravity_deg, r.gyro_dps > lim.gyro_dps
    yaw_bad = abs(r.dvl_yaw_deg) > lim.dvl_yaw_deg
    if abs(r.attitude_lag_s) > lim.attitude_lag_s:
        gravity = gyro = f"{lag} first (at that lag the gyro residual is {r.attitude_lag_gyro_dps:.3g} deg/s)"
        upstream = "follows from the attitude clock offset: fix that first"
    else:
        acc = _flip(r.gravity_deg, r.gravity_flip_deg) if grav_bad else None
        gyr = _flip(r.gyro_dps, r.gyro_flip_dps) if gyro_bad else None
        gravity, gyro = _sign_hints(acc, gyr, grav_bad, gyro_bad)
        if grav_bad and not (acc or gyr or gyro_bad) and yaw_bad:
            gravity = "may follow from the DVL rotation (dvl_yaw_deg): this check's acceleration comes from the DVL"
        imu_bad = gyro_bad or (grav_bad and (acc is not None or not yaw_bad))
        upstream = "follows from the IMU/attitude failures: fix those first" if imu_bad else ""
    dvl = upstream or (f"the DVL looks rotated: {r.dvl_yaw_deg:+.2f} deg about z fits" if yaw_bad
                       else _lag_hint("DVL", r.dvl_lag_s) if abs(r.dvl_lag_s) > lim.dvl_lag_s
                       else "DVL and integrated accelerometers disagree (lever arm, scale factor, attitude?)")
    return {
        "gravity_deg": gravity, "gyro_dps": gyro, "attitude_lag_s": lag, "dvl_mps": dvl,
        "dvl_yaw_deg": upstream or f"rotate the DVL velocity by {r.dvl_yaw_deg:+.2f} deg about z: pass the DVL "
                                   "mounting (DvlMounting.yaw_deg; the simulator's DVL is at 45 deg)",
        "acc_bias_mps2": upstream or "a constant accelerometer bias this large: a flipped accelerometer axis or "
                                     "the wrong gravity magnitude?",
        "dvl_lag_s": upstream or _lag_hint("DVL", r.dvl_lag_s),
    }


def failed_checks(report: ConsistencyReport, limits: ConsistencyLimits = DEFAULT_LIMITS) -> list[tuple[str, str]]:
    """[(check, "value > limit: likely cause"), ...] for every check over its limit, in report order."""
    values = {"gravity_deg": (report.gravity_deg, "deg"), "gyro_dps": (report.gyro_dps, "deg/s"),
              "attitude_lag_s": (report.attitude_lag_s, "s"), "dvl_mps": (report.dvl_mps, "m/s"),
              "dvl_yaw_deg": (report.dvl_yaw_deg, "deg"),
              "acc_bias_mps2": (float(np.linalg.norm(report.acc_bias_mps2)), "m/s^2"),
              "dvl_lag_s": (report.dvl_lag_s, "s")}
    hints = _hints(report, limits)
    return [(name, f"{value:.3g} {unit} exceeds the limit {getattr(limits, name):g} {unit}: {hints[name]}")
            for name, (value, unit) in values.items() if abs(value) > getattr(limits, name)]


def require_consistent(report: ConsistencyReport, limits: ConsistencyLimits = DEFAULT_LIMITS) -> None:
    """Raise DataError(where, failing checks, values, limits and likely causes) unless all checks pass."""
    failed = failed_checks(report, limits)
    if failed:
        problem = "; ".join(f"{name} = {text}" for name, text in failed)
        if any("flipped" in text or "time stamps" in text for _, text in failed):
            problem += f" ({AKIT_HINT})"
        raise DataError(report.where, ", ".join(name for name, _ in failed), problem)
