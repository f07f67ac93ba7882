"""The MMSE prior of ``predict --fallback mmse``: read from the training windows or a JSON file
(``load_prior``), written as JSON (``save_prior``)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..io import load_npz, write_json
from ..physics.baselines import GaussianPrior, fit_gaussian_prior
from .champions import PredictError

DEFAULT_PRIOR = Path("data") / "windows" / "train.npz"


def load_prior(path: str | os.PathLike):
    """The MMSE prior: a JSON ``{"mean": [3], "cov": [[3 x 3]], "n": int}`` (``save_prior``) or a
    windows ``.npz`` with ``v`` (N, 3) (data/windows/train.npz: mean / covariance of the training
    split's reference velocity, as the evaluation's MMSE)."""
    path = Path(path)
    if not path.is_file():
        raise PredictError(
            f"{path}: no MMSE prior there (--fallback mmse needs one: the training windows "
            f"{DEFAULT_PRIOR} of the pipeline, or a JSON written by libeamsnet.deploy.predict.save_prior; "
            "give it with --prior)"
        )
    if path.suffix.lower() == ".json":
        try:
            d = json.loads(path.read_text())
            mean, cov = np.asarray(d["mean"], np.float64), np.asarray(d["cov"], np.float64)
        except (ValueError, KeyError, TypeError) as e:
            raise DataError(path, "file", f"not a prior JSON with mean (3) and cov (3 x 3): {e}") from None
        if mean.shape != (3,) or cov.shape != (3, 3) or not (np.isfinite(mean).all() and np.isfinite(cov).all()):
            raise DataError(
                path, "mean/cov", f"expected finite mean (3,) and cov (3, 3), got {mean.shape}, {cov.shape}"
            )
        _check_cov(path, cov)
        n = d.get("n", 0)
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise DataError(path, "n", f"expected a non-negative integer (the samples behind the prior), got {n!r}")
        return GaussianPrior(mean=mean, cov=cov, n=n)
    return fit_gaussian_prior(load_npz(path, {"v": 2})["v"])


def _check_cov(path: Path, cov: np.ndarray) -> None:
    """A covariance: symmetric and positive semi-definite (else the MMSE gain is silently wrong)."""
    scale = max(float(np.abs(cov).max()), 1e-300)
    if not np.allclose(cov, cov.T, rtol=0.0, atol=1e-9 * scale):
        raise DataError(path, "cov", f"must be symmetric, got {cov.tolist()}")
    low = float(np.linalg.eigvalsh(cov).min())
    if low < -1e-9 * scale:
        raise DataError(path, "cov", f"must be positive semi-definite (a covariance), smallest eigenvalue {low:.3g}")


def save_prior(path: str | os.PathLike, prior) -> None:
    write_json(
        path,
        {"mean": [float(x) for x in prior.mean], "cov": [[float(x) for x in r] for r in prior.cov], "n": int(prior.n)},
    )
