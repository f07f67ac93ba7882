"""The one in-memory / on-disk form every data source produces (output of the ``download`` stage).

A split is a set of missions. For each one: IMU samples (accelerometer [m/s^2] and gyroscope [rad/s],
body frame, 100 Hz) with time stamps, and reference DVL velocities [m/s] (DVL frame, ~1 Hz) with time
stamps. Arrays of all missions of the split are concatenated; ``*_mission`` tells them apart.
Optionally the attitude channel a vehicle has (an AHRS or its INS: roll, pitch, yaw [rad] at the DVL
samples, ``dvl_attitude``), which the INS/DVL filter fuses; the windows do not use it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..io import load_npz, save_npz

SPLITS = ("train", "val", "test")
IMU_RATE_HZ = 100.0


@dataclass
class RawSplit:
    imu: np.ndarray  # (M, 6) float64: acc x, y, z, gyro x, y, z
    imu_time: np.ndarray  # (M,) float64 seconds, increasing within a mission
    imu_mission: np.ndarray  # (M,) int64
    dvl_v: np.ndarray  # (N, 3) float64 reference DVL velocity, DVL frame
    dvl_time: np.ndarray  # (N,) float64 seconds, same clock as imu_time
    dvl_mission: np.ndarray  # (N,) int64
    dvl_attitude: np.ndarray | None = None  # (N, 3) roll, pitch, yaw [rad] at the DVL times, or absent

    def validate(self, where: str = "<memory>") -> RawSplit:
        """Shapes, dtypes, finiteness, monotonic time within each mission. Raises DataError."""
        m, n = len(self.imu), len(self.dvl_v)
        checks = [
            ("imu", self.imu, (m, 6)),
            ("imu_time", self.imu_time, (m,)),
            ("imu_mission", self.imu_mission, (m,)),
            ("dvl_v", self.dvl_v, (n, 3)),
            ("dvl_time", self.dvl_time, (n,)),
            ("dvl_mission", self.dvl_mission, (n,)),
        ]
        if self.dvl_attitude is not None:
            checks.append(("dvl_attitude", self.dvl_attitude, (n, 3)))
        for name, arr, shape in checks:
            if not isinstance(arr, np.ndarray) or arr.shape != shape:
                raise DataError(where, name, f"expected shape {shape}, got {getattr(arr, 'shape', type(arr))}")
            if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
                raise DataError(where, name, f"expected a numeric dtype, got {arr.dtype}")
            if np.issubdtype(arr.dtype, np.floating) and not np.isfinite(arr).all():
                bad = np.argwhere(~np.isfinite(arr))[0]
                raise DataError(where, name, f"holds NaN/inf (first at index {tuple(int(i) for i in bad)})")
        if n == 0 or m == 0:
            raise DataError(where, "dvl_v" if n == 0 else "imu", "is empty")
        for name, t, mis in (
            ("imu_time", self.imu_time, self.imu_mission),
            ("dvl_time", self.dvl_time, self.dvl_mission),
        ):
            same = mis[1:] == mis[:-1]
            if np.any(np.diff(t)[same] <= 0):
                raise DataError(where, name, "time stamps must increase strictly within a mission")
        return self

    def missions(self) -> list[int]:
        return sorted(int(i) for i in np.unique(self.dvl_mission))

    def mission_imu(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        """(imu, imu_time) of mission ``m``, selected once and kept (the outage benchmark asks for each
        mission hundreds of times; a mask over every IMU sample and its copy each time took ~1.5 s)."""
        cache = self.__dict__.setdefault("_mission_imu", {})
        if m not in cache:
            sel = self.imu_mission == m
            cache[m] = (self.imu[sel], self.imu_time[sel])
        return cache[m]


def save_split(path: str | Path, split: RawSplit) -> None:
    split.validate(str(path))
    save_npz(path, **{k: getattr(split, k) for k in RawSplit.__dataclass_fields__ if getattr(split, k) is not None})


def load_split(path: str | Path) -> RawSplit:
    z = load_npz(path, {"imu": 2, "imu_time": 1, "imu_mission": 1, "dvl_v": 2, "dvl_time": 1, "dvl_mission": 1})
    split = RawSplit(**{k: z[k] for k in RawSplit.__dataclass_fields__ if k in z})
    return split.validate(str(path))


VEHICLE_KEYS = ("dvl_mounting_yaw_deg", "dvl_lever_arm_m", "latitude_deg", "gravity_mps2", "earth_rate")


def load_vehicle(raw_dir: str | Path) -> dict:
    """The ``vehicle`` block of ``raw_dir``/meta.json (written by the download stage: what the filter must
    know of the vehicle); every failure is a DataError naming the file and the key."""
    path = Path(raw_dir) / "meta.json"
    if not path.is_file():
        raise DataError(path, "file", "does not exist: rerun the download stage (dvc repro download)")
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DataError(path, "file", f"is not valid JSON ({e}): rerun the download stage") from None
    vehicle = meta.get("vehicle") if isinstance(meta, dict) else None
    if not isinstance(vehicle, dict):
        raise DataError(path, "vehicle", f"expected a mapping with {', '.join(VEHICLE_KEYS)}, got {vehicle!r}")
    missing = [k for k in VEHICLE_KEYS if k not in vehicle]
    if missing:
        raise DataError(path, f"vehicle.{missing[0]}", f"is missing (expected the keys {', '.join(VEHICLE_KEYS)})")
    return vehicle


def from_beamsnet_arrays(
    imu_in: np.ndarray,
    v: np.ndarray,
    mission: int | np.ndarray = 0,
    t0: float = 0.0,
    where: str = "<memory>",
    attitude: np.ndarray | None = None,
) -> RawSplit:
    """BeamsNet on-disk arrays -> RawSplit. ``imu_in`` is (3, N*100, 2) (axis, sample, sensor 0=acc
    1=gyro), ``v`` is (3, N), ``attitude`` (3, N) if the folder has one. DVL sample n gets time t0+n and IMU sample k time t0+k/100, so the
    paper's pairing (n <-> IMU 100n..100n+99) is the ``forward`` window rule of windowing.py."""
    if imu_in.ndim != 3 or imu_in.shape[0] != 3 or imu_in.shape[2] != 2:
        raise DataError(where, "IMU_in", f"expected shape (3, N*100, 2), got {imu_in.shape}")
    if v.ndim != 2 or v.shape[0] != 3:
        raise DataError(where, "V", f"expected shape (3, N), got {v.shape}")
    n = v.shape[1]
    if imu_in.shape[1] != 100 * n:
        raise DataError(
            where, "IMU_in", f"IMU length {imu_in.shape[1]} is not 100x the DVL length {n} (expected {100 * n} samples)"
        )
    imu = np.concatenate([imu_in[:, :, 0].T, imu_in[:, :, 1].T], axis=1).astype(np.float64)
    mis = np.broadcast_to(np.asarray(mission, dtype=np.int64), (n,)).copy()
    return RawSplit(
        imu=imu,
        imu_time=t0 + np.arange(100 * n) / IMU_RATE_HZ,
        imu_mission=np.repeat(mis, 100),
        dvl_v=v.T.astype(np.float64),
        dvl_time=t0 + np.arange(n, dtype=np.float64),
        dvl_mission=mis,
        dvl_attitude=None if attitude is None else np.asarray(attitude, dtype=np.float64).T.copy(),
    )
