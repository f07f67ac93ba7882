"""The LightningModule that trains LiBeamsNet.

Why this is not the textbook LightningModule: at batch 32 one training step of this ~0.76 M-parameter
network takes ~4 ms on the 2-core development CPU, so fixed per-step costs matter. Measured there
(CPU time per step): Lightning's own per-batch loop ~0.4 ms (automatic optimization ~0.7 ms), the
default RMSprop step ~1.3-2 ms (five passes over 3 MB plus a fresh 2.4 MB temporary), dropout's
``bernoulli_`` ~0.3 ms. Hence, all with the same mathematics:

* ``components.optimizers.FastRMSprop``: torch's RMSprop update as one compiled kernel.
* manual optimization: zero_grad / backward / step as three calls, without the closure machinery;
  a Lightning batch may hold several minibatches (one optimizer step each, see
  ``WindowDataModule(steps_per_batch=...)``), so Lightning's per-batch cost is paid once per chunk.
* the epoch losses are summed in tensors and logged once per epoch (no per-step ``self.log``).
* ``components.dropout.FastDropout``: the same inverted dropout with the mask drawn by ``torch.rand``.
"""

from __future__ import annotations

import math
import time

import torch
import torch.nn.functional as F
from lightning.pytorch import LightningModule

from ..errors import LibeamsnetError
from ..patterns import get_pattern
from .components.dropout import use_fast_dropout
from .components.optimizers import build_optimizer
from .config import ModelConfig
from .net import LiBeamsNet


class TrainingDiverged(LibeamsnetError, FloatingPointError):
    """The epoch's training loss is NaN/inf (usually a too-large learning rate)."""


class LiBeamsNetModule(LightningModule):
    """Trains ``LiBeamsNet`` with MSE on the missing beams. hparams: pattern, model config, optimizer
    settings (saved in every checkpoint, which is how ``load_model`` rebuilds the network)."""

    def __init__(self, pattern: str, model: dict, optimizer: str = "rmsprop", lr: float = 0.01,
                 weight_decay: float = 0.0, batch_size: int = 32, seed: int = 0, compile_optimizer: bool = True,
                 fast_dropout: bool = True):
        super().__init__()
        self.save_hyperparameters()
        self.model = LiBeamsNet(ModelConfig(**model), get_pattern(pattern))
        if fast_dropout:
            use_fast_dropout(self.model)
        self.automatic_optimization = False
        self.history: list[dict] = []
        self.history_start: int | None = None  # len(history) when this fit started (set in on_train_start)
        self._plain = False  # raw optimizer steps (set in on_train_start, see _plain_steps)
        self._reset_sums()

    def _reset_sums(self) -> None:
        # The step losses are kept as (detached 0-d tensor, n values) and reduced once per epoch: no
        # host sync and no extra tensor op per step.
        self._train_losses: list[tuple[torch.Tensor, int]] = []
        self._val_sse = torch.zeros((), dtype=torch.float64)
        self._val_n = 0

    def forward(self, acc, gyro, beams):
        return self.model(acc, gyro, beams)

    def configure_optimizers(self):
        hp = self.hparams
        return build_optimizer(hp.optimizer, self.parameters(), hp.lr, hp.weight_decay, hp.compile_optimizer)

    def training_step(self, batch, batch_idx):
        # A batch may be a chunk of several minibatches (TrainConfig.steps_per_batch): one optimizer
        # step per ``batch_size`` rows, in order -- the same steps as one Lightning batch each.
        acc, gyro, beams, target = batch
        lopt = self.optimizers()
        plain = self._plain
        bs = self.hparams.batch_size
        for i in range(0, target.shape[0], bs):
            y = target[i:i + bs]
            loss = F.mse_loss(self.model(acc[i:i + bs], gyro[i:i + bs], beams[i:i + bs]), y)
            lopt.zero_grad()
            if plain:
                # What manual_backward + LightningOptimizer.step reduce to on one device at 32/64-bit
                # precision, minus the per-step on_after_backward / on_before_optimizer_step hooks
                # (none of ours uses them); the loop's step counter (global_step) still advances.
                loss.backward()
                lopt._on_before_step()
                lopt.optimizer.step()
                lopt._on_after_step()
            else:
                self.manual_backward(loss)
                lopt.step()
            self._train_losses.append((loss.detach(), y.numel()))

    def _plain_steps(self) -> bool:
        """True when the raw optimizer and loss.backward() are exactly what Lightning would call: one
        process on one device at 32/64-bit precision (no gradient scaler, no DDP/FSDP/DeepSpeed).
        Decided once per fit (on_train_start), not per step."""
        from lightning.pytorch.plugins.precision import DoublePrecision, Precision
        from lightning.pytorch.strategies import SingleDeviceStrategy

        strategy = self.trainer.strategy
        return (type(strategy) is SingleDeviceStrategy
                and type(strategy.precision_plugin) in (Precision, DoublePrecision))

    # --- per-epoch bookkeeping -------------------------------------------------------------------
    # ``history`` (one dict per finished epoch) travels in every checkpoint, so train_metrics.json
    # after a resume still knows the best epoch and the losses of the epochs before it.

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["libeamsnet_history"] = list(self.history)

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        self.history = list(checkpoint.get("libeamsnet_history", []))

    def on_train_start(self) -> None:
        self.history_start = len(self.history)
        self._plain = self._plain_steps()

    def on_train_epoch_start(self) -> None:
        # Dropout masks from a generator state that depends only on (seed, epoch), like the shuffling:
        # a run resumed from last.ckpt then continues exactly as the uninterrupted run would have.
        torch.manual_seed(self.hparams.seed * 1_000_003 + self.current_epoch + 1)
        self._train_losses = []
        self._epoch_t0, self._train_time = time.perf_counter(), None

    def _train_loss(self) -> float:
        if not self._train_losses:
            return float("nan")
        losses = torch.stack([l for l, _ in self._train_losses]).double()
        counts = torch.tensor([n for _, n in self._train_losses], dtype=torch.float64)
        return float((losses * counts).sum() / counts.sum())

    def _record(self, val_loss: float | None) -> None:
        if self._train_time is None:
            self._train_time = time.perf_counter() - self._epoch_t0
        train_loss = self._train_loss()
        if not math.isfinite(train_loss):
            raise TrainingDiverged(f"training loss became {train_loss} in epoch {self.current_epoch + 1}"
                                   " (try a lower train.lr)")
        self.history.append({"epoch": self.current_epoch + 1, "train_loss": train_loss, "val_loss": val_loss,
                             "train_time_s": round(self._train_time, 4)})

    def on_train_epoch_end(self) -> None:
        self.log("train_loss", self._train_loss(), on_step=False, on_epoch=True)
        if not self.history or self.history[-1]["epoch"] != self.current_epoch + 1:
            self._record(None)  # an epoch without validation (val_every > 1)

    def on_validation_epoch_start(self) -> None:
        if self.trainer.training and getattr(self, "_train_time", 0) is None:
            self._train_time = time.perf_counter() - self._epoch_t0  # training steps only
        self._val_sse = torch.zeros((), dtype=torch.float64)
        self._val_n = 0

    def validation_step(self, batch, batch_idx):
        acc, gyro, beams, target = batch
        err = self.model(acc, gyro, beams) - target
        self._val_sse += err.square().sum()
        self._val_n += target.numel()

    def on_validation_epoch_end(self) -> None:
        # Exact mean over all validation values, whatever the (last) batch sizes.
        val_loss = float(self._val_sse / max(self._val_n, 1))
        self.log("val_loss", val_loss, on_step=False, on_epoch=True)
        if self.trainer.state.fn == "fit" and not self.trainer.sanity_checking:
            self._record(val_loss)
