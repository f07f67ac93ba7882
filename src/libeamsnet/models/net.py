"""LiBeamsNet (Cohen & Klein): missing DVL beams from the available beams and one second of IMU data.

acc (B,3,100) -> Conv1d(3, 6, k=2) -> tanh -> flatten (594) \
                                                             concat (1188) -> dropout -> FC 512-256-64
gyro (B,3,100) -> the same Conv1d (shared weights) ---------/        -> concat available beams -> Linear
                                                                        -> missing beams (m/s)

Optional input normalisation (off by default, as in the paper) is stored in buffers, so a saved model
carries it and the forward pass always takes physical units.

Options beyond the paper (all off in its recipe, which then builds exactly the network above):
``stats`` adds ``window_stats`` (per IMU channel: mean, std and N_SUB sub-window means of the window)
to the FC input; ``fuse_beams`` feeds the available beams into the first FC layer too (in the paper
they meet the IMU features only in the linear head, so the network cannot form a product such as
speed x yaw rate, the sideslip of a turn); ``pool`` averages the conv output over that many time
steps; ``skip`` adds a linear path from [available beams, statistics] straight to the output, so the
MLP learns a correction on top of a linear regression; ``init: torch`` keeps PyTorch's default
initialisation instead of the reference code's kaiming_uniform on every layer; ``norm: layer`` puts a
LayerNorm before each hidden activation (a unit's input is then centred per sample, so a ReLU unit
rarely stays at 0 for every window).
"""

from __future__ import annotations

import torch
from torch import nn

from ..patterns import Pattern
from .config import ModelConfig

ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "gelu": nn.GELU, "elu": nn.ELU}
N_SUB = 4  # sub-windows of the statistics branch
N_STATS = 6 * (2 + N_SUB)
LOG_EPS = 1e-6  # added to a channel's std (standardised under normalize): far below any IMU's noise floor


def stats_of(cfg: ModelConfig, acc: torch.Tensor, gyro: torch.Tensor) -> torch.Tensor:
    """The statistics branch's raw features of the windows the layers see, as ``cfg`` asks for them."""
    return window_stats(acc, gyro, log_std=cfg.stats_log)


def window_stats(acc: torch.Tensor, gyro: torch.Tensor, n_sub: int = N_SUB, log_std: bool = False) -> torch.Tensor:
    """(B, 3, W) acc and gyro -> (B, 6 (2 + n_sub)): per channel the mean, the std (its log with
    ``log_std``) and the means of ``n_sub`` equal sub-windows minus the mean (the trend within the window)."""
    x = torch.cat([acc, gyro], dim=1)  # (B, 6, W)
    mean = x.mean(dim=2)
    # two-pass population std: the same number as x.std(unbiased=False), ~4x faster on the CPU
    std = (x - mean[:, :, None]).square().mean(dim=2).sqrt()
    if log_std:  # a vibration level is multiplicative (mounting, speed^k): additive in log, no heavy tail
        std = torch.log(std + LOG_EPS)
    w = x.shape[2] - x.shape[2] % n_sub
    sub = x[:, :, :w].reshape(x.shape[0], 6, n_sub, w // n_sub).mean(dim=3) - mean[:, :, None]
    return torch.cat([mean, std, sub.flatten(1)], dim=1)


def standardised(
    cfg: ModelConfig, buf: dict, acc: torch.Tensor, gyro: torch.Tensor, beams: torch.Tensor | None = None
) -> tuple:
    """The inputs in the units the layers see: standardised with the training statistics in ``buf``
    (acc_mean, ..., beams_std) under ``normalize``, otherwise as given (the buffers are 0 and 1 then:
    six no-op kernels per step saved). Shared by LiBeamsNet and the stacked forward (stack_forward.py)."""
    if not cfg.normalize:
        return acc, gyro, beams
    return (
        (acc - buf["acc_mean"]) / buf["acc_std"],
        (gyro - buf["gyro_mean"]) / buf["gyro_std"],
        None if beams is None else (beams - buf["beams_mean"]) / buf["beams_std"],
    )


def scale_stats(cfg: ModelConfig, buf: dict, stats: torch.Tensor) -> torch.Tensor:
    """The statistics as the network uses them: clipped and standardised with the fitted buffers."""
    if not cfg.scales_stats():
        return stats
    return (torch.clamp(stats, buf["stats_lo"], buf["stats_hi"]) - buf["stats_mean"]) / buf["stats_std"]


class LiBeamsNet(nn.Module):
    refitted = False  # checkpoint.load_model: trained with train.refit_skip (a held-out twin exists)

    def __init__(self, cfg: ModelConfig, pattern: Pattern):
        super().__init__()
        self.cfg, self.pattern = cfg, pattern
        n_avail, n_missing = len(pattern.available), len(pattern.missing)
        self.conv = nn.Conv1d(3, cfg.conv_filters, cfg.kernel_size)
        self.conv_act = ACTIVATIONS[cfg.conv_activation]()
        steps = (cfg.window - cfg.kernel_size + 1) // cfg.pool
        flat = 2 * cfg.conv_filters * steps + (N_STATS if cfg.stats else 0) + (n_avail if cfg.fuse_beams else 0)  # 1188
        layers: list[nn.Module] = [nn.Flatten(), nn.Dropout(cfg.dropout)]
        width = flat
        for h in cfg.hidden:
            layers += [
                nn.Linear(width, h),
                *([nn.LayerNorm(h)] if cfg.norm == "layer" else []),
                ACTIVATIONS[cfg.activation](),
            ]
            width = h
        self.fc = nn.Sequential(*layers)
        self.head = nn.Linear(width + n_avail, n_missing)
        self.skip = nn.Linear(n_avail + (N_STATS if cfg.stats else 0), n_missing) if cfg.skip else None
        # Normalisation buffers: identity unless set_normalization() is called.
        self.register_buffer("acc_mean", torch.zeros(1, 3, 1))
        self.register_buffer("acc_std", torch.ones(1, 3, 1))
        self.register_buffer("gyro_mean", torch.zeros(1, 3, 1))
        self.register_buffer("gyro_std", torch.ones(1, 3, 1))
        self.register_buffer("beams_mean", torch.zeros(1, n_avail))
        self.register_buffer("beams_std", torch.ones(1, n_avail))
        if cfg.scales_stats():  # identity until set_stats_scaling()
            self.register_buffer("stats_lo", torch.full((1, N_STATS), -torch.inf))
            self.register_buffer("stats_hi", torch.full((1, N_STATS), torch.inf))
            self.register_buffer("stats_mean", torch.zeros(1, N_STATS))
            self.register_buffer("stats_std", torch.ones(1, N_STATS))
        if cfg.init == "kaiming_uniform":
            for m in self.modules():  # as the BeamsNet reference code
                if isinstance(m, (nn.Conv1d, nn.Linear)):
                    nn.init.kaiming_uniform_(m.weight)

    def set_normalization(self, norm: dict) -> None:
        """``norm`` as in data/windows/norm.json (training split only)."""
        if not self.cfg.normalize:  # forward() skips the buffers then: refuse instead of ignoring them
            raise ValueError("set_normalization() on a model built with normalize: false")
        avail = self.pattern.available_idx
        as_t = lambda k: torch.as_tensor(norm[k], dtype=torch.float32)
        self.acc_mean.copy_(as_t("acc_mean").view(1, 3, 1))
        self.acc_std.copy_(as_t("acc_std").view(1, 3, 1))
        self.gyro_mean.copy_(as_t("gyro_mean").view(1, 3, 1))
        self.gyro_std.copy_(as_t("gyro_std").view(1, 3, 1))
        self.beams_mean.copy_(as_t("beams_mean")[avail].view(1, -1))
        self.beams_std.copy_(as_t("beams_std")[avail].view(1, -1))

    def normalized(self, acc: torch.Tensor, gyro: torch.Tensor, beams: torch.Tensor | None = None) -> tuple:
        return standardised(self.cfg, self._buffers, acc, gyro, beams)

    def scaled_stats(self, stats: torch.Tensor) -> torch.Tensor:
        return scale_stats(self.cfg, self._buffers, stats)

    @torch.no_grad()
    def set_stats_scaling(self, acc: torch.Tensor, gyro: torch.Tensor) -> None:
        """Fit the statistics' buffers on the training windows (physical units, as forward takes them):
        the [q, 1 - q] quantiles for ``stats_clip`` = q (no clip at q = 0), then mean and std."""
        acc, gyro, _ = self.normalized(acc, gyro)
        s = stats_of(self.cfg, acc, gyro).double()
        q = self.cfg.stats_clip
        if q > 0:
            lo, hi = torch.quantile(s, q, dim=0), torch.quantile(s, 1 - q, dim=0)
        else:  # stats_log alone: standardised, never clipped (slow days lie outside the fast days' range)
            lo, hi = torch.full_like(s[0], -torch.inf), torch.full_like(s[0], torch.inf)
        c = torch.clamp(s, lo, hi)
        std = c.std(dim=0, unbiased=False)
        self.stats_lo.copy_(lo.view(1, -1))
        self.stats_hi.copy_(hi.view(1, -1))
        self.stats_mean.copy_(c.mean(dim=0).view(1, -1))
        self.stats_std.copy_(torch.where(std > 1e-12, std, torch.ones_like(std)).view(1, -1))

    def forward(self, acc: torch.Tensor, gyro: torch.Tensor, beams: torch.Tensor) -> torch.Tensor:
        """acc, gyro: (B, 3, window); beams: (B, n_available) measured beams -> (B, n_missing)."""
        acc, gyro, beams = self.normalized(acc, gyro, beams)
        # One conv for both sensors: run it once on the stacked batch (same weights, one kernel call).
        z = self.conv_act(self.conv(torch.cat([acc, gyro], dim=0)))
        if self.cfg.pool > 1:
            z = nn.functional.avg_pool1d(z, self.cfg.pool)
        b = acc.shape[0]
        feats = [z[:b].flatten(1), z[b:].flatten(1)]
        if self.cfg.stats:
            stats = self.scaled_stats(stats_of(self.cfg, acc, gyro))
            feats.append(stats)
        if self.cfg.fuse_beams:
            feats.append(beams)
        out = self.head(torch.cat([self.fc(torch.cat(feats, dim=1)), beams], dim=1))
        if self.skip is not None:
            out = out + self.skip(torch.cat([beams, stats], dim=1) if self.cfg.stats else beams)
        return out
