"""What every estimator of the outage benchmark shares: the context (filter config, geometry, MMSE
estimators, networks and the hybrid's calibration), the batched filter run over a split and the
memoryless networks' regressed beams."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..data.rawdata import RawSplit
from ..data.windowing import WindowConfig
from ..models.inference import model_velocity, predict_missing
from ..nav.ekf import run_filter
from ..nav.segment import Learned as SegmentLearned
from ..nav.segment import Segment
from ..nav.segment import network_beams as segment_beams
from ..patterns import get_pattern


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


def run_ekf(
    raw: RawSplit,
    beams: np.ndarray,
    ctx: Context,
    beam_var: np.ndarray | None = None,
    bias_var: np.ndarray | None = None,
    bias_tau: np.ndarray | None = None,
):
    """(v (S, N, 3), 1-sigma (S, N, 3), NIS (S, N, 4)) of the scenarios' beams (S, N, 4) (``beam_var``: the
    variances of the pseudo-measurements among them, NaN elsewhere; ``bias_var`` / ``bias_tau``: the prior
    variances and correlation times of their errors), mission by mission."""
    shape = beams.shape[:2]
    v, std, nis = np.full(shape + (3,), np.nan), np.full(shape + (3,), np.nan), np.full(shape + (4,), np.nan)
    var = np.full(beams.shape, np.nan) if beam_var is None else beam_var
    for m in raw.missions():
        dvl_sel = np.flatnonzero(raw.dvl_mission == m)
        res = run_filter(
            *raw.mission_imu(m),
            raw.dvl_time[dvl_sel],
            beams[:, dvl_sel],
            raw.dvl_attitude[dvl_sel],
            ctx.filter_cfg,
            beam_var=var[:, dvl_sel],
            bias_var=None if bias_var is None else bias_var[:, dvl_sel],
            bias_tau=None if bias_tau is None else bias_tau[:, dvl_sel],
        )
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
        dvl_idx = np.flatnonzero(raw.dvl_mission == m)
        rows = np.flatnonzero(raw.dvl_mission[pings] == m)
        att = None if raw.dvl_attitude is None else raw.dvl_attitude[dvl_idx]
        seg = Segment(*raw.mission_imu(int(m)), raw.dvl_time[dvl_idx], beams[dvl_idx], att)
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
