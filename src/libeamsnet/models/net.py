"""LiBeamsNet (Cohen & Klein): missing DVL beams from the available beams and one second of IMU data.

acc (B,3,100) -> Conv1d(3, 6, k=2) -> tanh -> flatten (594) \
                                                             concat (1188) -> dropout -> FC 512-256-64
gyro (B,3,100) -> the same Conv1d (shared weights) ---------/        -> concat available beams -> Linear
                                                                        -> missing beams (m/s)

Optional input normalisation (off by default, as in the paper) is stored in buffers, so a saved model
carries it and the forward pass always takes physical units.
"""

from __future__ import annotations

import torch
from torch import nn

from ..patterns import Pattern
from .config import ModelConfig

ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "gelu": nn.GELU, "elu": nn.ELU}


class LiBeamsNet(nn.Module):
    def __init__(self, cfg: ModelConfig, pattern: Pattern):
        super().__init__()
        self.cfg, self.pattern = cfg, pattern
        n_avail, n_missing = len(pattern.available), len(pattern.missing)
        self.conv = nn.Conv1d(3, cfg.conv_filters, cfg.kernel_size)
        self.conv_act = ACTIVATIONS[cfg.conv_activation]()
        flat = 2 * cfg.conv_filters * (cfg.window - cfg.kernel_size + 1)  # 2 * 6 * 99 = 1188
        layers: list[nn.Module] = [nn.Flatten(), nn.Dropout(cfg.dropout)]
        width = flat
        for h in cfg.hidden:
            layers += [nn.Linear(width, h), ACTIVATIONS[cfg.activation]()]
            width = h
        self.fc = nn.Sequential(*layers)
        self.head = nn.Linear(width + n_avail, n_missing)
        # Normalisation buffers: identity unless set_normalization() is called.
        self.register_buffer("acc_mean", torch.zeros(1, 3, 1))
        self.register_buffer("acc_std", torch.ones(1, 3, 1))
        self.register_buffer("gyro_mean", torch.zeros(1, 3, 1))
        self.register_buffer("gyro_std", torch.ones(1, 3, 1))
        self.register_buffer("beams_mean", torch.zeros(1, n_avail))
        self.register_buffer("beams_std", torch.ones(1, n_avail))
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

    def forward(self, acc: torch.Tensor, gyro: torch.Tensor, beams: torch.Tensor) -> torch.Tensor:
        """acc, gyro: (B, 3, window); beams: (B, n_available) measured beams -> (B, n_missing)."""
        if self.cfg.normalize:  # otherwise the buffers are 0 and 1: six no-op kernels per step
            acc = (acc - self.acc_mean) / self.acc_std
            gyro = (gyro - self.gyro_mean) / self.gyro_std
            beams = (beams - self.beams_mean) / self.beams_std
        # One conv for both sensors: run it once on the stacked batch (same weights, one kernel call).
        z = self.conv_act(self.conv(torch.cat([acc, gyro], dim=0)))
        b = acc.shape[0]
        z = torch.cat([z[:b].flatten(1), z[b:].flatten(1)], dim=1)
        return self.head(torch.cat([self.fc(z), beams], dim=1))
