"""Dropout with the mask drawn by ``torch.rand`` (the same distribution as ``nn.Dropout``, cheaper on the CPU)."""

from __future__ import annotations

import torch
from torch import nn


class FastDropout(nn.Dropout):
    """``nn.Dropout`` (inverted dropout, keep probability 1-p, survivors scaled by 1/(1-p)) with the mask
    drawn by ``torch.rand`` instead of ``bernoulli_``: on the CPU, bernoulli_ sets up an MKL random
    stream on every call, ~0.3 ms for a (32, 1188) batch against ~0.05 ms for rand."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        keep = torch.rand_like(x) >= self.p  # P(keep) = 1 - p
        return x * keep.to(x.dtype).mul_(1.0 / (1.0 - self.p))


def use_fast_dropout(model: nn.Module) -> None:
    """Swap every nn.Dropout of ``model`` for FastDropout (no parameters: the state_dict is unchanged)."""
    for name, child in list(model.named_children()):
        if type(child) is nn.Dropout:
            setattr(model, name, FastDropout(child.p))
        else:
            use_fast_dropout(child)
