"""Evaluate one LiBeamsNet variant against three references, on the same samples of each split.

Methods (keys of the metrics JSON), all scored with ``metrics.speed_metrics`` against the window's
reference velocity ``v``:

* ``model``        LiBeamsNet: the measured available beams + the regressed missing beams -> LS on all
                   four beams (H = errormodel.beam_matrix(synthesize.tilt_deg)).
* ``ls4``          LS on all four *measured* beams: what a healthy DVL gives (the floor).
* ``mmse``         Gaussian-prior MMSE from the available beams only (prior: mean/covariance of the
                   train split's ``v``; see baselines.py for the bias / scale-factor handling).
* ``imu_ablation`` the same model with its IMU input replaced by the training-set mean windows
                   (mean over the train split of ``acc`` and of ``gyro``, (3, window) each): how much
                   the IMU contributes.

Output files (``EvalOutputs``; default names inside one folder, e.g. ``metrics/missing-2-4/``):

* ``metrics.json``   metrics, {"pattern", "available", "missing", "plot_split", "mmse_error_model",
                     "<split>": {"model"|"ls4"|"mmse"|"imu_ablation": {rmse, mae, rmse_pct, mae_pct,
                     r2, vaf, n}, "missing_beam_rmse": {method: m/s}}} (DVC metrics)
* ``speed.csv``      speed over the ``plot_split`` (test): columns sample, time, mission, reference,
                     libeamsnet, mmse, ls4, imu_ablation [m/s] (DVC plots: x=sample)
* ``estimates.npz``  per-sample estimates of the ``plot_split`` (velocities, speeds, regressed beams)
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import require
from ..data.rawdata import SPLITS
from ..data.windows import load_windows
from ..io import save_npz, write_json, write_text
from ..models.inference import check_model, imu_mean_windows, model_velocity, predict_missing
from ..patterns import Pattern
from ..physics.baselines import fit_gaussian_prior, ls_velocity, mmse_from_config
from ..physics.beams import SynthesizeConfig, beam_matrix
from ..physics.metrics import speed_metrics

METHODS = ("model", "ls4", "mmse", "imu_ablation")


@dataclass
class EvaluateConfig:
    splits: list[str] = field(default_factory=lambda: ["val", "test"])
    batch_size: int = 4096  # model inference batch (no effect on the numbers)
    plot_split: str = "test"  # split written to speed.csv / estimates.npz
    mmse_error_model: bool = True  # MMSE subtracts the known bias and uses the known scale factor

    def check(self) -> None:
        require(len(self.splits) >= 1, "splits", "must name at least one split")
        require(all(s in SPLITS for s in self.splits), "splits", f"each must be one of {list(SPLITS)}, got {self.splits}")
        require(len(set(self.splits)) == len(self.splits), "splits", f"has duplicates: {self.splits}")
        require(self.batch_size >= 1, "batch_size", f"must be >= 1, got {self.batch_size}")
        require(self.plot_split in self.splits, "plot_split", f"must be one of splits {self.splits}, got {self.plot_split!r}")


@dataclass(frozen=True)
class EvalOutputs:
    metrics: Path
    plot: Path
    estimates: Path

    @classmethod
    def in_dir(cls, out_dir: str | os.PathLike) -> "EvalOutputs":
        d = Path(out_dir)
        return cls(metrics=d / "metrics.json", plot=d / "speed.csv", estimates=d / "estimates.npz")


# --------------------------------------------------------------------------------------- evaluation
def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2)))


def evaluate_split(pattern: Pattern, model, d: dict[str, np.ndarray], H: np.ndarray, mmse, imu_mean,
                   batch_size: int) -> tuple[dict, dict[str, np.ndarray]]:
    """Metrics and per-sample estimates of one (validated) split."""
    avail, miss = pattern.available_idx, pattern.missing_idx
    beams_meas = d["beams_meas"].astype(np.float64)
    beams_avail = d["beams_meas"][:, avail]
    pred = predict_missing(model, d["acc"], d["gyro"], beams_avail, batch_size)
    pred_abl = predict_missing(model, imu_mean[0], imu_mean[1], beams_avail, batch_size)
    est = {
        "model": model_velocity(H, pattern, beams_meas, pred),
        "ls4": ls_velocity(H, beams_meas, [0, 1, 2, 3]),
        "mmse": mmse.predict(beams_meas),
        "imu_ablation": model_velocity(H, pattern, beams_meas, pred_abl),
    }
    v = d["v"].astype(np.float64)
    out: dict = {m: speed_metrics(v, est[m]) for m in METHODS}
    ref_miss = d["beams_ref"][:, miss]
    H_miss = H[miss]
    out["missing_beam_rmse"] = {
        "model": _rmse(pred, ref_miss),
        "ls4": _rmse(est["ls4"] @ H_miss.T, ref_miss),
        "mmse": _rmse(est["mmse"] @ H_miss.T, ref_miss),
        "imu_ablation": _rmse(pred_abl, ref_miss),
    }
    est["missing_model"], est["missing_imu_ablation"] = pred, pred_abl
    return out, est


def _plot_csv(d: dict[str, np.ndarray], est: dict[str, np.ndarray]) -> str:
    speed = lambda a: np.linalg.norm(np.asarray(a, np.float64), axis=1)
    cols = {"reference": speed(d["v"]), "libeamsnet": speed(est["model"]), "mmse": speed(est["mmse"]),
            "ls4": speed(est["ls4"]), "imu_ablation": speed(est["imu_ablation"])}
    lines = ["sample,time,mission," + ",".join(cols)]
    for i in range(len(d["v"])):
        vals = ",".join(f"{cols[c][i]:.6f}" for c in cols)
        lines.append(f"{i},{float(d['time'][i]):.6f},{int(d['mission'][i])},{vals}")
    return "\n".join(lines) + "\n"


def evaluate(pattern: Pattern, model, windows_dir: str | os.PathLike, synth_cfg: SynthesizeConfig,
             out: str | os.PathLike | EvalOutputs | None, eval_cfg: EvaluateConfig | None = None) -> dict:
    """Evaluate ``model`` (a LiBeamsNet of ``pattern``) on ``eval_cfg.splits`` of ``windows_dir``.

    ``out``: a folder (files named as in ``EvalOutputs.in_dir``), an ``EvalOutputs``, or None (write
    nothing). Every input is validated before anything is computed; returns the metrics dict written
    to ``metrics.json``.
    """
    eval_cfg = eval_cfg or EvaluateConfig()
    eval_cfg.check()
    window = check_model(model, pattern)
    windows_dir = Path(windows_dir)
    train = load_windows(windows_dir / "train.npz", window, ("acc", "gyro", "v"))
    data = {s: load_windows(windows_dir / f"{s}.npz", window) for s in eval_cfg.splits}

    H = beam_matrix(synth_cfg.tilt_deg)
    mmse = mmse_from_config(fit_gaussian_prior(train["v"]), synth_cfg, pattern.available_idx,
                            use_error_model=eval_cfg.mmse_error_model)
    imu_mean = imu_mean_windows(train)
    del train

    result: dict = {"pattern": pattern.name, "available": list(pattern.available), "missing": list(pattern.missing),
                    "plot_split": eval_cfg.plot_split, "mmse_error_model": eval_cfg.mmse_error_model}
    plot_est = None
    for s in eval_cfg.splits:
        result[s], est = evaluate_split(pattern, model, data[s], H, mmse, imu_mean, eval_cfg.batch_size)
        if s == eval_cfg.plot_split:
            plot_est = est

    if out is not None:
        paths = out if isinstance(out, EvalOutputs) else EvalOutputs.in_dir(out)
        d = data[eval_cfg.plot_split]
        speed = lambda a: np.linalg.norm(np.asarray(a, np.float64), axis=1)
        save_npz(paths.estimates, split=np.array(eval_cfg.plot_split), pattern=np.array(pattern.name),
                 available=np.array(pattern.available, dtype=np.int64),
                 missing=np.array(pattern.missing, dtype=np.int64),
                 time=d["time"], mission=d["mission"], v_ref=d["v"].astype(np.float64),
                 v_model=plot_est["model"], v_ls4=plot_est["ls4"], v_mmse=plot_est["mmse"],
                 v_imu_ablation=plot_est["imu_ablation"],
                 speed_ref=speed(d["v"]), speed_model=speed(plot_est["model"]), speed_ls4=speed(plot_est["ls4"]),
                 speed_mmse=speed(plot_est["mmse"]), speed_imu_ablation=speed(plot_est["imu_ablation"]),
                 missing_model=plot_est["missing_model"], missing_imu_ablation=plot_est["missing_imu_ablation"],
                 beams_ref=d["beams_ref"], beams_meas=d["beams_meas"])
        write_text(paths.plot, _plot_csv(d, plot_est))
        write_json(paths.metrics, result)  # last: metrics.json present => the others are too
    return result
