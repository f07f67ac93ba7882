"""Model-free reference estimators of the DVL velocity.

* ``ls_velocity``: least squares v = pinv(H_o) y_o with the beams in ``idx`` (needs >= 3 beams; with
  all four measured beams it is the floor LiBeamsNet is compared with).
* MMSE with a Gaussian prior on v, from the available beams only (works with 1 or 2 beams, where LS
  cannot): with prior v ~ N(mu, Sigma) and observation y_o = A v + c + n, n ~ N(0, R),

      v_hat = mu + Sigma A^T (A Sigma A^T + R)^-1 (y_o - c - A mu),

  the conditional mean E[v | y_o] (exact for a Gaussian v; the best *linear* estimator otherwise).
  mu and Sigma are the mean and covariance of the reference velocity ``v`` of the TRAINING split
  (``fit_gaussian_prior``); R = sigma^2 I from the error model (``errormodel.noise_covariance``).

  Error model (errormodel.py): y = H (v (1 + s)) + b + n, with s and b constant and known from the
  ``synthesize`` section. With ``use_error_model=True`` (the default in ``mmse_from_config``) the MMSE
  uses exactly that observation model: A = (1 + s) H_o and c = b (the known bias is subtracted from
  y_o, the known scale factor is folded into the geometry). With ``use_error_model=False`` it assumes
  A = H_o, c = 0 (like LS on the raw measured beams). The correction uses only the error model's
  configured values, no test data, so it is an honest (and slightly favourable to the baseline)
  reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DataError
from .beams import SynthesizeConfig, beam_matrix, least_squares, noise_covariance


def _idx(idx, where: str) -> list[int]:
    idx = [int(i) for i in idx]
    if not idx or len(set(idx)) != len(idx) or any(i < 0 or i > 3 for i in idx):
        raise DataError(where, "idx", f"expected distinct 0-based beam indices in 0..3, got {idx}")
    return idx


def _select(beams, idx: list[int], where: str) -> np.ndarray:
    """(N, 4) -> columns ``idx``; an (N, len(idx)) array is taken as already selected."""
    beams = np.asarray(beams, dtype=np.float64)
    if beams.ndim != 2 or beams.shape[1] not in (4, len(idx)):
        raise DataError(where, "beams", f"expected shape (N, 4) or (N, {len(idx)}), got {beams.shape}")
    return beams[:, idx] if beams.shape[1] == 4 else beams


def ls_velocity(H: np.ndarray, beams: np.ndarray, idx) -> np.ndarray:
    """Least-squares velocity (N, 3) from the beams ``idx`` (0-based) of ``beams`` ((N, 4), or
    (N, len(idx)) already restricted to those beams). Raises DataError for fewer than 3 beams, where
    LS is under-determined (the problem LiBeamsNet solves)."""
    idx = _idx(idx, "ls_velocity")
    if len(idx) < 3:
        raise DataError("ls_velocity", "idx", f"least squares needs >= 3 beams for 3 unknowns, got {len(idx)}")
    H = np.asarray(H, dtype=np.float64)
    return least_squares(H[idx], _select(beams, idx, "ls_velocity"))


@dataclass(frozen=True)
class GaussianPrior:
    mean: np.ndarray  # (3,)
    cov: np.ndarray  # (3, 3)
    n: int  # training samples it was fitted on


def fit_gaussian_prior(v_train) -> GaussianPrior:
    """Mean and (unbiased) covariance of the training split's reference velocity ``v`` (N, 3)."""
    v = np.asarray(v_train, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise DataError("fit_gaussian_prior", "v", f"expected shape (N, 3), got {v.shape}")
    if v.shape[0] < 2:
        raise DataError("fit_gaussian_prior", "v", f"needs >= 2 samples for a covariance, got {v.shape[0]}")
    if not np.isfinite(v).all():
        raise DataError("fit_gaussian_prior", "v", "holds NaN/inf")
    return GaussianPrior(mean=v.mean(axis=0), cov=np.cov(v, rowvar=False, ddof=1), n=int(v.shape[0]))


@dataclass(frozen=True)
class MMSEEstimator:
    """Linear MMSE estimator v_hat = mu + (y_o - c - A mu) @ K^T, vectorised over rows."""

    idx: tuple[int, ...]  # 0-based beams it uses
    mean: np.ndarray  # mu (3,)
    A: np.ndarray  # (k, 3) observation matrix
    offset: np.ndarray  # c (k,)
    gain: np.ndarray  # K (3, k)

    def predict(self, beams) -> np.ndarray:
        """``beams``: (N, 4) measured beams (the columns ``idx`` are used) or (N, k) -> v_hat (N, 3)."""
        y = _select(beams, list(self.idx), "MMSEEstimator.predict")
        innov = y - self.offset - self.mean @ self.A.T
        return self.mean + innov @ self.gain.T


def mmse_estimator(
    prior: GaussianPrior, H: np.ndarray, idx, R: np.ndarray, bias: float = 0.0, scale_factor: float = 0.0
) -> MMSEEstimator:
    """MMSE estimator from the beams ``idx`` with y_o = (1 + scale_factor) H_o v + bias + n, n ~ N(0, R)."""
    idx = _idx(idx, "mmse_estimator")
    H = np.asarray(H, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    if H.shape != (4, 3):
        raise DataError("mmse_estimator", "H", f"expected shape (4, 3), got {H.shape}")
    if R.shape != (len(idx), len(idx)):
        raise DataError("mmse_estimator", "R", f"expected shape ({len(idx)}, {len(idx)}), got {R.shape}")
    A = (1.0 + scale_factor) * H[idx]
    PA = A @ prior.cov  # (k, 3) = A Sigma
    S = PA @ A.T + R  # (k, k) innovation covariance
    try:
        gain = np.linalg.solve(S, PA).T  # Sigma A^T S^-1 (S symmetric)
    except np.linalg.LinAlgError:  # singular S (R = 0 with a degenerate prior, or 4 beams with R = 0)
        gain = PA.T @ np.linalg.pinv(S)
    return MMSEEstimator(idx=tuple(idx), mean=prior.mean.copy(), A=A, offset=np.full(len(idx), float(bias)), gain=gain)


def mmse_from_config(prior: GaussianPrior, cfg: SynthesizeConfig, idx, use_error_model: bool = True) -> MMSEEstimator:
    """The MMSE estimator for the beams ``idx`` with the geometry and noise of the ``synthesize``
    section; with ``use_error_model`` the known bias is subtracted and the known scale factor used."""
    idx = _idx(idx, "mmse_from_config")
    p = cfg.values()
    return mmse_estimator(
        prior,
        beam_matrix(cfg.tilt_deg),
        idx,
        noise_covariance(cfg, idx),
        bias=p["bias"] if use_error_model else 0.0,
        scale_factor=p["scale_factor"] if use_error_model else 0.0,
    )


def mmse_velocity(
    prior: GaussianPrior, H: np.ndarray, beams, idx, R: np.ndarray, bias: float = 0.0, scale_factor: float = 0.0
) -> np.ndarray:
    """One-shot form of ``mmse_estimator(...).predict(beams)``."""
    return mmse_estimator(prior, H, idx, R, bias, scale_factor).predict(beams)
