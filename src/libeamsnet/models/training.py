"""Training one pattern's network: ``train()`` (the configs are in models/config.py).

``train()`` writes to ``out_dir``:
  model.ckpt          best validation loss (Lightning checkpoint; hparams hold pattern + model config)
  last.ckpt           the latest epoch, for ``resume`` after an interrupted run
  train_metrics.json  see ``train()``

torch and Lightning are imported inside the functions, so that reading the config does not import
them (libeamsnet.config loads sections lazily for the same reason).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import asdict
from pathlib import Path

from ..errors import ConfigError
from ..io import write_json
from ..patterns import Pattern, get_pattern
from .checkpoint import atomic_checkpoint_io, read_checkpoint, read_norm
from .config import ModelConfig, TrainConfig

OUTPUTS = ("model.ckpt", "last.ckpt", "train_metrics.json")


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


def _check(cfg, section: str) -> None:
    try:
        cfg.check()
    except ConfigError as e:
        raise ConfigError(f"[{section}]", e.field, e.problem) from None


def _resume_from(out_dir: Path, train_cfg: TrainConfig, pattern: Pattern) -> str | None:
    """last.ckpt to resume from, or None for a fresh run (whose stale outputs are removed first:
    nothing of an earlier run may survive next to the new ones)."""
    last = out_dir / "last.ckpt"
    if train_cfg.resume and last.is_file():
        read_checkpoint(last, pattern.name)
        return str(last)
    for name in OUTPUTS:
        (out_dir / name).unlink(missing_ok=True)
    return None


def _module(pattern: Pattern, model_cfg: ModelConfig, train_cfg: TrainConfig, norm: dict | None):
    from .lit_module import LiBeamsNetModule

    module = LiBeamsNetModule(pattern.name, asdict(model_cfg), optimizer=train_cfg.optimizer, lr=train_cfg.lr,
                              weight_decay=train_cfg.weight_decay, batch_size=train_cfg.batch_size, seed=train_cfg.seed,
                              compile_optimizer=train_cfg.compile_optimizer, fast_dropout=train_cfg.fast_dropout)
    if model_cfg.normalize:
        module.model.set_normalization(norm)
    return module


def _trainer(train_cfg: TrainConfig, out_dir: Path, callbacks, logger):
    import lightning.pytorch as pl
    from lightning.pytorch.callbacks import ModelCheckpoint, TQDMProgressBar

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
        return pl.Trainer(
            max_epochs=train_cfg.epochs, accelerator=train_cfg.accelerator, devices=train_cfg.devices,
            strategy=train_cfg.strategy, precision=train_cfg.precision, logger=logger, callbacks=cbs,
            enable_progress_bar=train_cfg.progress_bar, enable_model_summary=False, num_sanity_val_steps=0,
            check_val_every_n_epoch=train_cfg.val_every, default_root_dir=out_dir,
            plugins=[atomic_checkpoint_io()],
        )
    except Exception as e:  # Lightning's MisconfigurationException/ValueError: a bad accelerator/strategy/precision
        raise ConfigError("[train]", "accelerator/devices/strategy/precision", str(e).splitlines()[0]) from e


def _fit(trainer, module, dm, ckpt_path: str | None) -> None:
    with warnings.catch_warnings():
        # In-memory tensors: worker processes would only add IPC; an existing out_dir is expected on resume.
        warnings.filterwarnings("ignore", message=".*does not have many workers.*")
        warnings.filterwarnings("ignore", message=".*Checkpoint directory .* exists and is not empty.*")
        warnings.filterwarnings("ignore", message=".*treespec, LeafSpec.*")  # Lightning vs. torch 2.13
        trainer.fit(module, datamodule=dm, ckpt_path=ckpt_path)


def summarize_history(pattern: str, hist: list[dict], start: int, resumed: bool) -> dict:
    """train_metrics.json's numbers from the per-epoch history (``start``: first epoch of this run)."""
    new = hist[start:]
    with_val = [h for h in hist if h.get("val_loss") is not None]
    best = min(with_val, key=lambda h: h["val_loss"]) if with_val else None
    return {
        "pattern": pattern,
        "best_val_loss": best["val_loss"] if best else None,
        "best_epoch": best["epoch"] if best else None,
        "epochs_run": len(hist),
        "epochs_this_run": len(new),
        "resumed_from_epoch": start if resumed else None,
        "train_loss": hist[-1]["train_loss"] if hist else None,
        "val_loss": with_val[-1]["val_loss"] if with_val else None,
    }


def train(pattern: Pattern | str, model_cfg: ModelConfig, train_cfg: TrainConfig, windows_dir: str | Path,
          out_dir: str | Path, *, callbacks=(), logger=False, norm: dict | None = None) -> dict:
    """Train one pattern's network; returns (and writes to out_dir/train_metrics.json):
    pattern, best_val_loss, best_epoch (1-based; the weights in model.ckpt), epochs_run (total, incl.
    before a resume), epochs_this_run, resumed_from_epoch, train_loss / val_loss (last epoch),
    samples_per_s (training steps only, this run), wall_time_s (this call), n_train, n_val.
    """
    import lightning.pytorch as pl
    import torch

    from ..data.datamodule import WindowDataModule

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
    ckpt_path = _resume_from(out_dir, train_cfg, pattern)

    if train_cfg.num_threads > 0:
        torch.set_num_threads(train_cfg.num_threads)
    if train_cfg.malloc_tuning:
        tune_malloc()
    pl.seed_everything(train_cfg.seed, workers=True, verbose=False)
    module = _module(pattern, model_cfg, train_cfg, norm)
    _fit(_trainer(train_cfg, out_dir, callbacks, logger), module, dm, ckpt_path)

    hist = module.history
    start = len(hist) if module.history_start is None else module.history_start  # None: nothing left to run
    metrics = summarize_history(pattern.name, hist, start, ckpt_path is not None)
    train_time = sum(h["train_time_s"] for h in hist[start:])
    metrics.update(samples_per_s=round(dm.n_train * (len(hist) - start) / train_time, 1) if train_time > 0 else None,
                   wall_time_s=round(time.perf_counter() - t_start, 3), n_train=dm.n_train, n_val=dm.n_val)
    write_json(out_dir / "train_metrics.json", metrics)
    return metrics
