"""params.yaml sections ``model`` and ``train`` (torch-free: loading params never imports torch)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..config import require
from ..data.windows import TARGETS

ACTIVATIONS = ("relu", "tanh", "gelu", "elu")
OPTIMIZERS = ("rmsprop", "adam", "adamw", "sgd")
ACCELERATORS = ("auto", "cpu", "gpu", "cuda", "mps", "tpu", "hpu")
PRECISIONS = ("32-true", "64-true", "16-mixed", "bf16-mixed", "16-true", "bf16-true", "32", "64", "16", "bf16")


@dataclass
class TrainConfig:
    epochs: int = 50
    batch_size: int = 32
    lr: float = 0.01
    optimizer: str = "rmsprop"  # rmsprop | adam | adamw | sgd
    weight_decay: float = 0.0
    target: str = "measured"  # missing beams as measured (beams_meas) | "reference" (beams_ref)
    seed: int = 0
    accelerator: str = "cpu"
    devices: int = 1
    strategy: str = "auto"
    precision: str = "32-true"
    num_threads: int = 0  # torch.set_num_threads; 0 = torch's default (one per core)
    resume: bool = False  # continue from out_dir/last.ckpt if present
    progress_bar: bool = True
    val_every: int = 1  # validate (and checkpoint) every n epochs
    # Speed knobs; none changes the mathematics.
    compile_optimizer: bool = True  # RMSprop update as one torch.compile'd kernel (eager fallback)
    steps_per_batch: int = 8  # minibatches (optimizer steps) per Lightning batch; 1 = textbook
    fast_dropout: bool = True  # dropout mask from torch.rand instead of bernoulli_ (same distribution)
    malloc_tuning: bool = True  # glibc: keep freed MB-sized blocks instead of mmap/munmap every step
    val_batch_size: int = 1024  # validation batches (val loss is the exact mean whatever the size)
    progress_refresh: int = 5  # progress bar redraw every n Lightning batches

    def check(self) -> None:
        require(self.epochs >= 1, "epochs", f"must be >= 1, got {self.epochs}")
        require(self.batch_size >= 1, "batch_size", f"must be >= 1, got {self.batch_size}")
        require(math.isfinite(self.lr) and self.lr > 0, "lr", f"must be a positive number, got {self.lr}")
        require(self.optimizer in OPTIMIZERS, "optimizer", f"must be one of {list(OPTIMIZERS)}, got {self.optimizer!r}")
        require(math.isfinite(self.weight_decay) and self.weight_decay >= 0, "weight_decay",
                f"must be >= 0, got {self.weight_decay}")
        require(self.target in TARGETS, "target", f"must be one of {list(TARGETS)}, got {self.target!r}")
        require(self.accelerator in ACCELERATORS, "accelerator",
                f"must be one of {list(ACCELERATORS)}, got {self.accelerator!r}")
        require(self.precision in PRECISIONS, "precision", f"must be one of {list(PRECISIONS)}, got {self.precision!r}")
        require(self.devices >= 1, "devices", f"must be >= 1, got {self.devices}")
        require(self.num_threads >= 0, "num_threads", f"must be >= 0 (0 = torch default), got {self.num_threads}")
        require(self.val_every >= 1, "val_every", f"must be >= 1, got {self.val_every}")
        require(self.steps_per_batch >= 1, "steps_per_batch", f"must be >= 1, got {self.steps_per_batch}")
        require(self.val_batch_size >= 1, "val_batch_size", f"must be >= 1, got {self.val_batch_size}")
        require(self.progress_refresh >= 1, "progress_refresh", f"must be >= 1, got {self.progress_refresh}")





@dataclass
class ModelConfig:
    conv_filters: int = 6
    kernel_size: int = 2
    conv_activation: str = "tanh"
    hidden: list[int] = field(default_factory=lambda: [512, 256, 64])
    activation: str = "relu"
    dropout: float = 0.2
    window: int = 100
    normalize: bool = False  # standardise IMU and beam inputs with training-split statistics

    def check(self) -> None:
        require(self.conv_filters >= 1, "conv_filters", f"must be >= 1, got {self.conv_filters}")
        require(1 <= self.kernel_size <= self.window, "kernel_size", f"must be in 1..window, got {self.kernel_size}")
        require(self.conv_activation in ACTIVATIONS, "conv_activation", f"must be one of {list(ACTIVATIONS)}")
        require(self.activation in ACTIVATIONS, "activation", f"must be one of {list(ACTIVATIONS)}")
        require(len(self.hidden) >= 1 and all(h >= 1 for h in self.hidden), "hidden",
                f"must be a non-empty list of positive widths, got {self.hidden}")
        require(0.0 <= self.dropout < 1.0, "dropout", f"must be in [0, 1), got {self.dropout}")


def load_model_config(path="params.yaml", overrides: list[str] | None = None) -> ModelConfig:
    """The ``model`` section with ``window`` taken from ``window.length`` (the windows the network is
    trained on): params.yaml has no ``model.window`` of its own."""
    import dataclasses

    from ..config import load_section, read_params
    from ..errors import ConfigError

    raw = read_params(path, overrides)
    if "window" in (raw.get("model") or {}):
        raise ConfigError(f"{path} [model]", "window", "is derived from window.length; set window.length instead")
    cfg = dataclasses.replace(load_section("model", path, overrides),
                              window=load_section("window", path, overrides).length)
    try:
        cfg.check()
    except ConfigError as e:
        raise ConfigError(f"{path} [model]", e.field, e.problem) from None
    return cfg
