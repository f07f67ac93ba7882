"""Does a network learn? The fraction of dead ReLU units per hidden layer (docs/training.md).

A unit is dead on a batch when its activation is 0 for every sample: its weights then get no gradient
and the network has one feature fewer. At the paper's recipe every unit of the pair models' last
64-wide layer ends dead: the network is a linear map of the available beams.
"""

from __future__ import annotations

import torch
from torch import nn


@torch.no_grad()
def dead_fractions(net: nn.Module, acc: torch.Tensor, gyro: torch.Tensor, beams4: torch.Tensor, pattern) -> list[float]:
    """Per ReLU layer of ``net`` (in order): the fraction of its units that output 0 on every sample of
    the batch. ``beams4`` holds all four beams; the pattern's available ones are fed."""
    outs: list[torch.Tensor] = []
    hooks = [m.register_forward_hook(lambda _m, _i, o: outs.append(o)) for m in net.modules() if isinstance(m, nn.ReLU)]
    was = net.training
    net.eval()
    try:
        net(acc, gyro, beams4[:, pattern.available_idx])
    finally:
        for h in hooks:
            h.remove()
        net.train(was)
    return [float((o.reshape(o.shape[0], -1) > 0).any(dim=0).logical_not().float().mean()) for o in outs]


def last_layer_dead(fractions: list[float]) -> bool:
    """True when the last hidden ReLU layer is entirely dead (the stage warns and tags the run)."""
    return bool(fractions) and fractions[-1] >= 1.0
