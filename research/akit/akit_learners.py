"""Which memoryless learner finds the speed in A-KIT's IMU windows (issue #11's A-KIT targets): the
``linear`` reference against gradient boosting and small MLPs on the same per-window features, test
speed RMSE after LS (the pipeline's split: runs 1-6 train, 7 validation, 8-9 test).

Features: ``evaluation.linear.design`` (the available beams, per-channel means and stds, sub-window means)
or its first 6 + k columns (beams, means, stds). Gradient boosting: sklearn HistGradientBoostingRegressor,
one per missing beam, settings chosen on validation from three. MLP: sklearn MLPRegressor on the beams,
means and stds, standardised, clipped to the training split's 1 % / 99 % quantiles and standardised
(winsorised), or quantile-normalised (the stds are heavy-tailed: the 99th percentile is ~7x the median),
settings chosen on validation from three. The references (MMSE, LiBeamsNet) are the
README's A-KIT table.
Usage: python research/akit/akit_learners.py --windows /work/akit/data/windows [--patterns missing-2-4,...]
       [--out research/akit/results/learners.json]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from libeamsnet.evaluation.linear import design, fit_ridge_reference
from libeamsnet.io import write_json
from libeamsnet.patterns import PATTERN_NAMES, get_pattern
from libeamsnet.physics.beams import beam_matrix, least_squares
from libeamsnet.physics.metrics import speed_metrics

GBM = ((0.05, 20), (0.05, 50), (0.1, 20))  # (learning rate, min samples per leaf)
MLP = (((64, 64), 1e-3), ((128, 128), 1e-2), ((64,), 1e-1))  # (hidden layers, L2)


def rmse(d: dict, split: str, pattern, missing: np.ndarray, H: np.ndarray) -> float:
    full = d[split]["beams_meas"].astype(np.float64).copy()
    full[:, pattern.missing_idx] = missing
    return speed_metrics(d[split]["v"], least_squares(H, full))["rmse"]


def best_of(d, pattern, H, fits) -> dict:
    """fits: [(settings, predict(split) -> missing)]; the one with the lowest validation RMSE."""
    scored = [(rmse(d, "val", pattern, f("val"), H), rmse(d, "test", pattern, f("test"), H), s) for s, f in fits]
    val, test, settings = min(scored, key=lambda x: x[0])
    return {"val": round(val, 4), "test": round(test, 4), "settings": settings}


def gbm(d, pattern, X) -> list:
    from sklearn.ensemble import HistGradientBoostingRegressor

    y = d["train"]["beams_meas"][:, pattern.missing_idx]
    out = []
    for lr, leaf in GBM:
        ms = [
            HistGradientBoostingRegressor(
                learning_rate=lr, max_iter=300, min_samples_leaf=leaf, early_stopping=False, random_state=0
            ).fit(X["train"], y[:, k])
            for k in range(y.shape[1])
        ]
        out.append(([lr, leaf], lambda s, ms=ms: np.stack([m.predict(X[s]) for m in ms], 1)))
    return out


def mlp(d, pattern, X, scaling: str) -> list:
    from sklearn.neural_network import MLPRegressor
    from sklearn.preprocessing import QuantileTransformer, StandardScaler

    if scaling == "winsorised":  # clipped to the training split's 1 % / 99 % quantiles, then standardised
        lo, hi = np.quantile(X["train"], [0.01, 0.99], axis=0)
        X = {s: np.clip(x, lo, hi) for s, x in X.items()}
    sc = (
        QuantileTransformer(n_quantiles=200, output_distribution="normal", random_state=0)
        if scaling == "quantile"
        else StandardScaler()
    ).fit(X["train"])
    xs = {s: sc.transform(x) for s, x in X.items()}
    y = d["train"]["beams_meas"][:, pattern.missing_idx]
    out = []
    for hidden, alpha in MLP:
        m = MLPRegressor(hidden_layer_sizes=hidden, alpha=alpha, max_iter=2000, random_state=0).fit(xs["train"], y)
        out.append(([list(hidden), alpha], lambda s, m=m: m.predict(xs[s]).reshape(len(xs[s]), -1)))
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", required=True)
    ap.add_argument("--tilt", type=float, default=20.0)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "learners.json"))
    ap.add_argument("--patterns", default=",".join(PATTERN_NAMES), help="comma-separated (default: all ten)")
    a = ap.parse_args(argv)
    d = {s: dict(np.load(f"{a.windows}/{s}.npz")) for s in ("train", "val", "test")}
    H = beam_matrix(a.tilt)
    result = {"command": f"python research/akit/akit_learners.py --windows {a.windows}", "patterns": {}}
    for name in a.patterns.split(","):
        p = get_pattern(name)
        k = len(p.available_idx)
        full = {s: design(p, d[s]) for s in d}
        short = {s: x[:, : k + 12] for s, x in full.items()}  # beams, channel means, channel stds
        ref = fit_ridge_reference(p, d["train"], d["val"], H)
        r = {
            "linear": round(speed_metrics(d["test"]["v"], ref.velocity(d["test"], H))["rmse"], 4),
            "gbm": best_of(d, p, H, gbm(d, p, full)),
            "gbm_means_stds": best_of(d, p, H, gbm(d, p, {s: x[:, k:] for s, x in short.items()})),
            "mlp_standardised": best_of(d, p, H, mlp(d, p, short, "standard")),
            "mlp_winsorised": best_of(d, p, H, mlp(d, p, short, "winsorised")),
            "mlp_quantile": best_of(d, p, H, mlp(d, p, short, "quantile")),
        }
        result["patterns"][name] = r
        print(name, {m: (v if isinstance(v, float) else v["test"]) for m, v in r.items()}, flush=True)
    write_json(a.out, result)
    print(f"-> {a.out}")


if __name__ == "__main__":
    main()
