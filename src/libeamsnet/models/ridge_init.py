"""Start every network at the ridge regression of its linear path (``train.skip_init: ridge``).

With ``model.skip`` the network is ``head(MLP(features)) + skip([beams, statistics])``. Fitted in
closed form on the training windows (the strength chosen on the validation windows), the skip path
alone is the ``linear`` reference of the evaluation, on the same normalised inputs the network sees;
the head starts at zero, so the untrained network *is* that regression and training only adds what
the MLP finds on top of it (early stopping keeps the epoch where that helps the validation loss).

``refit_skip`` (``train.refit_skip``): after training, the skip path refitted in closed form on the
training and validation windows together, to the residual the trained MLP leaves, at the strength chosen
here; the validation day's data then informs the final model (docs/training.md, "Coverage").
"""

from __future__ import annotations

import numpy as np
import torch

ALPHAS = tuple(float(a) for a in np.logspace(-4, 2, 13))


@torch.no_grad()
def skip_inputs(net, acc: torch.Tensor, gyro: torch.Tensor, beams: torch.Tensor) -> torch.Tensor:
    """What the network's skip path takes: [normalised beams, statistics of the normalised IMU]."""
    from .net import stats_of

    acc, gyro, beams = net.normalized(acc, gyro, beams)
    return torch.cat([beams, net.scaled_stats(stats_of(net.cfg, acc, gyro))], dim=1) if net.cfg.stats else beams


def _solve(x: np.ndarray, y: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    xm, ym = x.mean(0), y.mean(0)
    xc = x - xm
    coef = np.linalg.solve(xc.T @ xc + alpha * len(x) * np.eye(x.shape[1]), xc.T @ (y - ym))
    return coef, ym - xm @ coef


def fit_skip(net, train: tuple, val: tuple) -> float:
    """Set ``net.skip`` to the ridge fit of the targets on its inputs (train), alpha by validation MSE;
    zero the head. ``train``/``val``: (acc, gyro, beams_available, targets) tensors. -> the alpha."""
    xs = [skip_inputs(net, *split[:3]).double().numpy() for split in (train, val)]
    ys = [split[3].double().numpy() for split in (train, val)]
    best = None
    for alpha in ALPHAS:
        coef, b = _solve(xs[0], ys[0], alpha)
        mse = float(np.mean((xs[1] @ coef + b - ys[1]) ** 2))
        if best is None or mse < best[0]:
            best = (mse, alpha, coef, b)
    _, alpha, coef, b = best
    with torch.no_grad():
        net.skip.weight.copy_(torch.as_tensor(coef.T, dtype=net.skip.weight.dtype))
        net.skip.bias.copy_(torch.as_tensor(b, dtype=net.skip.bias.dtype))
        net.head.weight.zero_()
        net.head.bias.zero_()
    return alpha


@torch.no_grad()
def refit_skip(net, data: tuple, alpha: float) -> None:
    """Refit ``net.skip`` on ``data`` (acc, gyro, beams_available, targets) to what the rest of the
    network leaves (targets minus the MLP's part of the output), at ``alpha``; the MLP is kept."""
    net.eval()  # no dropout in the residual
    x = torch.cat([skip_inputs(net, *(t[j : j + 4096] for t in data[:3])) for j in range(0, len(data[0]), 4096)])
    out = torch.cat([net(*(t[j : j + 4096] for t in data[:3])) for j in range(0, len(data[0]), 4096)])
    rest = out - net.skip(x)  # the head's part: the MLP's correction
    coef, b = _solve(x.double().numpy(), (data[3] - rest).double().numpy(), alpha)
    net.skip.weight.copy_(torch.as_tensor(coef.T, dtype=net.skip.weight.dtype))
    net.skip.bias.copy_(torch.as_tensor(b, dtype=net.skip.bias.dtype))


def ridge_init(nets: dict, dm) -> dict[str, float]:
    """``fit_skip`` for every pattern's network (``nets``: pattern -> LiBeamsNet) from the datamodule's
    train and val splits (all four beams: each network takes its own columns). -> pattern -> alpha."""
    tr, va = dm.split("train").tensors, dm.split("val").tensors
    return {name: fit_skip(net, columns(tr, net.pattern), columns(va, net.pattern)) for name, net in nets.items()}


def columns(tensors, pattern) -> tuple:
    """A split's (acc, gyro, all four beams, all four targets) -> (acc, gyro, the pattern's available
    beams, its missing targets): what fit_skip and refit_skip take."""
    return tensors[0], tensors[1], tensors[2][:, pattern.available_idx], tensors[3][:, pattern.missing_idx]
