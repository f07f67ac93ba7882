"""The hybrid estimator of the outage benchmark: the filter with the networks' regressed beams as
pseudo-measurements (docs/ekf.md "Hybrid"): their scenarios, the errors of the networks measured before
each outage (debiasing, adapted variances) and the calibration on the validation outages."""

from __future__ import annotations

import numpy as np

from ..data.rawdata import RawSplit
from ..nav.segment import MIN_LEAD_PINGS
from ..patterns import PATTERN_NAMES, get_pattern
from .outage import OutageConfig, masked, place_outages, split_arrays
from .outage_context import Context, network_beams, run_ekf


def lead_errors(raw: RawSplit, beams: np.ndarray, outages: list, pattern: str, ctx: Context, seconds: float) -> list:
    """Per outage, the network's errors on the missing beams (k, n_missing) at the full pings of the
    ``seconds`` before it began (causal: measured before the outage), k >= 0 rows with a regression."""
    if not outages:
        return []
    miss = get_pattern(pattern).missing_idx
    t, full = raw.dvl_time, np.isfinite(beams).all(axis=1)
    leads = [
        np.flatnonzero((raw.dvl_mission == raw.dvl_mission[o[0]]) & full & (t >= t[o[0]] - seconds) & (t < t[o[0]]))
        for o in outages
    ]
    idx = np.concatenate(leads)
    err = network_beams(raw, beams, idx, pattern, ctx) - beams[np.ix_(idx, miss)]  # one network call for all
    parts = np.split(err, np.cumsum([len(x) for x in leads])[:-1])
    return [e[np.isfinite(e).all(axis=1)] for e in parts]


def debiased(
    raw: RawSplit, beams: np.ndarray, outages: list, pattern: str, pred: np.ndarray, ctx: Context, seconds: float
) -> np.ndarray:
    """``pred`` (network_beams at the concatenated outage pings) minus, per outage, the network's mean
    error on the missing beams over the full pings of the ``seconds`` before it (lead_errors); an outage
    without such pings keeps its prediction."""
    if seconds <= 0 or pred is None:
        return pred
    out, start = pred.copy(), 0
    for o, err in zip(outages, lead_errors(raw, beams, outages, pattern, ctx, seconds)):
        if len(err):
            out[start : start + len(o)] -= err.mean(axis=0)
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
            out[start : start + len(o)] = np.mean(err**2, axis=0) / ctx.pseudo_var[pattern]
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


def run_hybrid(raw, cells: list, ctx: Context):
    """run_ekf of hybrid scenarios [(beams, beam_var, bias_var, bias_tau)]."""
    stack = [np.stack([c[k] for c in cells]) for k in range(4)]
    return run_ekf(raw, stack[0], ctx, stack[1], *(stack[2:] if ctx.error_state else (None, None)))


def calibrate_hybrid(raw: RawSplit, beams: np.ndarray, cfg: OutageConfig, ctx: Context) -> dict:
    """{pattern: {"scale": s | None, "debias_s": 0 | cfg.hybrid_debias_s, "tau_s": t | None, "rmse": {key:
    m/s}}}: per pattern, the variance scale of ``cfg.hybrid_scales`` (or none), with the error state a
    constant (``tau_s`` None) or a correlation time of ``cfg.hybrid_error_taus_s`` and, when
    ``cfg.hybrid_debias_s`` > 0, whether to debias (``debiased``), with the lowest speed RMSE over the
    validation split's outages of the longest duration (keys ``"10"``, ``"10+tau30"``,
    ``"10+debias30"``, ``"None"``); none for every pattern with fewer than ``cfg.min_outages`` of them
    (every candidate's RMSE is still recorded). The network's errors are correlated from ping to ping, so its MSE as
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
    keys = [(p, None, 0.0, np.inf) for p in names] + [
        (p, s, b, t) for p in names for s in cfg.hybrid_scales for b in debias for t in taus
    ]
    cells = [
        hybrid_scenario(
            beams, outages, p, pred[(p, b)], _pseudo_var(ctx, p, s, factor[p]), _bias_var(ctx, p, factor[p]), t
        )
        for p, s, b, t in keys
    ]
    v, _, _ = run_hybrid(raw, cells, ctx)
    truth = np.linalg.norm(split_arrays(raw)["v"][pings], axis=1)
    out: dict = {}
    for (p, s, b, t), ve in zip(keys, v):
        err = np.linalg.norm(ve[pings], axis=1) - truth
        key = str(s) + (f"+tau{t:g}" if np.isfinite(t) else "") + (f"+debias{b:g}" if b else "")
        out.setdefault(p, {"rmse": {}, "_keys": {}})["rmse"][key] = float(np.sqrt(np.nanmean(err**2)))
        out[p]["_keys"][key] = (s, b, t)
    few = len(outages) < cfg.min_outages  # a choice on so few outages is noise: no pseudo-measurements
    for r in out.values():
        s, b, t = r.pop("_keys")["None" if few else min(r["rmse"], key=r["rmse"].get)]
        r["scale"], r["debias_s"] = (None if s is None else float(s)), float(b)
        r["tau_s"] = float(t) if np.isfinite(t) else None
        if few:
            r["note"] = f"{len(outages)} validation outages < outage.min_outages = {cfg.min_outages}: none"
    return out


def hybrid_cells(beams, outages, ctx, learned: dict) -> tuple[list, list]:
    """[(pattern, duration)] and [(beams, beam_var)] of the hybrid scenarios: patterns with a network."""
    keys = [(p, d) for d, o in outages.items() for p in PATTERN_NAMES if o and p in ctx.hybrid_scale]
    return keys, [
        hybrid_scenario(
            beams,
            outages[d],
            p,
            learned[d].pseudo[p],
            _pseudo_var(ctx, p, ctx.hybrid_scale[p], learned[d].factor[p]),
            _bias_var(ctx, p, learned[d].factor[p]),
            _tau(ctx, p),
        )
        for p, d in keys
    ]
