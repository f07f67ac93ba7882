"""The LightningModule that trains LiBeamsNet, and its optimizers.

Why this is not the textbook LightningModule: at batch 32 one training step of this ~0.76 M-parameter
network takes ~4 ms on the 2-core development CPU, so fixed per-step costs matter. Measured there
(CPU time per step): Lightning's own per-batch loop ~0.4 ms (automatic optimization ~0.7 ms), the
default RMSprop step ~1.3-2 ms (five passes over 3 MB plus a fresh 2.4 MB temporary), dropout's
``bernoulli_`` ~0.3 ms. Hence, all with the same mathematics:

* ``FastRMSprop`` is ``torch.optim.RMSprop`` (same update rule, same state_dict layout, so a
  checkpoint restores into either) whose update runs as one ``torch.compile``d kernel over all
  parameters: one read of grad/param/square_avg, one write, no temporaries. Eager fallback: the same
  in-place ops in cache-sized blocks with a reused scratch buffer.
* manual optimization: zero_grad / backward / step as three calls, without the closure machinery;
  a Lightning batch may hold several minibatches (one optimizer step each, see
  ``WindowDataModule(steps_per_batch=...)``), so Lightning's per-batch cost is paid once per chunk.
* the epoch losses are summed in tensors and logged once per epoch (no per-step ``self.log``).
* ``FastDropout``: the same inverted dropout with the mask drawn by ``torch.rand``.
"""

from __future__ import annotations

import logging
import math
import time

import torch
import torch.nn.functional as F
from torch import nn
from lightning.pytorch import LightningModule

from .errors import LibeamsnetError
from .model import LiBeamsNet, ModelConfig
from .patterns import get_pattern

log = logging.getLogger(__name__)

OPTIMIZERS = ("rmsprop", "adam", "adamw", "sgd")
_TINY = 1.1754944e-38  # smallest normal float32
_BLOCK = 1 << 16  # eager fallback: 64 Ki floats per block, so grad/param/square_avg/scratch fit in L2


def _rmsprop_update(params, grads, square_avgs, lr: float, alpha: float, eps: float, weight_decay: float):
    """torch.optim.RMSprop's single-tensor update (momentum 0, not centered), written with foreach
    ops so that the compiled version fuses it into one loop per tensor."""
    if weight_decay != 0:
        grads = torch._foreach_add(grads, params, alpha=weight_decay)
    # Flush-to-zero of the running average, done here instead of by the CPU's FTZ/DAZ flags (those are
    # per thread and miss the OpenMP workers): a weight whose gradient stays 0 (a dead ReLU unit) sees
    # its square_avg decay by alpha per step into the subnormal range (< 1.2e-38) within ~30 epochs,
    # and subnormal arithmetic is ~100x slower on x86 (epochs 2.5x longer). The update of such a
    # weight is g / (sqrt(s) + eps) = 0 either way; once g != 0 again, s < 1.2e-38 next to
    # (1 - alpha) g^2 and eps = 1e-8 changes nothing representable.
    torch._foreach_mul_(square_avgs, [torch.where(s >= _TINY, alpha, 0.0) for s in square_avgs])
    torch._foreach_addcmul_(square_avgs, grads, grads, value=1 - alpha)
    avg = torch._foreach_add(torch._foreach_sqrt(square_avgs), eps)
    torch._foreach_addcdiv_(params, grads, avg, value=-lr)


_compiled_update = None


def _get_compiled_update():
    global _compiled_update
    if _compiled_update is None:
        import torch._inductor.config as inductor_config

        # Trust /proc/cpuinfo for the SIMD level instead of probing it: the probe builds a test
        # library and dlopens it in a fresh Python per ISA, ~1.5 s of every process's start. A
        # wrong guess would fail the compile, and step() then falls back to the eager update.
        if inductor_config.cpp.vec_isa_ok is None:
            inductor_config.cpp.vec_isa_ok = True
        # Default dynamic-shape policy: the first model compiles with static shapes; a process that
        # trains models of other sizes (an Optuna study) recompiles once with symbolic sizes instead
        # of once per size. The hyper-parameters are Python floats, baked in as constants.
        _compiled_update = torch.compile(_rmsprop_update, fullgraph=True)
    return _compiled_update


def _rmsprop_update_blocked(params, grads, square_avgs, lr, alpha, eps, weight_decay, scratch):
    """Eager fallback: the same ops in place, block by block (cache-resident), no temporaries."""
    for p, g, s in zip(params, grads, square_avgs):
        if weight_decay != 0:
            g = g.add(p, alpha=weight_decay)
        s.masked_fill_(s < _TINY, 0.0)  # flush subnormals, as in _rmsprop_update
        if not (p.is_contiguous() and g.is_contiguous() and s.is_contiguous()):
            s.mul_(alpha).addcmul_(g, g, value=1 - alpha)
            p.addcdiv_(g, s.sqrt().add_(eps), value=-lr)
            continue
        if scratch.dtype != s.dtype or scratch.device != s.device:  # e.g. precision 64-true
            scratch = torch.empty(_BLOCK, dtype=s.dtype, device=s.device)
        pf, gf, sf = p.view(-1), g.view(-1), s.view(-1)
        for i in range(0, pf.numel(), _BLOCK):
            pb, gb, sb = pf[i:i + _BLOCK], gf[i:i + _BLOCK], sf[i:i + _BLOCK]
            sb.mul_(alpha).addcmul_(gb, gb, value=1 - alpha)
            t = torch.sqrt(sb, out=scratch[:sb.numel()])
            pb.addcdiv_(gb, t.add_(eps), value=-lr)


class FastRMSprop(torch.optim.RMSprop):
    """``torch.optim.RMSprop(lr, alpha, eps, weight_decay)`` with a fused update step.

    Only the plain variant is supported (momentum=0, centered=False), which is what the paper uses.
    ``compile=False`` (or a compile failure, e.g. no C++ compiler) selects the eager blocked update.
    """

    def __init__(self, params, lr: float = 0.01, alpha: float = 0.99, eps: float = 1e-8,
                 weight_decay: float = 0.0, compile: bool = True):
        super().__init__(params, lr=lr, alpha=alpha, eps=eps, weight_decay=weight_decay, foreach=False)
        self.use_compile = compile
        self._scratch = torch.empty(_BLOCK)

    @torch.no_grad()
    def step(self, closure=None):
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            if group["momentum"] != 0 or group["centered"] or group["maximize"]:
                raise ValueError("FastRMSprop supports momentum=0, centered=False, maximize=False only")
            params, grads, square_avgs, steps = [], [], [], []
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = self.state[p]
                if not state:  # the same state entries as torch.optim.RMSprop
                    state["step"] = torch.tensor(0.0)
                    state["square_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                params.append(p)
                grads.append(p.grad)
                square_avgs.append(state["square_avg"])
                steps.append(state["step"])
            if not params:
                continue
            torch._foreach_add_(steps, 1.0)
            hp = (float(group["lr"]), float(group["alpha"]), float(group["eps"]), float(group["weight_decay"]))
            if self.use_compile:
                try:
                    _get_compiled_update()(params, grads, square_avgs, *hp)
                    continue
                except Exception as e:  # compilation failed: nothing was updated yet
                    log.warning("compiled RMSprop step unavailable (%s: %s); using the eager update",
                                type(e).__name__, str(e).splitlines()[0] if str(e) else "")
                    self.use_compile = False
            _rmsprop_update_blocked(params, grads, square_avgs, *hp, self._scratch)
        return loss


def _fused_supported(cls) -> dict:
    """``fused=True`` where torch has a fused CPU kernel for the optimizer (Adam/AdamW/SGD, 2.4+)."""
    import inspect

    return {"fused": True} if "fused" in inspect.signature(cls).parameters else {}


def build_optimizer(name: str, params, lr: float, weight_decay: float = 0.0, compile: bool = True):
    params = list(params)
    if name == "rmsprop":
        return FastRMSprop(params, lr=lr, weight_decay=weight_decay, compile=compile)
    if name in ("adam", "adamw", "sgd"):
        cls = {"adam": torch.optim.Adam, "adamw": torch.optim.AdamW, "sgd": torch.optim.SGD}[name]
        try:
            return cls(params, lr=lr, weight_decay=weight_decay, **_fused_supported(cls))
        except (RuntimeError, ValueError):  # fused not available for this device/dtype
            return cls(params, lr=lr, weight_decay=weight_decay)
    raise ValueError(f"unknown optimizer {name!r} (known: {list(OPTIMIZERS)})")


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
