"""Training: params.yaml section ``train`` (TrainConfig), ``train()`` and ``load_model()``.

``train()`` writes to ``out_dir``:
  model.ckpt          best validation loss (Lightning checkpoint; hparams hold pattern + model config)
  last.ckpt           the latest epoch, for ``resume`` after an interrupted run
  train_metrics.json  see ``train()``

torch and Lightning are imported inside the functions, so that reading the config does not import
them (libeamsnet.config loads sections lazily for the same reason).
"""

from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

from .config import require
from .errors import ConfigError, DataError
from .patterns import PATTERN_NAMES, Pattern, get_pattern

OPTIMIZERS = ("rmsprop", "adam", "adamw", "sgd")
ACCELERATORS = ("auto", "cpu", "gpu", "cuda", "mps", "tpu", "hpu")
PRECISIONS = ("32-true", "64-true", "16-mixed", "bf16-mixed", "16-true", "bf16-true", "32", "64", "16", "bf16")
TARGETS = {"measured": "beams_meas", "reference": "beams_ref"}  # target name -> window array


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


def tune_malloc() -> bool:
    """glibc only: stop returning multi-MB blocks to the OS after every free.

    With the default dynamic thresholds, the 2.4 MB gradient and optimizer temporaries of the first
    layer are mmap'ed and unmapped every step, i.e. ~1000 page faults per step (10-20 % of a step on
    a VM). Process-wide and harmless for a training process (it keeps up to 512 MB cached).
    """
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3
        return bool(libc.mallopt(m_mmap_threshold, 32 << 20)) and bool(libc.mallopt(m_trim_threshold, 512 << 20))
    except (OSError, AttributeError):  # not glibc (macOS, musl, Windows): nothing to tune
        return False


def read_checkpoint(path: str | Path, expected_pattern: str | None = None) -> dict:
    """A checkpoint written by ``train()`` as a dict (CPU tensors); DataError if missing, unreadable,
    not ours, or of another pattern than ``expected_pattern``."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise DataError(path, "file", "does not exist (train the model first: python pipelines/train.py)")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated zip, pickle error, not a torch file ...
        raise DataError(path, "file", f"cannot be read as a checkpoint ({type(e).__name__}: {e})") from e
    hp = ckpt.get("hyper_parameters") if isinstance(ckpt, dict) else None
    if not isinstance(hp, dict) or "pattern" not in hp or "model" not in hp or "state_dict" not in ckpt:
        raise DataError(path, "hyper_parameters", "not a LiBeamsNet checkpoint (no pattern/model config/state_dict)")
    if expected_pattern is not None and hp["pattern"] != expected_pattern:
        raise DataError(path, "pattern", f"checkpoint is for pattern {hp['pattern']}, expected {expected_pattern}")
    return ckpt


def load_model(ckpt_path: str | Path, expected_pattern: str | None = None):
    """The trained ``LiBeamsNet`` of a checkpoint, in eval mode on the CPU."""
    from .model import LiBeamsNet, ModelConfig

    ckpt = read_checkpoint(ckpt_path, expected_pattern)
    hp = ckpt["hyper_parameters"]
    if hp["pattern"] not in PATTERN_NAMES:
        raise DataError(ckpt_path, "pattern", f"unknown pattern {hp['pattern']!r}")
    model = LiBeamsNet(ModelConfig(**hp["model"]), get_pattern(hp["pattern"]))
    state = {k.removeprefix("model."): v for k, v in ckpt["state_dict"].items() if k.startswith("model.")}
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        raise DataError(ckpt_path, "state_dict", f"does not match the model config: {e}") from e
    return model.eval()


def read_norm(windows_dir: str | Path) -> dict:
    path = Path(windows_dir) / "norm.json"
    if not path.is_file():
        raise DataError(path, "file", "does not exist (needed because model.normalize is true)")
    try:
        norm = json.loads(path.read_text())
    except ValueError as e:
        raise DataError(path, "file", f"is not valid JSON: {e}") from e
    for key, n in (("acc_mean", 3), ("acc_std", 3), ("gyro_mean", 3), ("gyro_std", 3),
                   ("beams_mean", 4), ("beams_std", 4)):
        v = norm.get(key)
        if not (isinstance(v, list) and len(v) == n and all(isinstance(x, (int, float)) and math.isfinite(x) for x in v)):
            raise DataError(path, key, f"expected a list of {n} finite numbers, got {v!r}")
        if key.endswith("_std") and min(v) <= 0:
            raise DataError(path, key, f"standard deviations must be > 0, got {v}")
    return norm


def _atomic_checkpoint_io():
    """Lightning CheckpointIO that writes to a temp file and renames: a run killed while saving
    keeps the previous last.ckpt intact instead of leaving a truncated one to resume from."""
    import torch
    from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO

    from .io import atomic_path

    class AtomicCheckpointIO(TorchCheckpointIO):
        def save_checkpoint(self, checkpoint, path, storage_options=None):
            with atomic_path(path, suffix=".ckpt") as tmp:
                torch.save(checkpoint, tmp)

    return AtomicCheckpointIO()


def _check(cfg, section: str) -> None:
    try:
        cfg.check()
    except ConfigError as e:
        raise ConfigError(f"[{section}]", e.field, e.problem) from None


def train(pattern: Pattern | str, model_cfg, train_cfg: TrainConfig, windows_dir: str | Path,
          out_dir: str | Path, *, callbacks=(), logger=False, norm: dict | None = None) -> dict:
    """Train one pattern's network; returns (and writes to out_dir/train_metrics.json):
    pattern, best_val_loss, best_epoch (1-based; the weights in model.ckpt), epochs_run (total, incl.
    before a resume), epochs_this_run, resumed_from_epoch, train_loss / val_loss (last epoch),
    samples_per_s (training steps only, this run), wall_time_s (this call), n_train, n_val.
    """
    import lightning.pytorch as pl
    import torch
    from lightning.pytorch.callbacks import ModelCheckpoint, TQDMProgressBar

    from .datamodule import WindowDataModule
    from .io import write_json
    from .lit_module import LiBeamsNetModule

    t_start = time.perf_counter()
    pattern = get_pattern(pattern) if isinstance(pattern, str) else pattern
    _check(model_cfg, "model")  # dataclasses built in code never went through the loader's check
    _check(train_cfg, "train")
    windows_dir, out_dir = Path(windows_dir), Path(out_dir)

    # Everything that can be wrong with the inputs fails here, before the Trainer exists.
    dm = WindowDataModule(windows_dir, pattern, train_cfg.batch_size, train_cfg.target, train_cfg.seed,
                          window=model_cfg.window, val_batch_size=train_cfg.val_batch_size,
                          steps_per_batch=train_cfg.steps_per_batch)
    dm.setup("fit")
    if model_cfg.normalize and norm is None:
        norm = read_norm(windows_dir)
    last = out_dir / "last.ckpt"
    ckpt_path = None
    if train_cfg.resume and last.is_file():
        read_checkpoint(last, pattern.name)
        ckpt_path = str(last)
    else:  # a fresh run: no outputs of an earlier run may survive next to the new ones
        for name in ("model.ckpt", "last.ckpt", "train_metrics.json"):
            (out_dir / name).unlink(missing_ok=True)

    if train_cfg.num_threads > 0:
        torch.set_num_threads(train_cfg.num_threads)
    if train_cfg.malloc_tuning:
        tune_malloc()
    pl.seed_everything(train_cfg.seed, workers=True, verbose=False)
    module = LiBeamsNetModule(pattern.name, asdict(model_cfg), optimizer=train_cfg.optimizer, lr=train_cfg.lr,
                              weight_decay=train_cfg.weight_decay, batch_size=train_cfg.batch_size, seed=train_cfg.seed,
                              compile_optimizer=train_cfg.compile_optimizer, fast_dropout=train_cfg.fast_dropout)
    if model_cfg.normalize:
        module.model.set_normalization(norm)

    # model.ckpt: best val_loss (saved when validation improves); last.ckpt: every epoch's end, after
    # validation, so that resume never repeats a finished epoch (also with val_every > 1).
    best_ckpt = ModelCheckpoint(dirpath=out_dir, filename="model", monitor="val_loss", mode="min", save_top_k=1,
                                enable_version_counter=False, auto_insert_metric_name=False)
    last_ckpt = ModelCheckpoint(dirpath=out_dir, filename="last", monitor=None, save_top_k=1,
                                save_on_train_epoch_end=True, enable_version_counter=False)
    cbs = [best_ckpt, last_ckpt, *callbacks]
    if train_cfg.progress_bar:
        cbs.append(TQDMProgressBar(refresh_rate=train_cfg.progress_refresh))
    try:
        trainer = pl.Trainer(
            max_epochs=train_cfg.epochs, accelerator=train_cfg.accelerator, devices=train_cfg.devices,
            strategy=train_cfg.strategy, precision=train_cfg.precision, logger=logger, callbacks=cbs,
            enable_progress_bar=train_cfg.progress_bar, enable_model_summary=False, num_sanity_val_steps=0,
            check_val_every_n_epoch=train_cfg.val_every, default_root_dir=out_dir,
            plugins=[_atomic_checkpoint_io()],
        )
    except Exception as e:  # Lightning's MisconfigurationException/ValueError: a bad accelerator/strategy/precision
        raise ConfigError("[train]", "accelerator/devices/strategy/precision", str(e).splitlines()[0]) from e
    with warnings.catch_warnings():
        # In-memory tensors: worker processes would only add IPC; an existing out_dir is expected on resume.
        warnings.filterwarnings("ignore", message=".*does not have many workers.*")
        warnings.filterwarnings("ignore", message=".*Checkpoint directory .* exists and is not empty.*")
        warnings.filterwarnings("ignore", message=".*treespec, LeafSpec.*")  # Lightning vs. torch 2.13
        trainer.fit(module, datamodule=dm, ckpt_path=ckpt_path)

    hist = module.history
    start = len(hist) if module.history_start is None else module.history_start  # None: nothing left to run
    new = hist[start:]
    with_val = [h for h in hist if h.get("val_loss") is not None]
    best = min(with_val, key=lambda h: h["val_loss"]) if with_val else None
    train_time = sum(h["train_time_s"] for h in new)
    metrics = {
        "pattern": pattern.name,
        "best_val_loss": best["val_loss"] if best else None,
        "best_epoch": best["epoch"] if best else None,
        "epochs_run": len(hist),
        "epochs_this_run": len(new),
        "resumed_from_epoch": start if ckpt_path else None,
        "train_loss": hist[-1]["train_loss"] if hist else None,
        "val_loss": with_val[-1]["val_loss"] if with_val else None,
        "samples_per_s": round(dm.n_train * len(new) / train_time, 1) if train_time > 0 else None,
        "wall_time_s": round(time.perf_counter() - t_start, 3),
        "n_train": dm.n_train,
        "n_val": dm.n_val,
    }
    write_json(out_dir / "train_metrics.json", metrics)
    return metrics
