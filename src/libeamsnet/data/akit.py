"""The A-KIT Snapir runs (github.com/ansfl/A-KIT) in the conventions of ``data.frames`` (docs/frames.md).

``load_akit_run`` reads one run's IMU, DVL and GT files (columns by name, both GT column layouts),
applies an explicit ``FrameCorrection`` (signs, clock model) and puts the GT attitude and velocity on
the DVL times. ``gt_velocity_fit`` is the analysis behind the preset's lever arms (research/akit/akit_frames.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..io import read_csv_columns
from ..physics.rotations import GyroPath, attitude_rotation, bridge, earth_turn, euler
from .frames import AKIT_FIRST_UPLOAD, DvlMounting, FrameCorrection, apply_correction

AKIT_IMU_COLUMNS = (
    "ACC X [m/s^2]",
    "ACC Y [m/s^2]",
    "ACC Z [m/s^2]",
    "GYRO X [rad/s]",
    "GYRO Y [rad/s]",
    "GYRO Z [rad/s]",
)
AKIT_DVL_COLUMNS = ("DVL X [m/s]", "DVL Y [m/s]", "DVL Z [m/s]")
TIME_COLUMN = "Time [s]"

AKIT_GT_COLUMNS = (
    "Longitude [rad]",
    "Latitude [rad]",
    "Altitude [m]",
    "V North [m/s]",
    "V East [m/s]",
    "V Down [m/s]",
    "Roll [rad]",
    "Pitch [rad]",
    "Yaw [rad]",
)
# Snapir's area off Haifa (~32.8 N, ~35.0 E): tells the two layouts apart (the first upload has the
# latitude in the "Longitude [rad]" column; a later upstream commit swapped the columns).
LATITUDE_RANGE_DEG = (31.8, 33.8)
LONGITUDE_RANGE_DEG = (34.0, 36.0)


@dataclass(frozen=True)
class GtTrack:
    """The GT file on its own (corrected) time axis: lat, lon [rad], alt [m]; NED velocity; attitude."""

    time: np.ndarray
    lla: np.ndarray
    v_ned: np.ndarray  # at the GT reference point (AkitRun.gt_lever_arm_m from the IMU)
    attitude: np.ndarray  # roll, pitch, yaw after the correction's signs


@dataclass(frozen=True)
class AkitRun:
    run: int
    correction: str  # FrameCorrection.name
    imu: np.ndarray  # (M, 6) acc [m/s^2], gyro [rad/s], body
    imu_time: np.ndarray  # (M,) s, IMU clock
    dvl_v: np.ndarray  # (N, 3) m/s, body (A-KIT's DVL is reported in the body frame: mounting 0 deg)
    dvl_time: np.ndarray  # (N,) s, IMU clock; DVL samples outside the GT span are dropped
    attitude: np.ndarray  # (N, 3) roll, pitch, yaw [rad] at dvl_time
    gt_v_ned: np.ndarray  # (N, 3) GT velocity at dvl_time (at the GT reference point)
    latitude: float  # rad, mean of the run
    gravity: float  # m/s^2, normal gravity at the mean latitude / altitude
    mounting: DvlMounting  # DVL yaw and lever arm (DVL minus IMU) for the checks and the filter
    gt_lever_arm_m: tuple[float, float, float]  # GT velocity point minus IMU, body
    gt_layout: str  # "first-upload" (latitude in the Longitude column) or "later"
    gt: GtTrack


def _lat_lon(path: Path, lon_col: np.ndarray, lat_col: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
    """(latitude, longitude, layout) by value range, whichever column holds which."""

    def inside(x, rng):
        return bool(np.all((np.degrees(x) >= rng[0]) & (np.degrees(x) <= rng[1])))

    if inside(lat_col, LATITUDE_RANGE_DEG) and inside(lon_col, LONGITUDE_RANGE_DEG):
        return lat_col, lon_col, "later"
    if inside(lon_col, LATITUDE_RANGE_DEG) and inside(lat_col, LONGITUDE_RANGE_DEG):
        return lon_col, lat_col, "first-upload"
    raise DataError(
        path,
        "Longitude [rad] / Latitude [rad]",
        f"cannot tell latitude from longitude: expected one column within {LATITUDE_RANGE_DEG} deg "
        f"(latitude off Haifa) and the other within {LONGITUDE_RANGE_DEG} deg, got medians "
        f"{np.degrees(np.median(lon_col)):.3f} and {np.degrees(np.median(lat_col)):.3f} deg",
    )


def _clock(file_time: np.ndarray, rate_hz: float | None, offset_s: float) -> np.ndarray:
    """The correction's clock model: i / rate + offset; None keeps the file's time column."""
    return file_time if rate_hz is None else offset_s + np.arange(len(file_time)) / rate_hz


def gt_time_offset(correction: FrameCorrection, run: int, path: Path) -> float:
    if correction.gt_rate_hz is None:
        return 0.0
    offsets = dict(correction.gt_time_offsets_s)
    if run not in offsets:
        raise DataError(
            path,
            TIME_COLUMN,
            f"correction {correction.name!r} has no measured GT clock offset for "
            f"run {run} (it has runs {sorted(offsets)}): measure it with "
            "research/akit/akit_frames.py and pass dataclasses.replace(correction, ...)",
        )
    return offsets[run]


def normal_gravity(latitude_rad: float, altitude_m: float) -> float:
    """WGS-84 Somigliana gravity with the linear height term: pyins.earth.gravity's model (the filter's)
    without importing pyins (4 s)."""
    s2 = np.sin(latitude_rad) ** 2
    return float(
        9.7803253359
        * (1 + 0.0019318526463962815 * s2)
        / np.sqrt(1 - 0.0066943799901413 * s2)
        * (1 - 2 * altitude_m / 6378137.0)
    )


def _on_dvl_times(gt: GtTrack, dvl_time: np.ndarray, path: GyroPath, latitude: float):
    """GT attitude and velocity at the DVL times. Same time axis: the rows themselves. Otherwise the
    nearest GT attitude propagated by the gyro (<= half a GT interval; linear interpolation of the 1 Hz
    angles would miss the wave roll of up to 10 deg/s) and the GT body-frame velocity (slow, unlike the
    NED one in turns) interpolated linearly, turned to NED with that attitude."""
    if len(gt.time) == len(dvl_time) and np.array_equal(gt.time, dvl_time):
        return gt.attitude, gt.v_ned
    c_gt = attitude_rotation(gt.attitude)
    c = bridge(c_gt, gt.time, path, dvl_time, latitude)
    v_b = c_gt.inv().apply(gt.v_ned)
    v_b = np.stack([np.interp(dvl_time, gt.time, v_b[:, j]) for j in range(3)], 1)
    return euler(c), c.apply(v_b)


def _read(folder: Path, n: int):
    run = Path(folder) / f"Trajectory{n}"
    files = [run / f"{kind}_trajectory{n}.csv" for kind in ("IMU", "DVL", "GT")]
    return files, [
        read_csv_columns(f, (TIME_COLUMN, *cols), increasing=TIME_COLUMN)
        for f, cols in zip(files, (AKIT_IMU_COLUMNS, AKIT_DVL_COLUMNS, AKIT_GT_COLUMNS))
    ]


def load_akit_run(folder, n: int, correction: FrameCorrection = AKIT_FIRST_UPLOAD) -> AkitRun:
    """Run n from ``folder``/TrajectoryN/{IMU,DVL,GT}_trajectoryN.csv (``folder``: the repository's
    Data folder). Keeps the DVL samples whose (corrected) time lies within the GT and IMU records."""
    (imu_f, dvl_f, gt_f), (imu, dvl, gt) = _read(folder, n)
    lat, lon, layout = _lat_lon(gt_f, gt[:, 1], gt[:, 2])
    if correction.gt_layout is not None and layout != correction.gt_layout:
        raise DataError(
            gt_f,
            "Longitude [rad] / Latitude [rad]",
            f"these GT columns have the {layout!r} layout, but correction {correction.name!r} was measured "
            f"on {correction.gt_layout!r} files (the later upstream commit 42af1b1 also negated the GT "
            "pitch and rotated the DVL, so this correction would apply twice): download the first upload "
            "(download.akit.base_url at commit c2168ed, the default) or measure a correction for these "
            "files (research/akit/akit_frames.py, docs/frames.md)",
        )
    imu_v, gt_att, dvl_v = apply_correction(imu[:, 1:], gt[:, 7:10], dvl[:, 1:], correction)
    imu_time = _clock(imu[:, 0], correction.imu_rate_hz, 0.0)
    dvl_time = _clock(dvl[:, 0], correction.dvl_rate_hz, correction.dvl_time_offset_s)
    gt_time = _clock(gt[:, 0], correction.gt_rate_hz, gt_time_offset(correction, n, gt_f))
    track = GtTrack(gt_time, np.stack([lat, lon, gt[:, 3]], 1), gt[:, 4:7], gt_att)
    keep = (dvl_time >= max(gt_time[0], imu_time[0])) & (dvl_time <= min(gt_time[-1], imu_time[-1]))
    if keep.sum() < 20:
        raise DataError(
            dvl_f,
            TIME_COLUMN,
            f"only {keep.sum()} DVL samples lie within the GT record "
            f"[{gt_time[0]:.3f}, {gt_time[-1]:.3f}] s: check the clock model",
        )
    latitude = float(np.mean(lat))
    attitude, gt_v = _on_dvl_times(track, dvl_time[keep], GyroPath.integrate(imu_v[:, 3:], imu_time), latitude)
    return AkitRun(
        run=n,
        correction=correction.name,
        imu=imu_v,
        imu_time=imu_time,
        dvl_v=dvl_v[keep],
        dvl_time=dvl_time[keep],
        attitude=attitude,
        gt_v_ned=gt_v,
        latitude=latitude,
        gravity=normal_gravity(latitude, float(np.mean(gt[:, 3]))),
        mounting=DvlMounting(0.0, correction.dvl_lever_arm_m),
        gt_lever_arm_m=correction.gt_lever_arm_m,
        gt_layout=layout,
        gt=track,
    )


# ---------------------------------------------------------------- analyses (research/akit/akit_frames.py)


def _rms(x) -> list[float]:
    return [float(v) for v in np.atleast_1d(np.sqrt(np.mean(np.asarray(x) ** 2, 0)))]


def gyro_window_error(run: AkitRun, seconds: float, gyro_signs=(1.0, 1.0, 1.0), pitch_sign: float = 1.0) -> dict:
    """The gyro (optionally re-signed) propagates the GT attitude from GT sample a to a + seconds
    (every 5th sample): RMS error against the GT there [deg], as one angle and per Euler angle."""
    gt = run.gt
    att = gt.attitude * [1.0, pitch_sign, 1.0]
    path = GyroPath.integrate(run.imu[:, 3:] * np.asarray(gyro_signs, dtype=float), run.imu_time)
    m = int(round(seconds / np.median(np.diff(gt.time))))
    a = np.flatnonzero((gt.time >= run.imu_time[0]) & (np.roll(gt.time, -m) <= run.imu_time[-1]))
    a = a[(a + m < len(gt.time))][::5]
    c = attitude_rotation(att)
    pred = (
        earth_turn(gt.time[a + m] - gt.time[a], run.latitude)
        * c[a]
        * path.at(gt.time[a]).inv()
        * path.at(gt.time[a + m])
    )
    d_euler = np.angle(np.exp(1j * (euler(pred) - att[a + m])))  # wrapped to (-pi, pi]
    return {
        "angle_deg": float(np.degrees(_rms((pred.inv() * c[a + m]).magnitude())[0])),
        "roll_pitch_yaw_deg": [float(np.degrees(v)) for v in _rms(d_euler)],
        "windows": int(len(a)),
    }


def dvl_vs_gt(run: AkitRun, min_turn_dps: float = 3.0) -> dict:
    """DVL minus the GT velocity in body axes at the DVL times: raw residual, the lever arm l (DVL minus
    GT velocity point) of v_dvl - C_bn v_gt = w x l + const fitted over the turns (|yaw rate| >
    min_turn_dps), the share of the lateral variance in the turns it explains, and the yaw that
    best maps the GT body velocity on the lever-arm-corrected DVL (over all samples)."""
    c = attitude_rotation(run.attitude)
    v_gt = c.inv().apply(run.gt_v_ned)
    w = run.imu[np.clip(np.searchsorted(run.imu_time, run.dvl_time), 0, len(run.imu_time) - 1), 3:]
    d = run.dvl_v - v_gt
    turns = np.abs(np.degrees(w[:, 2])) > min_turn_dps
    a = np.concatenate([np.cross(w[turns][:, None, :], -np.eye(3)), np.broadcast_to(np.eye(3), (turns.sum(), 3, 3))], 2)
    x, *_ = np.linalg.lstsq(a.reshape(-1, 6), d[turns].reshape(-1), rcond=None)
    lever, offset = x[:3], x[3:]
    after = d - np.cross(w, lever)
    lateral = after[turns, 1] - offset[1]
    turn_v = np.cross([0.0, 0.0, 1.0], v_gt)  # d(Rz(a) v)/da at a = 0
    yaw = float(np.sum(after * turn_v) / np.sum(turn_v * turn_v))
    return {
        "raw_rms_mps": _rms(d),
        "lever_arm_m": [float(v) for v in lever],
        "offset_mps": [float(v) for v in offset],
        "turn_samples": int(turns.sum()),
        "lateral_var_explained": float(1 - np.var(lateral) / np.var(d[turns, 1])),
        "after_rms_mps": _rms(after - offset),
        "yaw_dvl_from_gt_deg": float(np.degrees(yaw)),
    }
