"""The ``linear`` reference: ridge regression of the missing beams on the available beams and a few
per-window IMU statistics, then least squares on all four beams.

It answers "what does a linear learner get from the same inputs?", so that a network is judged against
more than the model-free MMSE. Features of one sample (``imu_features``; 6 IMU channels, acc x, y, z and
gyro x, y, z):

* the available measured beams (k values),
* per channel: the mean and the standard deviation over the 1-s window (12),
* per channel: the means of ``n_sub`` equal sub-windows minus the window mean (6 ``n_sub``): the trend
  within the second (accelerating, turning in or out).

Fitted on the training split only (features standardised with the training statistics; intercept not
penalised); the ridge strength ``alpha`` is the one of ``ALPHAS`` with the lowest validation speed RMSE
after LS. The test split never influences the fit or the choice. The features and the ridge itself are
the ``ridge`` model family's (models/families), at its default features. ``refit_ridge_reference``: the same
ridge refitted on train + val at that strength (``linear_trainval``, like for like with a network trained
with ``train.refit_skip``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..models.families import ridge as ridge_family
from ..models.families.features import FeatureSpec, imu_statistics
from ..models.families.features import design as family_design
from ..models.families.ridge import ALPHAS, ridge, standardizer  # noqa: F401 (ridge, standardizer: the API)
from ..patterns import Pattern
from ..physics.beams import least_squares

N_SUB = 4
SPEC = FeatureSpec(("mean", "std", "sub"), n_sub=N_SUB)  # the reference's features


def imu_features(acc: np.ndarray, gyro: np.ndarray, n_sub: int = N_SUB) -> np.ndarray:
    """(N, 3, W) acc and gyro windows -> (N, 12 + 6 n_sub) float64 statistics (see the module docstring)."""
    return imu_statistics(acc, gyro, FeatureSpec(SPEC.stats, n_sub=n_sub))


def design(pattern: Pattern, d: dict, n_sub: int = N_SUB) -> np.ndarray:
    """The features of every sample of a window split ``d`` (acc, gyro, beams_meas)."""
    return family_design(pattern, d, FeatureSpec(SPEC.stats, n_sub=n_sub))


@dataclass(frozen=True)
class RidgeReference:
    """missing = ((x - mu) / sd) @ coef + intercept, for x = ``design(pattern, d)``."""

    pattern: Pattern
    mu: np.ndarray
    sd: np.ndarray
    coef: np.ndarray  # (n_features, n_missing)
    intercept: np.ndarray  # (n_missing,)
    alpha: float
    n_sub: int = N_SUB

    def predict_missing(self, d: dict, x: np.ndarray | None = None) -> np.ndarray:
        """``x``: ``design(pattern, d)`` when the caller has it already."""
        x = design(self.pattern, d, self.n_sub) if x is None else x
        return ((x - self.mu) / self.sd) @ self.coef + self.intercept

    def velocity(self, d: dict, H: np.ndarray, x: np.ndarray | None = None) -> np.ndarray:
        full = np.array(d["beams_meas"], dtype=np.float64, copy=True)
        full[:, self.pattern.missing_idx] = self.predict_missing(d, x)
        return least_squares(H, full)


def fit_ridge_reference(
    pattern: Pattern, train: dict, val: dict, H: np.ndarray, target: str = "beams_meas", alphas=ALPHAS
) -> RidgeReference:
    """Fit on ``train`` for every alpha; keep the one with the lowest validation speed RMSE after LS (the
    ``ridge`` family's fit at the default features)."""
    m = ridge_family.fit(pattern, train, val, H, {"alphas": alphas, "features": SPEC.as_dict()}, target=target)
    return RidgeReference(pattern, m.mu, m.sd, m.coef, m.intercept, m.alpha)


def refit_ridge_reference(ref: RidgeReference, train: dict, val: dict, target: str = "beams_meas") -> RidgeReference:
    """``ref`` refitted on ``train`` and ``val`` together at its strength (standardised with their joint
    statistics): the like-for-like reference of a network trained with train.refit_skip."""
    both = {
        k: np.concatenate([np.asarray(train[k]), np.asarray(val[k])]) for k in ("acc", "gyro", "beams_meas", target)
    }
    spec = FeatureSpec(SPEC.stats, n_sub=ref.n_sub)
    m = ridge_family.fit_at(ref.pattern, both, ref.alpha, spec, target)
    return RidgeReference(ref.pattern, m.mu, m.sd, m.coef, m.intercept, ref.alpha, ref.n_sub)
