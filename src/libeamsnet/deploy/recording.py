"""A recording: one continuous mission as a vehicle logs it, read from .npz or two CSV files.

IMU samples at 100 Hz (acc x, y, z [m/s^2], gyro x, y, z [rad/s], body frame) with time stamps, and DVL
samples with four measured beam velocities [m/s] each, a missing beam being NaN, with time stamps on
the same clock (docs/usage.md has the file formats). Optionally an attitude channel (roll, pitch, yaw
[rad] at the DVL samples: npz key ``attitude`` (N, 3), or DVL CSV columns ``roll, pitch, yaw``) for
the INS/DVL filter and the history networks.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..io import atomic_path, csv_has_columns, load_npz, read_csv_columns, save_npz

IMU_COLUMNS = ("acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z")
BEAM_COLUMNS = ("beam_1", "beam_2", "beam_3", "beam_4")
ATTITUDE_COLUMNS = ("roll", "pitch", "yaw")
# the units a CSV header may name in brackets (``acc_x [m/s^2]``); another (``[g]``, ``[deg/s]``) is refused
UNITS = {
    "time": ("s",),
    **{c: ("m/s^2", "m/s2", "m/s²", "ms^-2") for c in IMU_COLUMNS[:3]},
    **{c: ("rad/s",) for c in IMU_COLUMNS[3:]},
    **{c: ("m/s",) for c in BEAM_COLUMNS},
    **{c: ("rad",) for c in ATTITUDE_COLUMNS},
}


@dataclass
class Recording:
    """One mission: ``imu`` (M, 6) acc xyz + gyro xyz, ``imu_time`` (M,) s, ``beams`` (N, 4) m/s with
    NaN for a missing beam, ``dvl_time`` (N,) s on the IMU's clock."""

    imu: np.ndarray
    imu_time: np.ndarray
    beams: np.ndarray
    dvl_time: np.ndarray
    source: str = "<memory>"
    attitude: np.ndarray | None = None  # (N, 3) roll, pitch, yaw [rad] at the DVL samples; NaN row = none

    def validate(self, rate_hz: float = 100.0, max_jitter: float = 0.05) -> Recording:
        """Structural checks (DataError naming the source and the field); per-sample problems (NaN
        IMU values, out-of-range beams) are left for the flags."""
        where = self.source
        arrays = {}
        for name in ("imu", "imu_time", "beams", "dvl_time"):
            try:
                arrays[name] = np.asarray(getattr(self, name), dtype=np.float64)
            except (TypeError, ValueError) as e:
                raise DataError(where, name, f"is not numeric ({e})") from None
        imu, imu_t, beams, dvl_t = arrays["imu"], arrays["imu_time"], arrays["beams"], arrays["dvl_time"]
        if imu.ndim != 2 or imu.shape[1] != 6:
            raise DataError(where, "imu", f"expected shape (M, 6) = acc x, y, z, gyro x, y, z, got {imu.shape}")
        if imu_t.shape != (len(imu),):
            raise DataError(where, "imu_time", f"expected shape ({len(imu)},) to match imu, got {imu_t.shape}")
        if beams.ndim != 2 or beams.shape[1] != 4:
            raise DataError(where, "beams", f"expected shape (N, 4) = beams 1..4 (NaN = missing), got {beams.shape}")
        if dvl_t.shape != (len(beams),):
            raise DataError(where, "dvl_time", f"expected shape ({len(beams)},) to match beams, got {dvl_t.shape}")
        if len(beams) == 0:
            raise DataError(where, "beams", "is empty (no DVL sample)")
        if len(imu) == 0:
            raise DataError(where, "imu", "is empty (no IMU sample)")
        if self.attitude is not None:
            att = np.asarray(self.attitude, dtype=np.float64)
            if att.shape != (len(beams), 3):
                raise DataError(
                    where,
                    "attitude",
                    f"expected shape ({len(beams)}, 3) = roll, pitch, yaw [rad] per DVL sample, got {att.shape}",
                )
            if np.isinf(att).any():
                raise DataError(where, "attitude", "holds inf (NaN marks a DVL sample without attitude)")
            for k, (name, limit) in enumerate((("roll", np.pi), ("pitch", np.pi / 2))):  # yaw may be unwrapped
                over = np.abs(att[:, k]) > limit + 1e-6
                if over.any():
                    i = int(np.argmax(over))
                    raise DataError(
                        where,
                        f"attitude {name}",
                        f"{att[i, k]:g} at DVL sample {i} is beyond +-{limit:.4g} "
                        "rad: the attitude must be in radians (degrees?)",
                    )
            self.attitude = None if np.isnan(att).all() else att
        for name, t in (("imu_time", imu_t), ("dvl_time", dvl_t)):
            if not np.isfinite(t).all():
                raise DataError(where, name, f"holds NaN/inf (first at index {int(np.argmax(~np.isfinite(t)))})")
        for name, t in (("imu_time", imu_t), ("dvl_time", dvl_t)):
            step = np.diff(t)
            if np.any(step <= 0):
                k = int(np.argmax(step <= 0)) + 1
                raise DataError(where, name, f"must increase strictly: sample {k} ({t[k]} s) after {t[k - 1]} s")
        d = np.diff(imu_t)
        if len(d):
            dt = float(np.median(d))
            if abs(dt * rate_hz - 1.0) > max_jitter:
                raise DataError(
                    where,
                    "imu_time",
                    f"the IMU must be at {rate_hz:g} Hz: median sample interval is {dt:.6g} s ({1 / dt:.4g} Hz)",
                )
        self.imu, self.imu_time, self.beams, self.dvl_time = imu, imu_t, beams, dvl_t
        return self


def read_recording(path: str | os.PathLike, dvl_path: str | os.PathLike | None = None) -> Recording:
    """A recording from ``.npz`` (keys ``imu`` (M, 6) [or ``acc`` and ``gyro`` (M, 3)], ``imu_time``,
    ``beams`` (N, 4), ``dvl_time``) or from two CSV files: ``path`` = the IMU CSV (columns ``time,
    acc_x, acc_y, acc_z, gyro_x, gyro_y, gyro_z``) and ``dvl_path`` = the DVL CSV (``time, beam_1,
    beam_2, beam_3, beam_4``, an empty cell or ``nan`` = missing beam). Validated."""
    path = Path(path)
    if path.suffix.lower() == ".npz":
        if dvl_path is not None:
            raise DataError(path, "dvl", "an .npz recording holds the beams itself; give no DVL file")
        z = load_npz(path)
        if "imu" not in z and "acc" in z and "gyro" in z:
            acc, gyro = z["acc"], z["gyro"]
            if acc.ndim != 2 or acc.shape[1:] != (3,) or gyro.shape != acc.shape:
                raise DataError(path, "acc/gyro", f"expected two (M, 3) arrays, got {acc.shape} and {gyro.shape}")
            z["imu"] = np.concatenate([acc, gyro], axis=1)
        missing = [k for k in ("imu", "imu_time", "beams", "dvl_time") if k not in z]
        if missing:
            raise DataError(
                path,
                missing[0],
                f"missing array (the file has {sorted(z)}; a recording needs imu "
                "(M, 6), imu_time (M,), beams (N, 4), dvl_time (N,))",
            )
        return Recording(z["imu"], z["imu_time"], z["beams"], z["dvl_time"], str(path), z.get("attitude")).validate()
    if path.suffix.lower() == ".csv":
        if dvl_path is None:
            raise DataError(
                path,
                "dvl",
                "a CSV recording is two files: the IMU CSV and the DVL (beams) CSV "
                "(libeamsnet predict --input imu.csv --dvl dvl.csv)",
            )
        imu = read_csv_columns(path, ("time", *IMU_COLUMNS), allow_nan=True, units=UNITS)
        with_att = csv_has_columns(dvl_path, ATTITUDE_COLUMNS)
        dvl = read_csv_columns(
            Path(dvl_path), ("time", *BEAM_COLUMNS, *ATTITUDE_COLUMNS[: 3 * with_att]), allow_nan=True, units=UNITS
        )
        return Recording(
            imu[:, 1:], imu[:, 0], dvl[:, 1:5], dvl[:, 0], f"{path} + {dvl_path}", dvl[:, 5:8] if with_att else None
        ).validate()
    raise DataError(path, "file", "expected a .npz recording or an IMU .csv with a DVL .csv (docs/usage.md)")


def write_recording_csv(rec: Recording, imu_path: str | os.PathLike, dvl_path: str | os.PathLike) -> None:
    """The two-CSV form of a recording (the reader's column names; NaN beams as empty cells)."""
    import pandas as pd

    imu = pd.DataFrame(np.column_stack([rec.imu_time, rec.imu]), columns=["time", *IMU_COLUMNS])
    att = [] if rec.attitude is None else [rec.attitude]
    dvl = pd.DataFrame(
        np.column_stack([rec.dvl_time, rec.beams, *att]),
        columns=["time", *BEAM_COLUMNS, *ATTITUDE_COLUMNS[: 3 * len(att)]],
    )
    for frame, p in ((imu, imu_path), (dvl, dvl_path)):
        with atomic_path(p, suffix=".csv") as tmp:
            frame.to_csv(tmp, index=False, float_format="%.9g")


def save_recording(rec: Recording, path: str | os.PathLike) -> None:
    att = {} if rec.attitude is None else {"attitude": np.asarray(rec.attitude, np.float64)}
    save_npz(
        path,
        imu=np.asarray(rec.imu, np.float64),
        imu_time=np.asarray(rec.imu_time, np.float64),
        beams=np.asarray(rec.beams, np.float64),
        dvl_time=np.asarray(rec.dvl_time, np.float64),
        **att,
    )


def recording_from_split(raw, beams_meas: np.ndarray, mission: int | None = None) -> Recording:
    """One mission of a pipeline split (``rawdata.RawSplit`` + its ``data/beams`` ``beams_meas``) as
    a recording with all four beams present (set beams to NaN to simulate dropouts)."""
    mission = raw.missions()[0] if mission is None else int(mission)
    imu_sel, dvl_sel = raw.imu_mission == mission, raw.dvl_mission == mission
    if not dvl_sel.any():
        raise DataError("<split>", "mission", f"mission {mission} not in the split (has {raw.missions()})")
    att = None if raw.dvl_attitude is None else raw.dvl_attitude[dvl_sel]
    return Recording(
        raw.imu[imu_sel],
        raw.imu_time[imu_sel],
        np.asarray(beams_meas, np.float64)[dvl_sel],
        raw.dvl_time[dvl_sel],
        f"mission {mission}",
        att,
    ).validate()
