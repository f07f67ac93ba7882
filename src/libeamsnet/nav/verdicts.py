"""Verdicts on a ``ConsistencyReport`` (docs/frames.md): the pass limits, the failing checks with the
likely cause of each (``failed_checks``) and ``require_consistent``, which raises a ``DataError``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DataError
from .consistency import ConsistencyReport

AKIT_HINT = "if these are A-KIT first-upload files, load them with correction=frames.AKIT_FIRST_UPLOAD"


@dataclass(frozen=True)
class ConsistencyLimits:
    """Pass limits, from research/akit/akit_frames.py (docs/frames.md): >= 3x the worst of the corrected A-KIT
    runs 1-9 and of the simulator (whose accelerometers have ~15x A-KIT's bias), gravity 2.6x."""

    gravity_deg: float = 0.3  # A-KIT 0.034, simulator 0.114; without the acc-y flip >= 1.56
    gyro_dps: float = 0.05  # A-KIT 0.0007, simulator 0.0016; without the gyro-y flip >= 0.53
    attitude_lag_s: float = 0.05  # A-KIT 1e-4, simulator 0; the A-KIT file times drift 0.0025 s/s
    dvl_mps: float = 0.03  # A-KIT 0.009, simulator 0.0007 (5 s horizon)
    dvl_yaw_deg: float = 1.0  # A-KIT 0.08 (0.28 without the preset's -0.2), simulator 0.003
    acc_bias_mps2: float = 0.05  # A-KIT 0.0015, simulator 0.020 (test-day bias draw)
    dvl_lag_s: float = 0.1  # A-KIT 0.016, simulator 0


DEFAULT_LIMITS = ConsistencyLimits()


_AXIS_PARTNER = {
    "acc-x": "pitch",
    "acc-y": "roll",
    "acc-z": "gravity sign (z up?)",
    "gyro-x": "roll",
    "gyro-y": "pitch",
    "gyro-z": "yaw",
}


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
        gravity = (
            f"{acc[0]} sign looks flipped (the gyro agrees with the attitude): {_flip_text(acc, 'deg')}"
            if not gyro_bad
            else f"the attitude's {partner} looks negated (the gyro disagrees with it "
            f"too) or {acc[0]} is flipped: {_flip_text(acc, 'deg')}"
        )
    if gyr:
        partner = _AXIS_PARTNER[gyr[0]]
        gyro = (
            f"{gyr[0]} sign looks flipped (the accelerometers agree with the attitude): {_flip_text(gyr, 'deg/s')}"
            if not grav_bad
            else f"the attitude's {partner} looks negated "
            f"(gravity fails too) or {gyr[0]} is flipped: {_flip_text(gyr, 'deg/s')}"
        )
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
    dvl = upstream or (
        f"the DVL looks rotated: {r.dvl_yaw_deg:+.2f} deg about z fits"
        if yaw_bad
        else _lag_hint("DVL", r.dvl_lag_s)
        if abs(r.dvl_lag_s) > lim.dvl_lag_s
        else "DVL and integrated accelerometers disagree (lever arm, scale factor, attitude?)"
    )
    return {
        "gravity_deg": gravity,
        "gyro_dps": gyro,
        "attitude_lag_s": lag,
        "dvl_mps": dvl,
        "dvl_yaw_deg": upstream
        or f"rotate the DVL velocity by {r.dvl_yaw_deg:+.2f} deg about z: pass the DVL "
        "mounting (DvlMounting.yaw_deg; the simulator's DVL is at 45 deg)",
        "acc_bias_mps2": upstream
        or "a constant accelerometer bias this large: a flipped accelerometer axis or the wrong gravity magnitude?",
        "dvl_lag_s": upstream or _lag_hint("DVL", r.dvl_lag_s),
    }


def failed_checks(report: ConsistencyReport, limits: ConsistencyLimits = DEFAULT_LIMITS) -> list[tuple[str, str]]:
    """[(check, "value > limit: likely cause"), ...] for every check over its limit, in report order."""
    values = {
        "gravity_deg": (report.gravity_deg, "deg"),
        "gyro_dps": (report.gyro_dps, "deg/s"),
        "attitude_lag_s": (report.attitude_lag_s, "s"),
        "dvl_mps": (report.dvl_mps, "m/s"),
        "dvl_yaw_deg": (report.dvl_yaw_deg, "deg"),
        "acc_bias_mps2": (float(np.linalg.norm(report.acc_bias_mps2)), "m/s^2"),
        "dvl_lag_s": (report.dvl_lag_s, "s"),
    }
    hints = _hints(report, limits)
    return [
        (name, f"{value:.3g} {unit} exceeds the limit {getattr(limits, name):g} {unit}: {hints[name]}")
        for name, (value, unit) in values.items()
        if abs(value) > getattr(limits, name)
    ]


def require_consistent(report: ConsistencyReport, limits: ConsistencyLimits = DEFAULT_LIMITS) -> None:
    """Raise DataError(where, failing checks, values, limits and likely causes) unless all checks pass."""
    failed = failed_checks(report, limits)
    if failed:
        problem = "; ".join(f"{name} = {text}" for name, text in failed)
        if any("flipped" in text or "time stamps" in text for _, text in failed):
            problem += f" ({AKIT_HINT})"
        raise DataError(report.where, ", ".join(name for name, _ in failed), problem)
