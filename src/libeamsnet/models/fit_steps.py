"""The steps of a training run around Lightning's fit: the statistics scaling, the ridge start, the
starting weights as epoch 0 and the skip path's refit on train + val (``training.train_patterns``)."""

from __future__ import annotations

from ..errors import ConfigError
from .config import ModelConfig

SKIP_KEYS = ("skip.weight", "skip.bias")  # what train.refit_skip changes


def fit_stats_scaling(module, dm) -> None:
    """model.stats_clip / stats_log: every network's statistics scaling from the training windows
    (net.set_stats_scaling)."""
    acc, gyro = dm.split("train").tensors[:2]
    for p in module.keys:
        net = module.net(p)
        net.set_stats_scaling(acc, gyro)
        i, k = module.slot(p)
        module.stacks[i].load_state_of(k, net.state_dict())


def ridge_start(module, dm, model_cfg: ModelConfig) -> None:
    """Every network starts as the ridge fit of its skip path (models/ridge_init.py)."""
    from .ridge_init import ridge_init

    if not model_cfg.skip:
        raise ConfigError("[train]", "skip_init", "ridge needs model.skip: true (the path it initialises)")
    nets = {p: module.net(p) for p in module.keys}
    module.ridge_alpha = ridge_init(nets, dm)
    for p, net in nets.items():
        i, k = module.slot(p)
        module.stacks[i].load_state_of(k, net.state_dict())


def epoch_zero(module, dm) -> None:
    """The starting weights compete for the best epoch (as epoch 0): with a ridge start the network
    can never end worse on the validation split than the linear fit it started from."""
    import torch

    acc, gyro, beams4, target4 = dm.split("val").tensors
    with torch.no_grad():
        for p in module.keys:
            pat = module.pattern_of[p]
            net = module.net(p)
            pred = torch.cat(
                [
                    net(acc[j : j + 4096], gyro[j : j + 4096], beams4[j : j + 4096][:, pat.available_idx])
                    for j in range(0, len(acc), 4096)
                ]
            )
            val = float((pred - target4[:, pat.missing_idx]).double().square().mean())
            module.best[p] = {"epoch": 0, "val_loss": val, "state": module.state(p)}


def refit_skip_path(module, dm) -> None:
    """train.refit_skip: each network's best weights with the skip path refitted on train + val
    (ridge_init.refit_skip, at its ridge start's strength)."""
    import torch

    from .ridge_init import columns, refit_skip

    both = [torch.cat([a, b]) for a, b in zip(dm.split("train").tensors, dm.split("val").tensors)]
    for p in module.keys:
        if p not in module.ridge_alpha:
            raise ConfigError(
                "[train]",
                "refit_skip",
                f"{p}: no ridge strength in the checkpoint (needs a run with skip_init: ridge from its start)",
            )
        best = module.best[p]
        net = module.net(p)
        net.load_state_dict(best["state"])
        held_out = {k: best["state"][k].detach().clone() for k in SKIP_KEYS}  # fitted without val
        refit_skip(net, columns(both, net.pattern), module.ridge_alpha[p])
        module.best[p] = {
            **best,
            "state": {k: v.detach().clone() for k, v in net.state_dict().items()},
            "held_out": held_out,
        }
