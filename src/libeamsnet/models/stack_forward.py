"""K LiBeamsNet networks' forward pass written with batched kernels (``StackedNets``' fast path).

``torch.func.vmap(functional_call)`` runs any architecture, but on the CPU every op of the network
then pays vmap's dispatch, and what the K networks share is still computed K times: their IMU inputs
are standardised with the same training statistics, so the per-window statistics and the conv input
are one tensor, not K. Here, for LiBeamsNet only:

* the IMU windows are standardised and their statistics computed once (when every network's IMU and
  statistics buffers agree, which they do for networks trained on one windows directory; otherwise
  ``StackedNets`` keeps the vmap path);
* the K convolutions are one matrix product: the (2B x L) windows of kernel_size samples times the
  K x C filters side by side (mkldnn's conv1d was slower than this for 6 filters of 2 taps);
* each linear layer is one ``baddbmm`` with the (K, in, out) weights ``StackedNets`` stores;
* dropout draws the one (B, features) mask a solo network draws (vmap's ``randomness="same"``).

The arithmetic is each network's own, in another summation order: the outputs equal the solo
networks' to float rounding (``tests/unit/test_stack.py``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .components.dropout import FastDropout
from .net import LiBeamsNet, scale_stats, standardised, stats_of

SHARED_BUFFERS = ("acc_mean", "acc_std", "gyro_mean", "gyro_std", "stats_lo", "stats_hi", "stats_mean", "stats_std")


def applies(base: nn.Module, buffers: dict[str, torch.Tensor]) -> bool:
    """Whether the fast path computes this stack: a LiBeamsNet whose K networks share their IMU
    standardisation and statistics scaling (rows of every such buffer equal)."""
    if type(base) is not LiBeamsNet:
        return False
    return all(torch.equal(buffers[n], buffers[n][:1].expand_as(buffers[n])) for n in SHARED_BUFFERS if n in buffers)


def _conv_features(base: LiBeamsNet, weight: torch.Tensor, bias: torch.Tensor, acc, gyro) -> torch.Tensor:
    """(K, B, 2 C L') flattened conv features, acc's then gyro's, each channel-major as in the solo net."""
    k, c, c_in, ks = weight.shape
    x = torch.cat([acc, gyro], 0)  # (2B, 3, W): one conv for both sensors, as LiBeamsNet.forward
    pool = base.cfg.pool
    b2, steps = x.shape[0], (x.shape[2] - ks + 1) // pool  # avg_pool1d drops the remainder: not computed
    patches = x.unfold(2, ks, 1)[:, :, : steps * pool].permute(0, 2, 1, 3).reshape(b2 * steps * pool, c_in * ks)
    z = torch.addmm(bias.reshape(1, k * c), patches, weight.reshape(k * c, c_in * ks).t())
    z = base.conv_act(z).view(b2, steps, pool, k * c)
    z = z.mean(2) if pool > 1 else z.view(b2, steps, k * c)  # avg_pool1d: non-overlapping means
    return z.view(2, b2 // 2, steps, k, c).permute(3, 1, 0, 4, 2).reshape(k, b2 // 2, 2 * c * steps)


def _dropout(m: nn.Dropout, x: torch.Tensor) -> torch.Tensor:
    """x (K, B, F) with one (B, F) mask for all K, drawn as the solo network's dropout draws it."""
    if not m.training or m.p == 0.0:
        return x
    if isinstance(m, FastDropout):
        keep = torch.rand(x.shape[1:], dtype=x.dtype, device=x.device) >= m.p
        return x * keep.to(x.dtype).mul_(1.0 / (1.0 - m.p))
    return x * F.dropout(torch.ones(x.shape[1:], dtype=x.dtype, device=x.device), m.p, True)


def _linear(x: torch.Tensor, weight_t: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    return torch.baddbmm(bias.unsqueeze(1), x, weight_t)


def forward(
    base: LiBeamsNet,
    params: dict[str, torch.Tensor],
    weights_t: dict[str, torch.Tensor],
    buffers: dict[str, torch.Tensor],
    acc,
    gyro,
    beams,
) -> torch.Tensor:
    """``LiBeamsNet.forward`` of K networks: shared ``acc``, ``gyro`` (B, 3, W), per-network ``beams``
    (K, B, k) -> (K, B, m). ``params``: name -> (K, *solo shape) for all but the linear weights, which
    ``weights_t`` holds as (K, in, out); ``buffers`` as stacked (``applies`` must hold)."""
    cfg = base.cfg
    # the shared buffers' first row (all rows agree), the beams' per network: (K, 1, k) against (K, B, k)
    buf = {**buffers, **{n: buffers[n][0] for n in SHARED_BUFFERS if n in buffers}}
    acc, gyro, beams = standardised(cfg, buf, acc, gyro, beams)
    k = beams.shape[0]
    feats = [_conv_features(base, params["conv.weight"], params["conv.bias"], acc, gyro)]
    if cfg.stats:
        stats = scale_stats(cfg, buf, stats_of(cfg, acc, gyro))
        stats = stats.expand(k, *stats.shape)
        feats.append(stats)
    if cfg.fuse_beams:
        feats.append(beams)
    x = torch.cat(feats, 2)
    for i, m in enumerate(base.fc):
        name = f"fc.{i}"
        if isinstance(m, nn.Dropout):
            x = _dropout(m, x)
        elif isinstance(m, nn.Linear):
            x = _linear(x, weights_t[f"{name}.weight"], params[f"{name}.bias"])
        elif isinstance(m, nn.LayerNorm):
            x = F.layer_norm(x, m.normalized_shape, eps=m.eps) * params[f"{name}.weight"].unsqueeze(1) + params[
                f"{name}.bias"
            ].unsqueeze(1)
        elif not isinstance(m, nn.Flatten):  # the activations (no parameters)
            x = m(x)
    out = _linear(torch.cat([x, beams], 2), weights_t["head.weight"], params["head.bias"])
    if base.skip is not None:
        skip_in = torch.cat([beams, stats], 2) if cfg.stats else beams
        out = out + _linear(skip_in, weights_t["skip.weight"], params["skip.bias"])
    return out
