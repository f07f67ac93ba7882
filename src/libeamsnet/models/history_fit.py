"""Training one history network with Lightning (``fit_history``) and what the stacked trainer
(``history_stack``) shares with it: the data loaders, the trainer, the fit's summary."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ..patterns import get_pattern
from .components.numerics import flush_to_zero
from .history import Draw, HistoryConfig, HistoryNet, dataset


def lit_module(net: HistoryNet, cfg: HistoryConfig):
    import lightning.pytorch as pl

    class LitHistory(pl.LightningModule):
        def __init__(self):
            super().__init__()
            self.net, self.best, self.best_loss = net, None, float("inf")
            self.curve, self._train = [], []  # per epoch (step = epoch: 0 = before training) for MLflow

        def training_step(self, batch, _):
            x, y = batch
            loss = nn.functional.mse_loss(self.net(x), y)
            self._train.append((float(loss.detach()) * len(x), len(x)))
            return loss

        def validation_step(self, batch, _):
            x, y = batch
            self.log("val_loss", nn.functional.mse_loss(self.net(x), y), prog_bar=False, reduce_fx="mean")

        def on_validation_epoch_end(self):
            loss = float(self.trainer.callback_metrics["val_loss"])
            row = {"epoch": self.current_epoch + 1 if self._train else 0, "val_loss": loss}
            if self._train:  # the epoch's mean training loss over its samples
                row["train_loss"] = sum(a for a, _ in self._train) / sum(n for _, n in self._train)
            self.curve.append(row)
            self._train = []
            if loss < self.best_loss:  # keep the best epoch's weights (the initial state competes too)
                self.best_loss, self.best = loss, {k: v.clone() for k, v in self.net.state_dict().items()}

        def configure_optimizers(self):
            return torch.optim.AdamW(self.net.parameters(), lr=cfg.lr, weight_decay=1e-4)

    return LitHistory()


class IndexTensors:
    """A batch sampler's index lists as tensors (what ``TensorBatches`` takes)."""

    def __init__(self, batches):
        self.batches = batches

    def __iter__(self):
        return (torch.as_tensor(b) for b in self.batches)

    def __len__(self) -> int:
        return len(self.batches)


def loader(x: np.ndarray, y: np.ndarray, batch_size: int, shuffle: bool):
    """Whole batches by one index_select per tensor. The batches (and the random draws that shuffle
    them) are those of ``DataLoader(TensorDataset(x, y), batch_size, shuffle)``, whose per-sample
    indexing and collation took most of this stage's time."""
    from torch.utils.data import BatchSampler, DataLoader, RandomSampler, SequentialSampler

    from ..data.datamodule import TensorBatches, _identity

    ds = TensorBatches(torch.from_numpy(x), torch.from_numpy(y))
    order = RandomSampler(range(len(ds))) if shuffle else SequentialSampler(range(len(ds)))
    return DataLoader(
        ds,
        sampler=IndexTensors(BatchSampler(order, batch_size, drop_last=False)),
        batch_size=None,
        collate_fn=_identity,
    )


def new_history_net(pattern: str, xt: np.ndarray, cfg: HistoryConfig) -> HistoryNet:
    """The untrained network of ``pattern``, its inputs standardised by the training inputs ``xt``. Seeded
    here, so that a fit alone and a fit in a stack (history_stack.py) start from the same weights and
    leave the random stream (which shuffles the batches) in the same state."""
    p = get_pattern(pattern)
    torch.manual_seed(cfg.seed)
    net = HistoryNet(len(p.available_idx), p.missing_idx, cfg.hidden, cfg.memoryless)
    net.mean.copy_(torch.from_numpy(xt.mean(axis=0)))
    net.std.copy_(torch.from_numpy(xt.std(axis=0) + 1e-6))
    return net


def history_trainer(cfg: HistoryConfig):
    import lightning.pytorch as pl

    return pl.Trainer(
        max_epochs=cfg.epochs,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        accelerator="cpu",
        devices=1,
    )


def fit_info(best_loss: float, dead_reckoning: float, curve: list[dict], n_train: int, n_val: int) -> dict:
    """What a fit returns beside the network (fit_history's docstring)."""
    return {
        "val_loss": best_loss,
        "val_loss_dead_reckoning": dead_reckoning,
        "best_epoch": min(curve, key=lambda r: r["val_loss"])["epoch"],
        "n_train": n_train,
        "n_val": n_val,
        "curve": curve,
    }


def fit_history(pattern: str, train: Draw, val: Draw, cfg: HistoryConfig, net_lb=None) -> tuple[HistoryNet, dict]:
    """Train the pattern's history network on the training split's outages ``train`` (draw), keep the
    epoch with the lowest validation loss on the validation split's ``val``. Returns (net, {"val_loss", "val_loss_dead_reckoning",
    "best_epoch", "n_train", "n_val", "curve": [{"epoch", "val_loss", "train_loss"}, ...]}) (epoch 0: before
    training, no train_loss)."""
    return fit_prepared(pattern, (*dataset(train, pattern, cfg, net_lb), *dataset(val, pattern, cfg, net_lb)), cfg)


def fit_prepared(pattern: str, data: tuple, cfg: HistoryConfig) -> tuple[HistoryNet, dict]:
    """``fit_history`` on its datasets ``data`` = (xt, yt, xv, yv) (``dataset`` of the two draws)."""
    xt, yt, xv, yv = data
    net = new_history_net(pattern, xt, cfg)
    lit = lit_module(net, cfg)
    trainer = history_trainer(cfg)
    val_loader = loader(xv, yv, cfg.batch_size, False)
    trainer.validate(lit, val_loader, verbose=False)  # epoch 0: pure dead reckoning
    dead_reckoning = lit.best_loss
    with flush_to_zero():  # AdamW's moments of dead units go subnormal (components/numerics.py)
        trainer.fit(lit, loader(xt, yt, cfg.batch_size, True), val_loader)
    net.load_state_dict(lit.best)
    return net.eval(), fit_info(lit.best_loss, dead_reckoning, lit.curve, len(xt), len(xv))
