"""Pair each DVL sample with its one-second IMU window (accelerometer and gyroscope, 3 x 100 each).

Alignment rule (``window.alignment``), by time stamps on the common clock of a mission:
- ``forward`` (the paper's and the BeamsNet code's pairing): the ``length`` IMU samples starting at
  the first IMU sample at or after the DVL time, i.e. the second *after* the DVL sample. For BeamsNet
  layout data (DVL n at n s, IMU k at k/100 s) that is exactly IMU samples 100n..100n+99.
- ``causal``: the ``length`` IMU samples ending at the last IMU sample at or before the DVL time, i.e.
  the second *before* the DVL sample: what a vehicle has in real time when the ping arrives.
With ``window.gravity: remove`` gravity's projection at the ping (from the attitude channel: roll and
pitch) is subtracted from the window's accelerometer samples (``physics.gravity.remove_gravity``;
docs/training.md "Gravity"); the networks trained on such windows record it (``model.input_gravity``)
and predict applies the same with the recording's attitude channel. The paper feeds the raw specific
force (``keep``, the default).
A DVL sample whose window is not complete inside its own mission (start or end of a recording, an IMU
gap, a run with a missing IMU row) is dropped and counted. All of this is vectorised with
``np.searchsorted`` and one fancy-index gather; the only Python loop is over missions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import require
from ..errors import DataError
from ..physics.gravity import is_earth_gravity, remove_gravity
from .rawdata import RawSplit

ALIGNMENTS = ("forward", "causal")
GRAVITY = ("keep", "remove")
TIME_TOL = 1e-6  # s: time stamps read from CSV carry rounding noise
GAP_STEPS = 1.5  # an IMU step longer than this many periods is a missing row


@dataclass
class WindowConfig:
    alignment: str = "forward"
    length: int = 100  # IMU samples per window (1 s at 100 Hz)
    rate_hz: float = 100.0
    max_jitter: float = 0.05  # allowed relative deviation of a window's span from (length-1)/rate
    gravity: str = "keep"  # keep: the raw specific force (the paper) | remove: minus gravity at the ping's attitude
    gravity_mps2: float | None = None  # g for gravity: remove; None: the vehicle's (data/raw/meta.json)

    def check(self) -> None:
        require(self.alignment in ALIGNMENTS, "alignment", f"must be one of {list(ALIGNMENTS)}, got {self.alignment!r}")
        require(self.gravity in GRAVITY, "gravity", f"must be one of {list(GRAVITY)}, got {self.gravity!r}")
        require(
            self.gravity_mps2 is None or is_earth_gravity(self.gravity_mps2),
            "gravity_mps2",
            f"must be null (the vehicle's, data/raw/meta.json) or Earth's gravity in [9.7, 9.9] m/s^2, got {self.gravity_mps2}",
        )
        require(self.length >= 2, "length", f"must be >= 2 samples, got {self.length}")
        require(self.rate_hz > 0, "rate_hz", f"must be > 0, got {self.rate_hz}")
        require(0 <= self.max_jitter < 1, "max_jitter", f"must be in [0, 1), got {self.max_jitter}")


def window_starts(imu_time: np.ndarray, dvl_time: np.ndarray, cfg: WindowConfig) -> tuple[np.ndarray, np.ndarray]:
    """For one mission: index of the first IMU sample of each DVL sample's window, and a validity mask."""
    L, m = cfg.length, len(imu_time)
    if cfg.alignment == "forward":
        start = np.searchsorted(imu_time, dvl_time - TIME_TOL, side="left")
    else:
        start = np.searchsorted(imu_time, dvl_time + TIME_TOL, side="right") - L
    valid = (start >= 0) & (start + L <= m)
    s = np.clip(start, 0, max(m - L, 0))
    dt = 1.0 / cfg.rate_hz
    if m >= L:
        # No gap inside the window, and the window touches the DVL time (within one IMU period).
        span = imu_time[s + L - 1] - imu_time[s]
        valid &= np.abs(span - (L - 1) * dt) <= cfg.max_jitter * (L - 1) * dt + TIME_TOL
        # the span alone lets up to 4 missing rows through (each adds one period, the tolerance is ~5):
        # no step inside the window may be a missing row (> 1.5 periods: a jittery clock still passes)
        missing_row = np.r_[0, np.cumsum(np.diff(imu_time) > GAP_STEPS * dt)]
        valid &= missing_row[s + L - 1] == missing_row[s]
        edge = imu_time[s] - dvl_time if cfg.alignment == "forward" else dvl_time - imu_time[s + L - 1]
        valid &= (edge >= -TIME_TOL) & (edge < dt * (1 + cfg.max_jitter))
    else:
        valid[:] = False
    return s, valid


def removed_gravity(cfg: WindowConfig) -> float:
    """The g [m/s^2] a window rule removes from the accelerometer (0: none); ``model.input_gravity``.
    ``cfg.gravity_mps2`` must be resolved (not None) when gravity is removed."""
    if cfg.gravity != "remove":
        return 0.0
    if cfg.gravity_mps2 is None:
        raise ValueError("window.gravity_mps2 unresolved: set it, or take the vehicle's (cli/window.py)")
    return float(cfg.gravity_mps2)


def make_windows(
    raw: RawSplit, beams_ref: np.ndarray, beams_meas: np.ndarray, cfg: WindowConfig, where: str = "raw split"
) -> tuple[dict, int]:
    """RawSplit + its synthesized beams -> (dict of window arrays as in docs/architecture.md, dropped count)."""
    assert_contiguous_missions(raw, where)
    L = cfg.length
    rows, starts = [], []
    for mission in raw.missions():
        imu_sel = np.flatnonzero(raw.imu_mission == mission)
        dvl_sel = np.flatnonzero(raw.dvl_mission == mission)
        if len(imu_sel) == 0:  # DVL pings without any IMU sample: no window, all dropped
            continue
        s, valid = window_starts(raw.imu_time[imu_sel], raw.dvl_time[dvl_sel], cfg)
        rows.append(dvl_sel[valid])
        starts.append(imu_sel[0] + s[valid])  # missions are contiguous blocks of the IMU arrays
    rows_a, starts_a = np.concatenate(rows), np.concatenate(starts)
    acc, gyro = gather_windows(raw.imu, starts_a, L)
    if cfg.gravity == "remove":
        att = None if raw.dvl_attitude is None else raw.dvl_attitude[rows_a]
        if att is None or not np.isfinite(att[:, :2]).all():
            raise DataError(
                where,
                "dvl_attitude",
                "window.gravity: remove needs roll and pitch at every windowed DVL "
                "ping (this source has no attitude channel or gaps in it); use keep",
            )
        acc = remove_gravity(acc, att, removed_gravity(cfg))
    out = {
        "acc": acc,
        "gyro": gyro,
        "v": raw.dvl_v[rows_a].astype(np.float32),
        "beams_ref": beams_ref[rows_a].astype(np.float32),
        "beams_meas": beams_meas[rows_a].astype(np.float32),
        "time": raw.dvl_time[rows_a].astype(np.float64),
        "mission": raw.dvl_mission[rows_a].astype(np.int64),
    }
    return out, int(len(raw.dvl_v) - len(rows_a))


def gather_windows(imu: np.ndarray, starts: np.ndarray, length: int) -> tuple[np.ndarray, np.ndarray]:
    """(acc, gyro), each (K, 3, length) float32, of the windows starting at the IMU rows ``starts``.

    Gathered channel by channel straight into (K, 3, L) (channels first, as Conv1d wants): cheaper
    than gathering (K, L, 6) and transposing the copy."""
    idx = np.asarray(starts)[:, None] + np.arange(length)  # (K, L) IMU rows of each window
    acc, gyro = (np.empty((len(idx), 3, length), np.float32) for _ in range(2))
    for c in range(6):
        (acc if c < 3 else gyro)[:, c % 3] = imu[:, c][idx]
    return acc, gyro


def assert_contiguous_missions(raw: RawSplit, where: str) -> None:
    """make_windows assumes each mission is one contiguous block of the IMU arrays."""
    for name, mis in (("imu_mission", raw.imu_mission), ("dvl_mission", raw.dvl_mission)):
        blocks = mis[np.r_[0, np.flatnonzero(np.diff(mis)) + 1]]  # mission id of each run of equal ids
        if len(blocks) != len(np.unique(blocks)):
            raise DataError(where, name, "each mission must be one contiguous block of samples")


def norm_stats(train: dict) -> dict:
    """Per-channel mean/std of the training split only (used when model.normalize is on)."""
    f = lambda a, axes: [float(x) for x in a.astype(np.float64).mean(axis=axes)]
    g = lambda a, axes: [float(max(x, 1e-8)) for x in a.astype(np.float64).std(axis=axes)]
    return {
        "acc_mean": f(train["acc"], (0, 2)),
        "acc_std": g(train["acc"], (0, 2)),
        "gyro_mean": f(train["gyro"], (0, 2)),
        "gyro_std": g(train["gyro"], (0, 2)),
        "beams_mean": f(train["beams_meas"], 0),
        "beams_std": g(train["beams_meas"], 0),
        "n": int(len(train["v"])),
    }


def split_summary(windows: dict, dropped: int) -> dict:
    speed = np.linalg.norm(windows["v"].astype(np.float64), axis=1)
    return {
        "count": int(len(speed)),
        "dropped": dropped,
        "mean_speed": float(speed.mean()) if len(speed) else float("nan"),
        "missions": sorted(int(m) for m in np.unique(windows["mission"])),
    }
