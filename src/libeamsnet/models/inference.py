"""Inference with a trained LiBeamsNet: regressed missing beams, batched, and the LS velocity from them."""

from __future__ import annotations

import numpy as np

from ..errors import DataError
from ..patterns import Pattern
from ..physics.beams import least_squares
from ..physics.gravity import remove_gravity


def check_model(model, pattern: Pattern) -> int:
    """The model must be a LiBeamsNet of ``pattern``; returns its window length."""
    mp = getattr(model, "pattern", None)
    if mp is None or not hasattr(model, "cfg"):
        raise DataError("<model>", "type", f"expected a LiBeamsNet model, got {type(model).__name__}")
    if tuple(mp.missing) != tuple(pattern.missing):
        raise DataError("<model>", "pattern", f"model was trained for {mp.name}, evaluating {pattern.name}")
    return int(model.cfg.window)


def network_gravity(model) -> float:
    """The g [m/s^2] ``model`` was trained without (``cfg.input_gravity``, window.gravity: remove); 0: raw."""
    cfg = getattr(model, "cfg", model)  # a network's config, or a fitted family (models/families) itself
    return float(getattr(cfg, "input_gravity", 0.0) or 0.0)


def model_acc(model, acc: np.ndarray, attitude: np.ndarray | None) -> np.ndarray:
    """(K, 3, W) raw accelerometer windows as ``model`` takes them. A network trained on windows with
    gravity removed (``cfg.input_gravity`` > 0, window.gravity: remove) gets gravity's projection at each
    window's ping subtracted, from ``attitude`` (K, 3) roll, pitch, yaw; a window without it (no channel,
    or a NaN roll/pitch) becomes NaN, so the callers' rule for non-finite windows leaves it out. Any
    other network: ``acc`` as is."""
    g = network_gravity(model)
    if g == 0.0:
        return acc
    if attitude is None:
        return np.full(np.shape(acc), np.nan, np.float32)
    return remove_gravity(acc, attitude, g)  # NaN attitude rows -> NaN windows


def check_windows_gravity(model, ckpt_path, windows_dir) -> None:
    """A network scored on window files must have been trained on windows of the same gravity rule
    (window.gravity): else its acc input is off by g at every sample. DataError naming both."""
    from .checkpoint import windows_gravity

    g_model, g_win = network_gravity(model), windows_gravity(windows_dir)
    if g_model != g_win:
        raise DataError(
            ckpt_path,
            "model.input_gravity",
            f"is {g_model} m/s^2 but the windows in {windows_dir} "
            f"remove {g_win} (window.gravity): retrain, or window the data as the model was trained",
        )


def predict_missing(
    model, acc: np.ndarray, gyro: np.ndarray, beams_avail: np.ndarray, batch_size: int = 4096
) -> np.ndarray:
    """Regressed missing beams (N, n_missing) float64, batched, in eval mode under inference_mode.

    ``acc`` / ``gyro`` may be (N, 3, W) or a single (3, W) window broadcast to every sample (the IMU
    ablation). The model's train/eval mode is restored afterwards.
    """
    if not hasattr(model, "parameters"):  # a fitted family (models/families): no batches, no torch
        return family_missing(model, acc, gyro, beams_avail)
    import torch

    n = len(beams_avail)
    param = next(model.parameters(), None)
    device = param.device if param is not None else torch.device("cpu")
    as_t = lambda a: torch.as_tensor(np.ascontiguousarray(a, dtype=np.float32), device=device)
    acc_t, gyro_t, beams_t = as_t(acc), as_t(gyro), as_t(beams_avail)
    was_training = model.training
    model.eval()
    out = []
    try:
        with torch.inference_mode():
            for i in range(0, n, batch_size):
                j = min(i + batch_size, n)
                a = acc_t.expand(j - i, -1, -1) if acc_t.ndim == 2 else acc_t[i:j]
                g = gyro_t.expand(j - i, -1, -1) if gyro_t.ndim == 2 else gyro_t[i:j]
                out.append(model(a, g, beams_t[i:j]).double().cpu())
    finally:
        model.train(was_training)
    pred = torch.cat(out).numpy() if out else np.zeros((0, len(model.pattern.missing)))
    if pred.shape != (n, len(model.pattern.missing)):
        raise DataError("<model>", "output", f"expected shape {(n, len(model.pattern.missing))}, got {pred.shape}")
    if not np.isfinite(pred).all():
        raise DataError("<model>", "output", "holds NaN/inf")
    return pred


def family_missing(fitted, acc: np.ndarray, gyro: np.ndarray, beams_avail: np.ndarray) -> np.ndarray:
    """``predict_missing`` of a fitted family (``Fitted.predict_missing`` on a window split)."""
    n = len(beams_avail)
    acc, gyro = (np.broadcast_to(a, (n, *np.shape(a)[-2:])) for a in (acc, gyro))  # a (3, W) window: every sample
    beams = np.full((n, 4), np.nan)
    beams[:, fitted.pattern.available_idx] = beams_avail
    pred = np.asarray(fitted.predict_missing({"acc": acc, "gyro": gyro, "beams_meas": beams}), np.float64)
    if not np.isfinite(pred).all():
        raise DataError("<model>", "output", f"{fitted.family}: holds NaN/inf")
    return pred


def model_velocity(H: np.ndarray, pattern: Pattern, beams_meas: np.ndarray, missing_pred: np.ndarray) -> np.ndarray:
    """LS on the measured available beams completed with the regressed missing beams."""
    full = np.array(beams_meas, dtype=np.float64, copy=True)
    full[:, pattern.missing_idx] = missing_pred
    return least_squares(H, full)


def imu_mean_windows(train: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Training-set mean acc and gyro windows, (3, W) float32 each (mean over samples, float64 sum)."""
    return (
        train["acc"].mean(axis=0, dtype=np.float64).astype(np.float32),
        train["gyro"].mean(axis=0, dtype=np.float64).astype(np.float32),
    )
