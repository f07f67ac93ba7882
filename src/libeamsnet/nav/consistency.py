"""The IMU / attitude / DVL consistency checks (docs/frames.md): ``check_consistency`` measures how well
a data set agrees in the conventions of ``data.frames`` and corrects nothing; ``nav.verdicts`` judges the
``ConsistencyReport`` against the limits and names the likely cause.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

from ..data.frames import DvlMounting
from ..errors import DataError
from ..physics.rotations import GyroPath, attitude_rotation, bridge, earth_turn, rz

LAG_GRID_S = np.arange(-2.0, 2.0001, 0.01)  # clock offsets searched by the lag estimates


@dataclass(frozen=True)
class CheckOptions:
    """Where and how a data set is checked: the DVL mounting, the latitude (None: no Earth-rate term in
    the gyro check, 0.004 deg/s at Haifa), the local gravity magnitude [m/s^2] and the DVL check's
    horizon [s]."""

    mounting: DvlMounting = DvlMounting()
    latitude_rad: float | None = None
    gravity: float = 9.81
    horizon_s: float = 5.0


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
    shapes = {
        "imu": (None, 6),
        "imu_time": (len(arrs[0]),),
        "dvl_v": (None, 3),
        "dvl_time": (len(arrs[2]),),
        "attitude": (len(arrs[2]), 3),
    }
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
    rms = {
        name: float(np.sqrt(np.mean(_angle_deg(parts @ np.asarray(s, dtype=float), expected) ** 2)))
        for name, s in (("", [1, 1, 1]), ("acc-x", [-1, 1, 1]), ("acc-y", [1, -1, 1]), ("acc-z", [1, 1, -1]))
    }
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
    return float(minimize_scalar(cost, bounds=(best - step, best + step), method="bounded", options={"xatol": 1e-3}).x)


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
    return dict(
        gyro_dps=float(axes.max()),
        gyro_axis_dps=tuple(float(a) for a in axes),
        gyro_flip_dps=flips,
        attitude_lag_s=lag,
        attitude_lag_gyro_dps=float(np.degrees(_rms(_gyro_residual(d, d.path, lag, k)).max())),
    )


def _dvl_fit(d: _Data, ints: _Integrals, lag: float, k: np.ndarray, m: int, lever: bool = False):
    """Velocity change over k -> k+m: integral of C_nb f + g minus the change of C_nb v (DVL sample k
    taken at t_k - lag, moved to the IMU point), after a least-squares body accelerometer bias, DVL yaw
    and (``lever``) lever-arm change. -> (residual (K, 3) [m/s], bias [m/s^2], yaw [rad], lever arm [m])."""
    t = d.t_dvl - lag
    c = d.attitude_at(t)
    w = d.rate_at(t)
    v_n, turn_n = c.apply(d.v_body - np.cross(w, d.lever)), c.apply(np.cross([0.0, 0.0, 1.0], d.v_body))
    t0, t1 = t[k], t[k + m]
    e = _between(d.t_imu, ints.f_parts, t0, t1).sum(-1) + np.outer(t1 - t0, [0.0, 0.0, d.g]) - (v_n[k + m] - v_n[k])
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
    return dict(
        dvl_mps=float(axes.max()),
        dvl_axis_mps=tuple(float(a) for a in axes),
        dvl_horizon_s=m * step,
        dvl_yaw_deg=float(np.degrees(yaw)),
        acc_bias_mps2=tuple(float(b) for b in bias),
        dvl_lever_arm_fit_m=tuple(float(v) for v in lever),
        dvl_lag_s=lag,
        dvl_lag_mps=float(_rms(_dvl_fit(d, ints, lag, k, m)[0]).max()),
    )


def check_consistency(
    imu, imu_time, dvl_v, dvl_time, attitude, where: str = "data", options: CheckOptions = CheckOptions()
) -> ConsistencyReport:
    """Measure how well IMU (M, 6), DVL velocity (N, 3, DVL frame) and attitude (N, 3, at the DVL times)
    agree in the conventions of ``data.frames``; nothing is corrected. ``options``: mounting, latitude,
    local gravity and horizon (``CheckOptions``)."""
    imu, imu_time, dvl_v, dvl_time, attitude = _valid(where, imu, imu_time, dvl_v, dvl_time, attitude)
    mounting = options.mounting
    d = _Data(
        imu,
        imu_time,
        dvl_v @ rz(mounting.yaw_deg).T,
        dvl_time,
        attitude_rotation(attitude),
        GyroPath.integrate(imu[:, 3:], imu_time),
        np.asarray(mounting.lever_arm_m, dtype=float),
        options.latitude_rad,
        float(options.gravity),
    )
    ints = _Integrals.of(d)
    grav, grav_flips = _gravity(d, ints)
    return ConsistencyReport(
        where=where,
        n_dvl=len(dvl_time),
        gravity_deg=grav,
        gravity_flip_deg=grav_flips,
        **_gyro(d),
        **_dvl(d, ints, options.horizon_s),
    )
