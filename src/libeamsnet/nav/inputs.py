"""The input checks of ``ekf.run_filter``: shapes, finite values, time stamps, IMU rate and gaps.

Bad input is a DataError naming the field and, where it is one sample, its index and time. NaN beams
are absent beams and NaN attitude rows are pings without an attitude update (both legitimate data);
+-inf anywhere, NaN in the IMU or in a time stamp are errors.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import DataError
from .config import FilterConfig

WHERE = "nav.ekf.run_filter"


@dataclass
class Inputs:
    imu: np.ndarray  # (M, 6) acc, gyro
    imu_time: np.ndarray  # (M,)
    dvl_time: np.ndarray  # (N,)
    beams: np.ndarray  # (S, N, 4), NaN = absent
    attitude: np.ndarray | None  # (N, 3) rad, NaN rows = no update
    ping_k: np.ndarray  # (N,) IMU sample at or before each ping
    ping_a: np.ndarray  # (N,) fraction of the increment ping_k -> ping_k + 1 before the ping
    notes: list[str] = field(default_factory=list)
    beam_var: np.ndarray | None = None  # (S, N, 4): NaN = a measured beam, else a pseudo-measurement's variance
    restart: np.ndarray | None = None  # (S, N, 4): where a pseudo-beam's error restarts, its prior variance
    restart_tau: np.ndarray | None = None  # (S, N, 4): its correlation time [s] there (inf: a constant)


def _float_array(name: str, x, shape: tuple) -> np.ndarray:
    """``shape`` with None for a free size."""
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DataError(WHERE, name, f"expected numbers, got {type(x).__name__} ({e})") from None
    if a.ndim != len(shape) or any(want is not None and got != want for got, want in zip(a.shape, shape)):
        want = "(" + ", ".join("n" if w is None else str(w) for w in shape) + ("," if len(shape) == 1 else "") + ")"
        raise DataError(WHERE, name, f"expected shape {want}, got {a.shape}")
    return a


def _times(name: str, t: np.ndarray) -> None:
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise DataError(WHERE, name, f"non-finite time {t[bad[0]]} at index {bad[0]}")
    step = np.diff(t)
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        i = bad[0] + 1
        raise DataError(WHERE, name, f"not strictly increasing at index {i} (t = {t[i]} after {t[i - 1]})")


def _imu(imu: np.ndarray, t: np.ndarray, cfg: FilterConfig, notes: list[str]) -> None:
    bad = np.flatnonzero(~np.isfinite(imu).all(axis=1))
    if bad.size:
        i = bad[0]
        raise DataError(WHERE, "imu", f"non-finite reading {imu[i].tolist()} at index {i} (t = {t[i]} s)")
    step = np.diff(t)
    nominal = 1.0 / cfg.imu_rate_hz
    med = float(np.median(step))
    if abs(med - nominal) > cfg.imu_rate_tolerance * nominal:
        raise DataError(
            WHERE,
            "imu_time",
            f"median step {med:.6g} s, expected {nominal:.6g} s "
            f"({cfg.imu_rate_hz:g} Hz +- {100 * cfg.imu_rate_tolerance:g} %)",
        )
    i = int(np.argmax(step))
    if step[i] > cfg.max_imu_gap_s:
        raise DataError(
            WHERE,
            "imu_time",
            f"gap of {step[i]:.6g} s after t = {t[i]} s (index {i}) exceeds max_imu_gap_s = {cfg.max_imu_gap_s} s",
        )
    gaps = np.flatnonzero(step > 1.5 * nominal)
    if gaps.size:
        notes.append(
            f"imu: {gaps.size} gap(s) longer than 1.5 IMU steps (longest {step[i]:.4g} s after "
            f"t = {t[i]} s), propagated over the true dt"
        )


def _beams(beams, n: int) -> np.ndarray:
    b = np.asarray(beams, dtype=np.float64)
    if b.ndim == 2:
        b = b[None]
    if b.ndim != 3 or b.shape[1:] != (n, 4) or b.shape[0] < 1:
        raise DataError(WHERE, "beams", f"expected shape (N, 4) or (S, N, 4) with N = {n} pings, got {b.shape}")
    inf = np.argwhere(np.isinf(b))
    if inf.size:
        s, p, i = inf[0]
        raise DataError(
            WHERE, "beams", f"infinite value in scenario {s}, ping {p}, beam {i + 1} (NaN marks an absent beam)"
        )
    return np.array(b, dtype=np.float64, order="C")  # a writeable copy: numba types read-only arrays apart


def _like_beams(name: str, x, shape: tuple) -> np.ndarray:
    """``x`` as float64 (S, N, 4) of the beams' ``shape`` ((N, 4) is scenario 0)."""
    v = np.asarray(x, dtype=np.float64)
    v = v[None] if v.ndim == 2 else v
    if v.shape != shape:
        raise DataError(WHERE, name, f"expected the beams' shape {shape[-2:]} or {shape}, got {v.shape}")
    return v


def _beam_var(beam_var, beams: np.ndarray) -> np.ndarray:
    """The variances of pseudo-measurements (regressed beams): NaN where a beam is measured."""
    if beam_var is None:
        return np.full(beams.shape, np.nan)
    v = _like_beams("beam_var", beam_var, beams.shape)
    bad = np.argwhere(~np.isnan(v) & ~(np.isfinite(v) & (v > 0)))
    if bad.size:
        s, p, i = bad[0]
        raise DataError(
            WHERE,
            "beam_var",
            f"scenario {s}, ping {p}, beam {i + 1}: {v[s, p, i]} (expected a positive "
            "variance in m^2/s^2, or NaN for a measured beam)",
        )
    return np.array(v, order="C")


def pseudo_restarts(beams: np.ndarray, beam_var: np.ndarray, bias_var) -> np.ndarray | None:
    """(S, N, 4): NaN, except at the first ping of each run of a beam's priors (pseudo-measurements, or
    pings inside an outage where the regression gave none), or where its prior changes: the prior
    variance of the constant error there. None without ``bias_var``."""
    if bias_var is None:
        return None
    b = _like_beams("bias_var", bias_var, beam_var.shape)
    measured = np.isfinite(beams) & np.isnan(beam_var)
    bad = np.argwhere((~np.isnan(b) & ~(np.isfinite(b) & (b >= 0))) | (np.isfinite(b) & measured))
    if bad.size:
        s, p, i = bad[0]
        raise DataError(
            WHERE,
            "bias_var",
            f"scenario {s}, ping {p}, beam {i + 1}: {b[s, p, i]} (expected a variance "
            ">= 0 in m^2/s^2 where the beam is not measured, NaN at a measured beam)",
        )
    prev_b = np.concatenate([np.full_like(b[:, :1], np.nan), b[:, :-1]], axis=1)
    start = np.isfinite(b) & ~(prev_b == b)  # NaN before (no pseudo or no prior) or another prior
    return np.ascontiguousarray(np.where(start, b, np.nan))


def restart_taus(bias_tau, restart: np.ndarray | None) -> np.ndarray | None:
    """(S, N, 4) correlation times of the pseudo-beam errors (``bias_tau``: None = inf, a constant error;
    a number; or an array like the beams, read where an error restarts). None without restarts."""
    if restart is None:
        return None
    if bias_tau is None:
        return np.full(restart.shape, np.inf)
    t = np.asarray(bias_tau, dtype=np.float64)
    t = np.broadcast_to(t, restart.shape) if t.ndim == 0 else _like_beams("bias_tau", t, restart.shape)
    bad = np.argwhere(np.isfinite(restart) & ~(t > 0))
    if bad.size:
        s, p, i = bad[0]
        raise DataError(
            WHERE,
            "bias_tau",
            f"scenario {s}, ping {p}, beam {i + 1}: {t[s, p, i]} (expected a correlation "
            "time > 0 s, or inf for a constant error, where a pseudo-beam error restarts)",
        )
    return np.ascontiguousarray(t)


def _attitude(attitude, n: int, notes: list[str]) -> np.ndarray | None:
    a = _float_array("attitude", attitude, (n, 3))
    inf = np.argwhere(np.isinf(a))
    if inf.size:
        raise DataError(WHERE, "attitude", f"infinite value at ping {inf[0][0]} (NaN marks a missing row)")
    missing = ~np.isfinite(a).all(axis=1)
    if missing.all():
        notes.append("attitude: every row is NaN: treated as no attitude channel")
        return None
    if missing.any():
        notes.append(
            f"attitude: {int(missing.sum())} of {n} pings have a NaN attitude row (first at ping "
            f"{int(np.argmax(missing))}): no attitude update there"
        )
    return a


def check_inputs(
    imu, imu_time, dvl_time, beams, attitude, cfg: FilterConfig, beam_var=None, bias_var=None, bias_tau=None
) -> Inputs:
    notes: list[str] = []
    imu = np.ascontiguousarray(_float_array("imu", imu, (None, 6)))
    imu_time = _float_array("imu_time", imu_time, (len(imu),))
    if len(imu) < 2:
        raise DataError(WHERE, "imu", f"expected at least 2 samples, got {len(imu)}")
    _times("imu_time", imu_time)
    _imu(imu, imu_time, cfg, notes)
    dvl_time = _float_array("dvl_time", dvl_time, (None,))
    if len(dvl_time) < 1:
        raise DataError(WHERE, "dvl_time", "expected at least one ping")
    _times("dvl_time", dvl_time)
    outside = np.flatnonzero((dvl_time < imu_time[0]) | (dvl_time > imu_time[-1]))
    if outside.size:
        i = outside[0]
        raise DataError(
            WHERE,
            "dvl_time",
            f"ping {i} at t = {dvl_time[i]} s lies outside the IMU span [{imu_time[0]}, {imu_time[-1]}] s",
        )
    b = _beams(beams, len(dvl_time))
    att = None if attitude is None else _attitude(attitude, len(dvl_time), notes)
    k = np.searchsorted(imu_time, dvl_time, side="right") - 1
    nxt = np.minimum(k + 1, len(imu_time) - 1)
    span = imu_time[nxt] - imu_time[k]
    a = np.where(nxt > k, (dvl_time - imu_time[k]) / np.where(span > 0, span, 1.0), 0.0)
    var = _beam_var(beam_var, b)
    restart = pseudo_restarts(b, var, bias_var)
    return Inputs(
        imu, imu_time, dvl_time, b, att, k.astype(np.int64), a, notes, var, restart, restart_taus(bias_tau, restart)
    )
