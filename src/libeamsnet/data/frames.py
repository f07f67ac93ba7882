"""Frames and explicit sign/clock corrections (docs/frames.md).

Conventions (those of the filter and the simulator):

- body: x forward, y starboard, z down. IMU rows: acc x, y, z [m/s^2] (specific force; at rest
  [0, 0, -g]), gyro x, y, z [rad/s] (angular rate w.r.t. inertial space, Earth rate included);
- navigation frame: local NED; attitude rows roll, pitch, yaw [rad], ZYX: C_nb = Rz(yaw) Ry(pitch) Rx(roll);
- DVL: velocity over ground in the DVL frame, whose x-y axes are rotated ``DvlMounting.yaw_deg`` about
  body z (v_body = Rz(yaw) v_dvl), measured at ``lever_arm_m`` (DVL minus IMU, body): v_dvl = v_imu + w x l.

A correction is never applied silently: it is a named ``FrameCorrection`` the caller passes, and the
checks say which correction looks missing. Rotation helpers: ``physics.rotations``; the consistency checks:
``nav.consistency`` and ``nav.verdicts``; A-KIT loading (clock model, column layouts): ``data.akit``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..physics.rotations import rz


@dataclass(frozen=True)
class FrameCorrection:
    """What to change in a data set before fusion; every field defaults to "leave as is".

    ``imu_signs`` / ``attitude_signs`` multiply the IMU columns (acc x, y, z, gyro x, y, z) and the
    attitude angles (roll, pitch, yaw). ``dvl_yaw_deg`` rotates the DVL velocity about z: v <- Rz(a) v.
    The lever arms are not applied to the data (that needs the rate at each DVL time); they travel with
    it to the checks and the filter. The clock fields (used by ``data.akit.load_akit_run``) replace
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
    # the A-KIT GT column layout these values were measured on ("first-upload" | "later"); None: any.
    # The later upstream files also differ in pitch sign and DVL rotation, so the wrong preset would
    # correct them twice: data.akit refuses a mismatch.
    gt_layout: str | None = None


NONE = FrameCorrection("none")  # identity: the simulator's data and anything already in these conventions

# The A-KIT first upload (ansfl/A-KIT c2168ed), runs 1-9, every value measured by research/akit/akit_frames.py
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
    imu_rate_hz=100.0,
    dvl_rate_hz=1.0,
    gt_rate_hz=1.0,
    dvl_time_offset_s=1.030,
    gt_time_offsets_s=(
        (1, -0.415),
        (2, -0.455),
        (3, -0.465),
        (4, -0.425),
        (5, 0.495),
        (6, 0.435),
        (7, -0.435),
        (8, -0.415),
        (9, -0.405),
    ),
    gt_layout="first-upload",
)


@dataclass(frozen=True)
class DvlMounting:
    """How the DVL sits on the body: v_body = Rz(yaw_deg) v_dvl, at lever_arm_m (DVL minus IMU, body)."""

    yaw_deg: float = 0.0
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


def apply_correction(imu, attitude, dvl_v, correction: FrameCorrection):
    """(imu (M, 6), attitude (N, 3), dvl_v (N, 3)) with the correction's signs and DVL rotation; new arrays."""
    imu = np.asarray(imu, dtype=float) * np.asarray(correction.imu_signs, dtype=float)
    attitude = np.asarray(attitude, dtype=float) * np.asarray(correction.attitude_signs, dtype=float)
    dvl_v = np.asarray(dvl_v, dtype=float) @ rz(correction.dvl_yaw_deg).T
    return imu, attitude, dvl_v


PRESETS = {c.name: c for c in (NONE, AKIT_FIRST_UPLOAD)}  # the names params.yaml uses (download.akit.correction)
