"""The history networks of several patterns trained as one (stage ``train_history``, issue #14).

``fit_histories`` trains the patterns' ``HistoryNet``s (models/history.py) side by side: patterns whose
networks have one shape and whose training and validation rows are the same (the outages are drawn
once per split for every pattern, so on complete data they are) share one minibatch stream, and their
MLPs run as batched matrix products, (K, B, n) @ (K, n, h): one optimizer step for K networks instead
of K steps of a network too small to keep the CPU busy. Each network has its own loss, its own rows of
AdamW's state (elementwise: K optimizers in one) and its own best epoch, so it equals the network
``fit_history`` trains alone, to float tolerance (``tests/unit/nav/test_history.py``): the same initial
weights (each is built after re-seeding, as a solo run builds it, which also leaves the random stream
where a solo run leaves it), the same batches, the same per-network arithmetic. Patterns that cannot
share a stream are fitted alone.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .components.numerics import flush_to_zero
from .history import Draw, HistoryConfig, HistoryNet, history_dataset
from .history_fit import fit_info, fit_prepared, history_trainer, loader, new_history_net


class StackedHistory(nn.Module):
    """K HistoryNets of one shape as stacked tensors: ``forward(x (K, B, n_in)) -> (K, B, n_missing)``,
    the forward pass of each HistoryNet on its own rows."""

    def __init__(self, nets: list[HistoryNet]):
        super().__init__()
        self.n_avail = nets[0].n_avail
        self.linear_idx = [i for i, m in enumerate(nets[0].mlp) if isinstance(m, nn.Linear)]
        self.register_buffer("missing", torch.tensor([n.missing for n in nets]))
        self.register_buffer("mean", torch.stack([n.mean for n in nets])[:, None])
        self.register_buffer("std", torch.stack([n.std for n in nets])[:, None])
        layers = [[n.mlp[i] for i in self.linear_idx] for n in nets]
        self.weights = nn.ParameterList(
            [
                nn.Parameter(torch.stack([ls[j].weight.detach().T for ls in layers]).contiguous())
                for j in range(len(self.linear_idx))
            ]
        )  # (K, in, out)
        self.biases = nn.ParameterList(
            [
                nn.Parameter(torch.stack([ls[j].bias.detach() for ls in layers])[:, None].clone())
                for j in range(len(self.linear_idx))
            ]
        )  # (K, 1, out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = (x - self.mean) / self.std
        for j, (w, b) in enumerate(zip(self.weights, self.biases)):
            z = torch.baddbmm(b, z, w)
            if j < len(self.weights) - 1:
                z = torch.relu(z)
        dr = x[:, :, self.n_avail : self.n_avail + 4]
        dr_missing = torch.gather(dr, 2, self.missing[:, None, :].expand(-1, x.shape[1], -1))
        grown = x[:, :, 2 * self.n_avail + 4 : 2 * self.n_avail + 5]  # as HistoryNet.forward
        return dr_missing + grown * z

    def state_of(self, k: int) -> dict[str, torch.Tensor]:
        """Network k's state_dict as HistoryNet has it."""
        out = {"mean": self.mean[k, 0].clone(), "std": self.std[k, 0].clone()}
        for j, i in enumerate(self.linear_idx):
            out[f"mlp.{i}.weight"] = self.weights[j][k].detach().T.clone()
            out[f"mlp.{i}.bias"] = self.biases[j][k, 0].detach().clone()
        return out


def _lit(stack: StackedHistory, cfg: HistoryConfig):
    """The Lightning module: per network the loss, the curve and the best weights of fit_history's module."""
    import lightning.pytorch as pl

    k = len(stack.missing)

    class LitHistoryStack(pl.LightningModule):
        def __init__(self):
            super().__init__()
            self.stack, self.best, self.best_loss = stack, [None] * k, [float("inf")] * k
            self.curves, self._train = [[] for _ in range(k)], []
            self._sse, self._n = None, 0

        def training_step(self, batch, _):
            x, y = batch  # (B, K, n_in), (B, K, m)
            per = (self.stack(x.transpose(0, 1)) - y.transpose(0, 1)).square().mean(dim=(1, 2))  # each one's MSE
            self._train.append((per.detach().double() * len(x), len(x)))
            return per.sum()

        def on_validation_epoch_start(self):
            self._sse, self._n = torch.zeros(k, dtype=torch.float64), 0

        def validation_step(self, batch, _):
            x, y = batch
            err = self.stack(x.transpose(0, 1)) - y.transpose(0, 1)
            self._sse += err.double().square().sum(dim=(1, 2))
            self._n += err.shape[1] * err.shape[2]

        def on_validation_epoch_end(self):
            loss = (self._sse / max(self._n, 1)).tolist()
            train = (sum(a for a, _ in self._train) / sum(n for _, n in self._train)).tolist() if self._train else None
            for j in range(k):
                row = {"epoch": self.current_epoch + 1 if train else 0, "val_loss": loss[j]}
                if train:
                    row["train_loss"] = train[j]
                self.curves[j].append(row)
                if loss[j] < self.best_loss[j]:
                    self.best_loss[j], self.best[j] = loss[j], self.stack.state_of(j)
            self._train = []

        def configure_optimizers(self):
            return torch.optim.AdamW(self.stack.parameters(), lr=cfg.lr, weight_decay=1e-4)

    return LitHistoryStack()


def _fit_stack(patterns: list[str], data: dict, cfg: HistoryConfig) -> dict:
    """One stack of ``patterns`` (same shape, same rows): {pattern: (net, info)} as fit_history returns."""
    nets = [new_history_net(p, data[p][0], cfg) for p in patterns]  # each seeded: a solo run's weights
    lit = _lit(StackedHistory(nets), cfg)
    stacked = [np.stack([data[p][i] for p in patterns], axis=1) for i in range(4)]  # xt, yt, xv, yv
    trainer = history_trainer(cfg)
    val_loader = loader(stacked[2], stacked[3], cfg.batch_size, False)
    trainer.validate(lit, val_loader, verbose=False)  # epoch 0: pure dead reckoning
    dead_reckoning = list(lit.best_loss)
    with flush_to_zero():  # AdamW's moments of dead units go subnormal (components/numerics.py)
        trainer.fit(lit, loader(stacked[0], stacked[1], cfg.batch_size, True), val_loader)
    out = {}
    for j, (p, net) in enumerate(zip(patterns, nets)):
        net.load_state_dict(lit.best[j])
        out[p] = (
            net.eval(),
            fit_info(lit.best_loss[j], dead_reckoning[j], lit.curves[j], len(data[p][0]), len(data[p][2])),
        )
    return out


def fit_histories(
    patterns: list[str], train: Draw, val: Draw, cfg: HistoryConfig, nets_lb: dict | None = None, stack: bool = True
) -> dict:
    """{pattern: (net, info)}, each as ``fit_history(pattern, train, val, cfg, nets_lb[pattern])`` gives it
    plus ``seconds`` (the wall time of the fit that trained it: a stack's networks share theirs);
    patterns of one shape and the same rows are trained as one stack (``stack=False``: each alone)."""
    import time

    nets_lb = nets_lb or {}
    data, groups = {}, {}
    for p in patterns:
        (xt, yt, rt), (xv, yv, rv) = (history_dataset(d, p, cfg, nets_lb.get(p)) for d in (train, val))
        data[p] = (xt, yt, xv, yv)
        key = (xt.shape[1], yt.shape[1], rt.tobytes(), rv.tobytes())
        groups.setdefault(key if stack else p, []).append(p)
    out = {}
    for g in groups.values():
        t0 = time.perf_counter()
        fits = {g[0]: fit_prepared(g[0], data[g[0]], cfg)} if len(g) == 1 else _fit_stack(g, data, cfg)
        for _, info in fits.values():
            info["seconds"] = round(time.perf_counter() - t0, 2)
        out.update(fits)
    return {p: out[p] for p in patterns}
