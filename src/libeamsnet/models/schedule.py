"""Learning-rate schedules as a factor of ``train.lr`` (set on the optimizer before every step)."""

from __future__ import annotations

import math

SCHEDULERS = ("none", "cosine", "onecycle")


def lr_factor(kind: str, step: int, total: int, warmup: float = 0.0) -> float:
    """The factor at optimizer step ``step`` of ``total``. ``warmup``: the fraction of the run over which
    the factor rises linearly from 0 (cosine). ``onecycle``: linear warm-up over the first 30 %, then
    cosine to 0 (PyTorch's OneCycleLR shape without its momentum cycling)."""
    if kind == "none":
        return 1.0
    x = min(max(step / max(total, 1), 0.0), 1.0)
    if kind == "onecycle":
        warmup = 0.3
    if warmup > 0 and x < warmup:
        return (x + 1.0 / max(total, 1)) / warmup
    y = (x - warmup) / max(1.0 - warmup, 1e-12)
    return 0.5 * (1.0 + math.cos(math.pi * y))
