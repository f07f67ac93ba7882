"""The outage benchmark on one split: every scenario through the filter (one batched run per mission),
every estimator at the outage pings, the metrics, the error-vs-time curves and the filter's health."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..data.rawdata import RawSplit
from ..data.windowing import WindowConfig
from ..models.inference import model_velocity, predict_missing
from ..nav.ekf import run_filter
from ..nav.segment import MIN_LEAD_PINGS, Learned as SegmentLearned, Segment, network_beams as segment_beams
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
    pseudo_var: dict = field(default_factory=dict)  # pattern -> (n_missing,) validation MSE of its regressed beams
    hybrid_scale: dict = field(default_factory=dict)  # pattern -> variance scale (calibrate_hybrid); None: off
    hybrid_debias: dict = field(default_factory=dict)  # pattern -> debias seconds (calibrate_hybrid); 0: off
    error_state: bool = False  # outage.hybrid_error_state: the regression's error also a state per outage
    hybrid_tau: dict = field(default_factory=dict)  # pattern -> that error's correlation time [s] (calibrate_hybrid;
                                                    # inf or absent: a constant)
    adapt_s: float = 0.0  # outage.hybrid_adapt_s: variances scaled per outage by the network's recent MSE (adapted)
    history: dict = field(default_factory=dict)  # pattern -> (HistoryNet, HistoryConfig) of train_history
    geometry: object = None  # models.history.Geometry (the history networks' dead reckoning)


def run_ekf(raw: RawSplit, beams: np.ndarray, ctx: Context, beam_var: np.ndarray | None = None,
            bias_var: np.ndarray | None = None, bias_tau: np.ndarray | None = None):
    """(v (S, N, 3), 1-sigma (S, N, 3), NIS (S, N, 4)) of the scenarios' beams (S, N, 4) (``beam_var``: the
    variances of the pseudo-measurements among them, NaN elsewhere; ``bias_var`` / ``bias_tau``: the prior
    variances and correlation times of their errors), mission by mission."""
    shape = beams.shape[:2]
    v, std, nis = np.full(shape + (3,), np.nan), np.full(shape + (3,), np.nan), np.full(shape + (4,), np.nan)
    var = np.full(beams.shape, np.nan) if beam_var is None else beam_var
    for m in raw.missions():
        imu_sel, dvl_sel = raw.imu_mission == m, np.flatnonzero(raw.dvl_mission == m)
        res = run_filter(raw.imu[imu_sel], raw.imu_time[imu_sel], raw.dvl_time[dvl_sel], beams[:, dvl_sel],
                         raw.dvl_attitude[dvl_sel], ctx.filter_cfg, beam_var=var[:, dvl_sel],
                         bias_var=None if bias_var is None else bias_var[:, dvl_sel],
                         bias_tau=None if bias_tau is None else bias_tau[:, dvl_sel])
        v[:, dvl_sel], std[:, dvl_sel], nis[:, dvl_sel] = res.v_dvl, res.v_dvl_std, res.nis
    return v, std, nis


def network_beams(raw: RawSplit, beams: np.ndarray, pings: np.ndarray, pattern: str, ctx: Context) -> np.ndarray:
    """The missing beams (len(pings), n_missing) regressed by the pattern's network at ``pings`` (its 1-s
    IMU window by the training alignment); NaN without a network or a full window. Mission by mission
    through nav.segment.network_beams (what predict runs)."""
    out = np.full((len(pings), len(get_pattern(pattern).missing_idx)), np.nan)
    if pattern not in ctx.models:
        return out
    learned = SegmentLearned(ctx.H, ctx.window, {pattern: ctx.models[pattern]})
    for m in np.unique(raw.dvl_mission[pings]):
        imu_sel, dvl_idx = raw.imu_mission == m, np.flatnonzero(raw.dvl_mission == m)
        rows = np.flatnonzero(raw.dvl_mission[pings] == m)
        seg = Segment(raw.imu[imu_sel], raw.imu_time[imu_sel], raw.dvl_time[dvl_idx], beams[dvl_idx])
        out[rows] = segment_beams(seg, learned, pattern, np.searchsorted(dvl_idx, pings[rows]))
    return out


def network_velocity(H: np.ndarray, pattern: str, meas: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """LS on the measured beams ``meas`` completed with the regressed ``pred`` (network_beams: memoryless
    LiBeamsNet); NaN where no estimate."""
    out = model_velocity(H, get_pattern(pattern), meas, np.nan_to_num(pred))
    out[~np.isfinite(pred).all(axis=1)] = np.nan
    return out


def pseudo_variance(net, pattern: str, val: dict) -> np.ndarray:
    """(n_missing,) mean squared error of the network's regressed beams against the measured ones on the
    validation windows: the hybrid's pseudo-measurement variance (a poor regression is trusted little)."""
    p = get_pattern(pattern)
    pred = predict_missing(net, val["acc"], val["gyro"], val["beams_meas"][:, p.available_idx])
    return np.mean((pred - val["beams_meas"][:, p.missing_idx]) ** 2, axis=0)


def lead_errors(raw: RawSplit, beams: np.ndarray, outages: list, pattern: str, ctx: Context, seconds: float) -> list:
    """Per outage, the network's errors on the missing beams (k, n_missing) at the full pings of the
    ``seconds`` before it began (causal: measured before the outage), k >= 0 rows with a regression."""
    if not outages:
        return []
    miss = get_pattern(pattern).missing_idx
    t, full = raw.dvl_time, np.isfinite(beams).all(axis=1)
    leads = [np.flatnonzero((raw.dvl_mission == raw.dvl_mission[o[0]]) & full & (t >= t[o[0]] - seconds) & (t < t[o[0]]))
             for o in outages]
    idx = np.concatenate(leads)
    err = network_beams(raw, beams, idx, pattern, ctx) - beams[np.ix_(idx, miss)]  # one network call for all
    parts = np.split(err, np.cumsum([len(x) for x in leads])[:-1])
    return [e[np.isfinite(e).all(axis=1)] for e in parts]


def debiased(raw: RawSplit, beams: np.ndarray, outages: list, pattern: str, pred: np.ndarray, ctx: Context,
             seconds: float) -> np.ndarray:
    """``pred`` (network_beams at the concatenated outage pings) minus, per outage, the network's mean
    error on the missing beams over the full pings of the ``seconds`` before it (lead_errors); an outage
    without such pings keeps its prediction."""
    if seconds <= 0 or pred is None:
        return pred
    out, start = pred.copy(), 0
    for o, err in zip(outages, lead_errors(raw, beams, outages, pattern, ctx, seconds)):
        if len(err):
            out[start:start + len(o)] -= err.mean(axis=0)
        start += len(o)
    return out


def adapted(raw: RawSplit, beams: np.ndarray, outages: list, pattern: str, ctx: Context, seconds: float) -> np.ndarray:
    """(outage pings, n_missing) factors on the hybrid's variances: per outage, the network's mean squared
    error over the full pings of the ``seconds`` before it (lead_errors) / its validation MSE, the
    regression's error as it is today rather than on the validation days; 1 with fewer than
    MIN_LEAD_PINGS such pings, or ``seconds`` <= 0."""
    n = len(get_pattern(pattern).missing_idx)
    out = np.ones((sum(len(o) for o in outages), n))
    if seconds <= 0:
        return out
    start = 0
    for o, err in zip(outages, lead_errors(raw, beams, outages, pattern, ctx, seconds)):
        if len(err) >= MIN_LEAD_PINGS:
            out[start:start + len(o)] = np.mean(err**2, axis=0) / ctx.pseudo_var[pattern]
        start += len(o)
    return out


def hybrid_scenario(beams, outages, pattern, pred, pseudo_var, bias_var=None, tau: float = np.inf) -> tuple:
    """(beams, beam_var, bias_var, bias_tau) of the hybrid: the filter's outage scenario with each missing
    beam replaced by its regressed value ``pred`` (network_beams at the outage pings) as a
    pseudo-measurement of variance ``pseudo_var`` ((n_missing,) or one row per outage ping) (``None``: no
    pseudo-measurement, the plain filter) and, with ``bias_var`` (the same shapes), an error per outage of
    that prior variance and correlation time ``tau`` [s] (inf: a constant; NaN elsewhere)."""
    p = get_pattern(pattern)
    b, var, bias = masked(beams, outages, pattern), np.full(beams.shape, np.nan), np.full(beams.shape, np.nan)
    taus = np.full(beams.shape, float(tau))
    if pseudo_var is None:
        return b, var, bias, taus
    pings = np.concatenate(outages)
    b[np.ix_(pings, p.missing_idx)] = pred
    var[np.ix_(pings, p.missing_idx)] = np.broadcast_to(pseudo_var, pred.shape)
    if bias_var is not None:
        bias[np.ix_(pings, p.missing_idx)] = np.broadcast_to(bias_var, pred.shape)
    return b, var, bias, taus


def _pseudo_var(ctx: Context, pattern: str, scale: float | None, factor=1.0):
    """``factor``: adapted's (outage pings, n_missing) factors, or 1."""
    return None if scale is None else scale * ctx.pseudo_var[pattern] * factor


def _bias_var(ctx: Context, pattern: str, factor=1.0):
    """The prior variance of the regression's error per outage: its validation MSE (all of it: the error
    of a regression on a slowly changing motion stays put for many pings), times ``factor``."""
    return ctx.pseudo_var[pattern] * factor if ctx.error_state else None


def _tau(ctx: Context, pattern: str) -> float:
    t = ctx.hybrid_tau.get(pattern)
    return np.inf if t is None else float(t)


def _run_hybrid(raw, cells: list, ctx: Context):
    """run_ekf of hybrid scenarios [(beams, beam_var, bias_var, bias_tau)]."""
    stack = [np.stack([c[k] for c in cells]) for k in range(4)]
    return run_ekf(raw, stack[0], ctx, stack[1], *(stack[2:] if ctx.error_state else (None, None)))


def calibrate_hybrid(raw: RawSplit, beams: np.ndarray, cfg: OutageConfig, ctx: Context) -> dict:
    """{pattern: {"scale": s | None, "debias_s": 0 | cfg.hybrid_debias_s, "tau_s": t | None, "rmse": {key:
    m/s}}}: per pattern, the variance scale of ``cfg.hybrid_scales`` (or none), with the error state a
    constant (``tau_s`` None) or a correlation time of ``cfg.hybrid_error_taus_s`` and, when
    ``cfg.hybrid_debias_s`` > 0, whether to debias (``debiased``), with the lowest speed RMSE over the
    validation split's outages of the longest duration (keys ``"10"``, ``"10+tau30"``,
    ``"10+debias30"``, ``"None"``). The network's errors are correlated from ping to ping, so its MSE as
    white noise would let the filter average them away and trust a biased regression (docs/ekf.md)."""
    d = max(cfg.durations_s)
    outages = place_outages(raw.dvl_time, raw.dvl_mission, d, cfg)
    names = [p for p in PATTERN_NAMES if p in ctx.models and p in ctx.pseudo_var]
    if not outages or not names:
        return {}
    pings = np.concatenate(outages)
    debias = [0.0] + ([float(cfg.hybrid_debias_s)] if cfg.hybrid_debias_s > 0 else [])
    taus = [np.inf] + ([float(t) for t in cfg.hybrid_error_taus_s] if ctx.error_state else [])
    raw_pred = {p: network_beams(raw, beams, pings, p, ctx) for p in names}  # once per pattern, for every scale
    pred = {(p, b): debiased(raw, beams, outages, p, raw_pred[p], ctx, b) for p in names for b in debias}
    factor = {p: adapted(raw, beams, outages, p, ctx, ctx.adapt_s) for p in names}
    keys = [(p, None, 0.0, np.inf) for p in names] + [(p, s, b, t) for p in names for s in cfg.hybrid_scales
                                                      for b in debias for t in taus]
    cells = [hybrid_scenario(beams, outages, p, pred[(p, b)], _pseudo_var(ctx, p, s, factor[p]),
                             _bias_var(ctx, p, factor[p]), t) for p, s, b, t in keys]
    v, _, _ = _run_hybrid(raw, cells, ctx)
    truth = np.linalg.norm(split_arrays(raw)["v"][pings], axis=1)
    out: dict = {}
    for (p, s, b, t), ve in zip(keys, v):
        err = np.linalg.norm(ve[pings], axis=1) - truth
        key = str(s) + (f"+tau{t:g}" if np.isfinite(t) else "") + (f"+debias{b:g}" if b else "")
        out.setdefault(p, {"rmse": {}, "_keys": {}})["rmse"][key] = float(np.sqrt(np.nanmean(err**2)))
        out[p]["_keys"][key] = (s, b, t)
    for p, r in out.items():
        s, b, t = r.pop("_keys")[min(r["rmse"], key=r["rmse"].get)]
        r["scale"], r["debias_s"] = (None if s is None else float(s)), float(b)
        r["tau_s"] = float(t) if np.isfinite(t) else None
    return out


def dead_reckoned(raw, beams, outages, lead_s: float, ctx) -> tuple[np.ndarray, np.ndarray]:
    """(dead-reckoned beams, seconds since the fix) at the outage pings, the fix being the ping before
    each outage: the history networks' inputs, the same for every pattern."""
    from ..models.history import features

    pings = np.concatenate(outages)
    fix = np.concatenate([np.full(len(o), o[0] - 1) for o in outages])
    return features(raw, beams, fix, pings, ctx.geometry, lead_s)


def history_velocity(meas, pattern, ctx, reckoned, previous=None) -> np.ndarray:
    """LS on the measured beams ``meas`` at the outage pings + the history network's missing beams
    (``previous``: the memoryless network's beams at the ping before each, for history.memoryless)."""
    from ..models.history import predict_history

    net, cfg = ctx.history[pattern]
    p = get_pattern(pattern)
    pred = predict_history(net, meas[:, p.available_idx], *reckoned, pattern, cfg, previous)
    return model_velocity(ctx.H, p, meas, pred)


@dataclass
class Learned:
    """What the learned estimators need at one duration's outage pings, computed once per split."""

    regressed: dict  # pattern -> network_beams (the memoryless networks)
    reckoned: dict  # lead_s -> dead_reckoned (the history networks)
    previous: dict = field(default_factory=dict)  # pattern -> network_beams at the ping before (history.memoryless)
    pseudo: dict = field(default_factory=dict)  # pattern -> the hybrid's pseudo-measurements (debiased when asked)
    factor: dict = field(default_factory=dict)  # pattern -> the hybrid's variance factors (adapted)


def learned_inputs(raw, beams, outages, ctx) -> Learned:
    pings = np.concatenate(outages)
    leads = {cfg.lead_s for _, cfg in ctx.history.values()}
    previous = {p: network_beams(raw, beams, pings - 1, p, ctx) for p, (_, cfg) in ctx.history.items()
                if cfg.memoryless}  # the available beams there are measured (the fix, or the outage's own)
    regressed = {p: network_beams(raw, beams, pings, p, ctx) for p in ctx.models}
    pseudo = {p: debiased(raw, beams, outages, p, r, ctx, ctx.hybrid_debias.get(p, 0.0)) for p, r in regressed.items()}
    factor = {p: adapted(raw, beams, outages, p, ctx, ctx.adapt_s) for p in regressed if p in ctx.hybrid_scale}
    return Learned(regressed, {lead: dead_reckoned(raw, beams, outages, lead, ctx) for lead in leads}, previous, pseudo,
                   factor)


def estimates(beams, outages, v_ekf, v_ins, pattern, ctx, learned: Learned) -> dict[str, np.ndarray]:
    pings = np.concatenate(outages)
    meas = beams[pings]
    est = {"ekf": v_ekf[pings], "ins": v_ins[pings], "hold": hold_velocity(beams, ctx.H, outages),
           "ls4": least_squares(ctx.H, meas)}
    if pattern in PATTERN_NAMES:
        est["mmse"] = ctx.mmse[pattern].predict(meas)
        pred = learned.regressed.get(pattern)
        est["libeamsnet"] = np.full((len(pings), 3), np.nan) if pred is None else network_velocity(ctx.H, pattern, meas, pred)
    if pattern in ctx.history:
        est["history"] = history_velocity(meas, pattern, ctx, learned.reckoned[ctx.history[pattern][1].lead_s],
                                          learned.previous.get(pattern))
    return est


@dataclass
class SplitResult:
    summary: dict  # estimator -> pattern -> duration -> metrics
    curves: dict  # pattern -> {"seconds": [...], estimator: [...]} (the longest duration)
    health: dict  # filter consistency: mean NIS per beam (all beams), 3-sigma coverage in outages
    envelope: dict  # one outage of the fore/aft pair: error and 3 sigma against time
    per_outage: dict = field(default_factory=dict)  # pattern -> auto.per_outage (the longest duration)


def _scenarios(raw, beams, cfg) -> tuple[list, dict]:
    """[(pattern, duration, beams)] (first: all beams present) and {duration: outages}."""
    outages = {d: place_outages(raw.dvl_time, raw.dvl_mission, d, cfg) for d in cfg.durations_s}
    cells = [(None, None, beams)] + [(p, d, masked(beams, outages[d], p)) for d in cfg.durations_s
                                     for p in OUTAGE_PATTERNS if outages[d]]
    return cells, outages


def _hybrid_cells(beams, outages, ctx, learned: dict) -> tuple[list, list]:
    """[(pattern, duration)] and [(beams, beam_var)] of the hybrid scenarios: patterns with a network."""
    keys = [(p, d) for d, o in outages.items() for p in PATTERN_NAMES if o and p in ctx.hybrid_scale]
    return keys, [hybrid_scenario(beams, outages[d], p, learned[d].pseudo[p],
                                  _pseudo_var(ctx, p, ctx.hybrid_scale[p], learned[d].factor[p]),
                                  _bias_var(ctx, p, learned[d].factor[p]), _tau(ctx, p)) for p, d in keys]


def run_split(raw: RawSplit, beams: np.ndarray, cfg: OutageConfig, ctx: Context, rule=None) -> SplitResult:
    """Every estimator on the split's outages; ``rule`` (nav.rule.Rule, chosen on another split): the
    ``auto`` estimator too."""
    from .auto import CANDIDATES, auto_velocity, per_outage

    arrays = split_arrays(raw)
    cells, outages = _scenarios(raw, beams, cfg)
    learned = {d: learned_inputs(raw, beams, o, ctx) for d, o in outages.items() if o}
    hyb_keys, hyb = _hybrid_cells(beams, outages, ctx, learned)
    v, std, nis = run_ekf(raw, np.stack([c[2] for c in cells]), ctx)
    if hyb:  # apart: with the error state their filter has 4 more states
        v, std, nis = (np.concatenate(pair) for pair in zip((v, std, nis), _run_hybrid(raw, hyb, ctx)))
    index = {(p, d): i for i, (p, d, _) in enumerate(cells)}
    hybrid = {k: len(cells) + i for i, k in enumerate(hyb_keys)}
    summary: dict = {}
    curves: dict = {}
    evidence: dict = {}
    longest = max(d for d in cfg.durations_s if outages[d]) if any(outages.values()) else None
    for (p, d), i in index.items():
        if p is None:
            continue
        pings = np.concatenate(outages[d])
        groups, start = [], 0
        for o in outages[d]:
            groups.append(slice(start, start + len(o)))
            start += len(o)
        est = estimates(beams, outages[d], v[i], v[index[(TOTAL_LOSS, d)]], p, ctx, learned[d])
        if (p, d) in hybrid:
            est["hybrid"] = v[hybrid[(p, d)]][pings]
        truth, att, t = arrays["v"][pings], arrays["attitude"][pings], arrays["time"][pings]
        since = t - np.concatenate([np.full(len(o), arrays["time"][o[0]]) for o in outages[d]])
        if rule is not None:
            est["auto"] = auto_velocity(rule, p, since, est)
        for name, ve in est.items():
            summary.setdefault(name, {}).setdefault(p, {})[str(int(d) if float(d).is_integer() else d)] = \
                cell_metrics(truth, ve, att, ctx.mounting, t, groups)
        if d == longest:
            speed_err = {k: np.linalg.norm(ve, axis=1) - np.linalg.norm(truth, axis=1) for k, ve in est.items()}
            curves[p] = {k: curve(e[np.isfinite(e)], since[np.isfinite(e)], cfg.curve_step_s) for k, e in speed_err.items()}
            evidence[p] = per_outage({k: e for k, e in speed_err.items() if k in CANDIDATES}, since, groups,
                                     cfg.durations_s)
    full = {"ekf": v[index[(None, None)]], "ls4": least_squares(ctx.H, beams)}
    if rule is not None:
        full["auto"] = full["ls4" if rule.method_at("missing-none", 0.0) == "ls" else "ekf"]
    for name, ve in full.items():
        # all four beams, no outage: the filter against the LS-4 floor on every ping of the split
        summary.setdefault(name, {})[NO_OUTAGE] = {"all": cell_metrics(arrays["v"], ve, None, None, None, [])}
    health = _health(v, std, nis, index, outages, arrays["v"], cfg)
    envelope = _envelope(v, std, index, outages, arrays, longest)
    return SplitResult(summary, curves, health, envelope, evidence)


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
