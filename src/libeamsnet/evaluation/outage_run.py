"""The outage benchmark on one split: every scenario through the filter (one batched run per mission),
every estimator at the outage pings, the metrics, the error-vs-time curves and the filter's health."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.rawdata import RawSplit
from ..data.windowing import WindowConfig, gather_windows, window_starts
from ..models.inference import model_velocity, predict_missing
from ..nav.ekf import run_filter
from ..patterns import PATTERN_NAMES, get_pattern
from ..physics.beams import least_squares
from .outage import (NO_OUTAGE, OUTAGE_PATTERNS, TOTAL_LOSS, OutageConfig, cell_metrics, curve, hold_velocity, masked,
                     place_outages, split_arrays)


@dataclass
class Context:
    """What the estimators need besides the split: filter config, geometry, MMSE estimators and networks."""

    filter_cfg: object  # nav.config.FilterConfig (error model and vehicle filled in)
    H: np.ndarray  # beam matrix
    mounting: np.ndarray  # (3, 3) columns: DVL axes in the body
    mmse: dict  # pattern -> physics.baselines.MMSEEstimator
    models: dict  # pattern -> LiBeamsNet (patterns without a trained network are left out)
    window: WindowConfig


def run_ekf(raw: RawSplit, beams: np.ndarray, ctx: Context) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(v (S, N, 3), 1-sigma (S, N, 3), NIS (S, N, 4)) of the scenarios' beams (S, N, 4), mission by mission."""
    shape = beams.shape[:2]
    v, std, nis = np.full(shape + (3,), np.nan), np.full(shape + (3,), np.nan), np.full(shape + (4,), np.nan)
    for m in raw.missions():
        imu_sel, dvl_sel = raw.imu_mission == m, np.flatnonzero(raw.dvl_mission == m)
        res = run_filter(raw.imu[imu_sel], raw.imu_time[imu_sel], raw.dvl_time[dvl_sel], beams[:, dvl_sel],
                         raw.dvl_attitude[dvl_sel], ctx.filter_cfg)
        v[:, dvl_sel], std[:, dvl_sel], nis[:, dvl_sel] = res.v_dvl, res.v_dvl_std, res.nis
    return v, std, nis


def network_velocity(raw: RawSplit, beams: np.ndarray, pings: np.ndarray, pattern: str, ctx: Context) -> np.ndarray:
    """The pattern's network at ``pings`` (its 1-s IMU window by the training alignment); NaN without one."""
    out = np.full((len(pings), 3), np.nan)
    net = ctx.models.get(pattern)
    if net is None:
        return out
    p = get_pattern(pattern)
    for m in np.unique(raw.dvl_mission[pings]):
        imu_idx = np.flatnonzero(raw.imu_mission == m)
        dvl_idx = np.flatnonzero(raw.dvl_mission == m)
        rows = np.flatnonzero(raw.dvl_mission[pings] == m)
        starts, valid = window_starts(raw.imu_time[imu_idx], raw.dvl_time[dvl_idx], ctx.window)
        local = np.searchsorted(dvl_idx, pings[rows])
        ok = valid[local]
        acc, gyro = gather_windows(raw.imu[imu_idx], starts[local[ok]], ctx.window.length)
        meas = beams[pings[rows[ok]]]
        pred = predict_missing(net, acc, gyro, meas[:, p.available_idx].astype(np.float32))
        out[rows[ok]] = model_velocity(ctx.H, p, meas, pred)
    return out


def estimates(raw, beams, outages, v_ekf, v_ins, pattern, ctx) -> dict[str, np.ndarray]:
    pings = np.concatenate(outages)
    est = {"ekf": v_ekf[pings], "ins": v_ins[pings], "hold": hold_velocity(beams, ctx.H, outages),
           "ls4": least_squares(ctx.H, beams[pings])}
    if pattern in PATTERN_NAMES:
        est["mmse"] = ctx.mmse[pattern].predict(beams[pings])
        est["libeamsnet"] = network_velocity(raw, beams, pings, pattern, ctx)
    return est


@dataclass
class SplitResult:
    summary: dict  # estimator -> pattern -> duration -> metrics
    curves: dict  # pattern -> {"seconds": [...], estimator: [...]} (the longest duration)
    health: dict  # filter consistency: mean NIS per beam (all beams), 3-sigma coverage in outages
    envelope: dict  # one outage of the fore/aft pair: error and 3 sigma against time


def _scenarios(raw, beams, cfg) -> tuple[list, dict]:
    """[(pattern, duration, beams)] (first: all beams present) and {duration: outages}."""
    outages = {d: place_outages(raw.dvl_time, raw.dvl_mission, d, cfg) for d in cfg.durations_s}
    cells = [(None, None, beams)] + [(p, d, masked(beams, outages[d], p)) for d in cfg.durations_s
                                     for p in OUTAGE_PATTERNS if outages[d]]
    return cells, outages


def run_split(raw: RawSplit, beams: np.ndarray, cfg: OutageConfig, ctx: Context) -> SplitResult:
    arrays = split_arrays(raw)
    cells, outages = _scenarios(raw, beams, cfg)
    v, std, nis = run_ekf(raw, np.stack([c[2] for c in cells]), ctx)
    index = {(p, d): i for i, (p, d, _) in enumerate(cells)}
    summary: dict = {}
    curves: dict = {}
    longest = max(d for d in cfg.durations_s if outages[d]) if any(outages.values()) else None
    for (p, d), i in index.items():
        if p is None:
            continue
        pings = np.concatenate(outages[d])
        groups, start = [], 0
        for o in outages[d]:
            groups.append(slice(start, start + len(o)))
            start += len(o)
        est = estimates(raw, beams, outages[d], v[i], v[index[(TOTAL_LOSS, d)]], p, ctx)
        truth, att, t = arrays["v"][pings], arrays["attitude"][pings], arrays["time"][pings]
        for name, ve in est.items():
            summary.setdefault(name, {}).setdefault(p, {})[str(int(d) if float(d).is_integer() else d)] = \
                cell_metrics(truth, ve, att, ctx.mounting, t, groups)
        if d == longest:
            since = t - np.concatenate([np.full(len(o), arrays["time"][o[0]]) for o in outages[d]])
            speed_err = {k: np.linalg.norm(ve, axis=1) - np.linalg.norm(truth, axis=1) for k, ve in est.items()}
            curves[p] = {k: curve(e[np.isfinite(e)], since[np.isfinite(e)], cfg.curve_step_s) for k, e in speed_err.items()}
    for name, ve in (("ekf", v[index[(None, None)]]), ("ls4", least_squares(ctx.H, beams))):
        # all four beams, no outage: the filter against the LS-4 floor on every ping of the split
        summary.setdefault(name, {})[NO_OUTAGE] = {"all": cell_metrics(arrays["v"], ve, None, None, None, [])}
    health = _health(v, std, nis, index, outages, arrays["v"], cfg)
    envelope = _envelope(v, std, index, outages, arrays, longest)
    return SplitResult(summary, curves, health, envelope)


def _health(v, std, nis, index, outages, truth, cfg) -> dict:
    """Mean NIS per beam with all beams (1 when the filter's noise model is right) and the share of
    outage pings whose velocity error lies within 3 sigma (per axis; 0.997 for a consistent Gaussian)."""
    out = {f"nis_beam_{b + 1}": float(np.nanmean(nis[0][:, b])) for b in range(4)}
    inside, total = 0, 0
    for (p, d), i in index.items():
        if p is None or not outages[d]:
            continue
        pings = np.concatenate(outages[d])
        err, s = np.abs(v[i][pings] - truth[pings]), std[i][pings]
        ok = np.isfinite(err).all(axis=1)
        inside += int((err[ok] <= 3 * s[ok]).sum())
        total += int(ok.sum()) * 3
    out["within_3sigma"] = inside / total if total else None
    return out


def _envelope(v, std, index, outages, arrays, longest) -> dict:
    """The first outage of the fore/aft pair (missing-2-4), longest duration: error and 3 sigma per axis."""
    if longest is None or not outages[longest]:
        return {}
    o = outages[longest][0]
    i = index[("missing-2-4", longest)]
    seconds = arrays["time"][o] - arrays["time"][o[0]]
    err = v[i][o] - arrays["v"][o]
    return {"seconds": seconds, "error": err, "three_sigma": 3 * std[i][o]}
