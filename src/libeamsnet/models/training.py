"""Training any set of patterns' networks in one run: ``train_patterns()``; one pattern: ``train()``.

Both train with ``lit_stack.StackModule`` (one shared minibatch stream, per-network losses, optimizer
states, early stopping and best weights). They write, per pattern, into its folder:

  model.ckpt          the best-validation weights, a checkpoint ``checkpoint.load_model`` reads
                      (hparams: pattern, model config; the per-epoch history; with ``train.refit_skip``
                      also the skip path as it was before the refit: ``load_model(held_out=True)``)
  train_metrics.json  ``train()`` only; ``train_patterns`` returns the same numbers per pattern

and into ``state_dir``: ``last.ckpt``, the whole stack after the latest epoch (optimizer state
included), for ``train.resume`` after an interrupted run. A resume whose training-relevant settings
differ from the checkpoint's is refused (``check_resume``).

torch and Lightning are imported inside the functions, so that reading the config does not import
them (libeamsnet.config loads sections lazily for the same reason).
"""

from __future__ import annotations

import logging
import sys
import time
import warnings
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from ..errors import ConfigError
from ..io import sha256_file, torch_save, write_json
from ..patterns import Pattern, get_pattern
from .checkpoint import HELD_OUT_KEY, atomic_checkpoint_io, read_norm, windows_gravity
from .components.numerics import flush_to_zero
from .config import ModelConfig, TrainConfig

# TrainConfig fields that do not change what is computed: a resume may change them
NOT_TRAINING_RELEVANT = ("epochs", "resume", "accelerator", "devices", "strategy", "num_threads", "progress_bar",
                         "compile_optimizer", "malloc_tuning", "flush_denormal", "val_batch_size", "progress_refresh", "steps_per_batch", "restack",
                         "refit_skip")  # refit_skip acts after fit, on the best weights (never stored refitted in last.ckpt)


SKIP_KEYS = ("skip.weight", "skip.bias")  # what train.refit_skip changes


@dataclass
class TrainOutputs:
    """Where a run writes: one folder per pattern, and the folder of the stack's last.ckpt."""

    model_dirs: dict[str, Path]
    state_dir: Path

    @classmethod
    def in_root(cls, root: str | Path, patterns: list[str]) -> "TrainOutputs":
        root = Path(root)
        return cls({p: root / p for p in patterns}, root / "stack")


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


def relevant(train: dict) -> dict:
    """The settings a resume must keep: all but NOT_TRAINING_RELEVANT, and ``epochs`` too under a learning
    rate schedule (its length is the run's: a longer run would jump back up the cosine)."""
    free = NOT_TRAINING_RELEVANT if train.get("scheduler", "none") == "none" else \
        tuple(k for k in NOT_TRAINING_RELEVANT if k != "epochs")
    return {k: v for k, v in train.items() if k not in free}


def data_fingerprint(windows_dir: Path) -> dict[str, str]:
    """sha256 of the window files a run trains and validates on (norm.json too, when there)."""
    names = [n for n in ("train.npz", "val.npz", "norm.json") if (Path(windows_dir) / n).is_file()]
    return {n: sha256_file(Path(windows_dir) / n) for n in names}


def check_resume(last: Path, patterns: list[str], model: dict, train: dict, data: dict | None = None) -> None:
    """A resume continues the run that wrote ``last`` only if it trains the same patterns with the same
    model and the same training settings (epochs - without a schedule - and the speed knobs may change)
    on the same window files (``data``: data_fingerprint)."""
    import torch

    from ..errors import DataError

    try:
        ckpt = torch.load(last, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - truncated, not a checkpoint ...
        raise DataError(last, "file", f"cannot be read as a checkpoint ({type(e).__name__}: {e})") from e
    hp = ckpt.get("hyper_parameters", {})
    was_data = (ckpt.get("libeamsnet_stack") or {}).get("data")
    if data is not None and was_data != data:
        what = "records no window fingerprint (an older version)" if not was_data else \
            f"was trained on other windows ({', '.join(k for k in data if was_data.get(k) != data[k]) or 'other files'} differ)"
        raise ConfigError(f"{last} (train.resume)", "data", f"the checkpoint {what}: resuming would continue "
                          "another run on these data. Start afresh with --set train.resume=false (or delete the checkpoint)")
    # keys a checkpoint of an older version lacks take their defaults (new options default to off)
    was = {"patterns": hp.get("patterns"), "model": {**asdict(ModelConfig()), **(hp.get("model") or {})},
           "train": relevant({**asdict(TrainConfig()), **(hp.get("train") or {})})}
    now = {"patterns": list(patterns), "model": model, "train": relevant(train)}
    diff = [f"{sec}.{k}: {was[sec].get(k)!r} in the checkpoint, {now[sec].get(k)!r} now"
            for sec in ("model", "train") for k in sorted(set(was[sec] or {}) | set(now[sec]))
            if (was[sec] or {}).get(k) != now[sec].get(k)]
    if was["patterns"] != now["patterns"]:
        diff.insert(0, f"patterns: {was['patterns']} in the checkpoint, {now['patterns']} now")
    if diff:
        raise ConfigError(f"{last} (train.resume)", "settings", "the checkpoint was trained with other settings, "
                          f"so resuming would not train what you asked for: {'; '.join(diff[:6])}. "
                          "Start afresh with --set train.resume=false (or delete the checkpoint)")


def _resume_from(out: TrainOutputs, patterns: list[str], module_hp: dict, train_cfg: TrainConfig,
                 data: dict | None = None) -> str | None:
    """last.ckpt to resume from, or None for a fresh run (whose stale outputs are removed first:
    nothing of an earlier run may survive next to the new ones)."""
    last = out.state_dir / "last.ckpt"
    if train_cfg.resume and last.is_file():
        check_resume(last, patterns, module_hp["model"], module_hp["train"], data)
        return str(last)
    last.unlink(missing_ok=True)
    for d in out.model_dirs.values():
        for name in ("model.ckpt", "train_metrics.json", "last.ckpt"):
            (d / name).unlink(missing_ok=True)
    return None


def epoch_lines():
    """One line per epoch (mean losses over the networks, how many have stopped early, seconds)."""
    import lightning.pytorch as pl

    class _EpochLines(pl.Callback):
        def on_train_epoch_end(self, trainer, module):
            recs = [h[-1] for h in module.history.values() if h]
            if not recs:
                return
            recs = [r for r in recs if r["epoch"] == max(r["epoch"] for r in recs)]  # the networks still training
            mean = lambda k: sum(r[k] for r in recs if r.get(k) is not None) / max(1, sum(r.get(k) is not None for r in recs))
            print(f"epoch {recs[0]['epoch']}/{trainer.max_epochs}: train_loss {mean('train_loss'):.5f}, "
                  f"val_loss {mean('val_loss'):.5f} (mean of {len(recs)}), {len(module.stopped)} stopped early, "
                  f"{recs[0]['train_time_s']:.1f} s of steps", flush=True)

    return _EpochLines()


def _trainer(train_cfg: TrainConfig, state_dir: Path, callbacks, logger):
    import lightning.pytorch as pl
    from lightning.pytorch.callbacks import ModelCheckpoint, TQDMProgressBar

    # last.ckpt at every epoch's end, after validation, so that resume never repeats a finished epoch
    last_ckpt = ModelCheckpoint(dirpath=state_dir, filename="last", monitor=None, save_top_k=1,
                                save_on_train_epoch_end=True, enable_version_counter=False)
    cbs = [last_ckpt, *callbacks]
    # A bar on a terminal; in a log (CI, `dvc repro > log`) its redraws would bury everything else there,
    # so a log gets one line per epoch instead.
    bar = train_cfg.progress_bar and sys.stderr.isatty()
    if train_cfg.progress_bar:  # progress_bar: false (Optuna trials, tests): neither
        cbs.append(TQDMProgressBar(refresh_rate=train_cfg.progress_refresh) if bar else epoch_lines())
    # Lightning's start-up notes (GPU/TPU availability, tips for other products) say nothing about this run.
    # They go to lightning_utilities' shared `rank_zero.log`, renamed by whichever of lightning.pytorch or
    # pytorch_lightning (imported by some MLflow/Optuna code) was imported last: quieten that logger itself.
    from lightning_utilities.core import rank_zero as _rank_zero

    for log in (_rank_zero.log, logging.getLogger("lightning.pytorch.utilities.rank_zero")):
        log.setLevel(logging.WARNING)
    try:
        return pl.Trainer(
            max_epochs=train_cfg.epochs, accelerator=train_cfg.accelerator, devices=train_cfg.devices,
            strategy=train_cfg.strategy, precision=train_cfg.precision, logger=logger, callbacks=cbs,
            enable_progress_bar=bar, enable_model_summary=False, num_sanity_val_steps=0,
            check_val_every_n_epoch=train_cfg.val_every, default_root_dir=state_dir, log_every_n_steps=1,
            plugins=[atomic_checkpoint_io()],
        )
    except Exception as e:  # Lightning's MisconfigurationException/ValueError: a bad accelerator/strategy/precision
        raise ConfigError("[train]", "accelerator/devices/strategy/precision", str(e).splitlines()[0]) from e


def _fit(trainer, module, dm, ckpt_path: str | None, flush_denormal: bool = False) -> None:
    # flush_to_zero: subnormal optimizer moments of dead units (components/numerics.py)
    with flush_to_zero(flush_denormal), warnings.catch_warnings():
        # In-memory tensors: worker processes would only add IPC; an existing out_dir is expected on resume.
        warnings.filterwarnings("ignore", message=".*does not have many workers.*")
        warnings.filterwarnings("ignore", message=".*Checkpoint directory .* exists and is not empty.*")
        warnings.filterwarnings("ignore", message=".*treespec, LeafSpec.*")  # Lightning vs. torch 2.13
        trainer.fit(module, datamodule=dm, ckpt_path=ckpt_path)


def summarize_history(pattern: str, hist: list[dict], start: int, resumed: bool, stopped: int | None = None) -> dict:
    """The train metrics of one pattern from its per-epoch history (``start``: first epoch of this run).
    With early stopping the run of this network ended at ``stopped`` (its later epochs do not count)."""
    if stopped is not None:
        hist = [h for h in hist if h["epoch"] <= stopped]
    new = hist[start:]
    with_val = [h for h in hist if h.get("val_loss") is not None]
    best = min(with_val, key=lambda h: h["val_loss"]) if with_val else None
    last_dead = next((h["dead_fraction"] for h in reversed(hist) if h.get("dead_fraction")), [])
    return {
        "best_val_loss": best["val_loss"] if best else None,
        "best_epoch": best["epoch"] if best else None,
        "epochs_run": len(hist),
        "epochs_this_run": len(new),
        "resumed_from_epoch": start if resumed else None,
        "early_stopped": stopped is not None,
        "train_loss": hist[-1]["train_loss"] if hist else None,
        "val_loss": with_val[-1]["val_loss"] if with_val else None,
        "dead_fraction_last_layer": last_dead[-1] if last_dead else None,
    }


def save_model_checkpoint(path: Path, key: str, module, state: dict, held_out: dict | None = None) -> None:
    """One network's weights (``key``: its pattern, or its member key) as a checkpoint
    ``checkpoint.read_checkpoint`` / ``load_model`` reads, with its own learning rate and weight decay;
    ``held_out``: the weights that differ when fitted without the validation split (train.refit_skip)."""
    lr, wd = module.member_hp[key]
    hp = {"pattern": module.pattern_of[key].name, "model": dict(module.hparams["model"]),
          "train": {**dict(module.hparams["train"]), "lr": lr, "weight_decay": wd}}
    ckpt = {"hyper_parameters": hp, "state_dict": {f"model.{k}": v for k, v in state.items()},
            "libeamsnet_history": list(module.history[key])}
    if held_out:
        ckpt[HELD_OUT_KEY] = {f"model.{k}": v for k, v in held_out.items()}
    torch_save(ckpt, path)


def _fit_stats_scaling(module, dm) -> None:
    """model.stats_clip / stats_log: every network's statistics scaling from the training windows
    (net.set_stats_scaling)."""
    acc, gyro = dm.split("train").tensors[:2]
    for p in module.keys:
        net = module.net(p)
        net.set_stats_scaling(acc, gyro)
        i, k = module.slot(p)
        module.stacks[i].load_state_of(k, net.state_dict())


def _ridge_start(module, dm, model_cfg: ModelConfig) -> None:
    """Every network starts as the ridge fit of its skip path (models/ridge_init.py)."""
    from .ridge_init import ridge_init

    if not model_cfg.skip:
        raise ConfigError("[train]", "skip_init", "ridge needs model.skip: true (the path it initialises)")
    nets = {p: module.net(p) for p in module.keys}
    module.ridge_alpha = ridge_init(nets, dm)
    for p, net in nets.items():
        i, k = module.slot(p)
        module.stacks[i].load_state_of(k, net.state_dict())


def _epoch_zero(module, dm) -> None:
    """The starting weights compete for the best epoch (as epoch 0): with a ridge start the network
    can never end worse on the validation split than the linear fit it started from."""
    import torch

    acc, gyro, beams4, target4 = dm.split("val").tensors
    with torch.no_grad():
        for p in module.keys:
            pat = module.pattern_of[p]
            net = module.net(p)
            pred = torch.cat([net(acc[j:j + 4096], gyro[j:j + 4096], beams4[j:j + 4096][:, pat.available_idx])
                              for j in range(0, len(acc), 4096)])
            val = float((pred - target4[:, pat.missing_idx]).double().square().mean())
            module.best[p] = {"epoch": 0, "val_loss": val, "state": module.state(p)}


def _refit_skip(module, dm) -> None:
    """train.refit_skip: each network's best weights with the skip path refitted on train + val
    (ridge_init.refit_skip, at its ridge start's strength)."""
    import torch

    from .ridge_init import columns, refit_skip

    both = [torch.cat([a, b]) for a, b in zip(dm.split("train").tensors, dm.split("val").tensors)]
    for p in module.keys:
        if p not in module.ridge_alpha:
            raise ConfigError("[train]", "refit_skip", f"{p}: no ridge strength in the checkpoint (needs a run "
                              "with skip_init: ridge from its start)")
        best = module.best[p]
        net = module.net(p)
        net.load_state_dict(best["state"])
        held_out = {k: best["state"][k].detach().clone() for k in SKIP_KEYS}  # fitted without val
        refit_skip(net, columns(both, net.pattern), module.ridge_alpha[p])
        module.best[p] = {**best, "state": {k: v.detach().clone() for k, v in net.state_dict().items()},
                          "held_out": held_out}


def _write_models(module, out: TrainOutputs) -> None:
    for p, d in out.model_dirs.items():
        best = module.best.get(p) or {}
        save_model_checkpoint(d / "model.ckpt", p, module, best.get("state") or module.state(p), best.get("held_out"))


def with_windows_gravity(cfg: ModelConfig, windows_dir: str | Path) -> ModelConfig:
    """``cfg`` with input_gravity = the g its windows had removed (norm.json, window.gravity); a different
    nonzero value set by hand is refused. Callers that log the config (MLflow) apply it first."""
    g = windows_gravity(windows_dir)
    if cfg.input_gravity not in (0.0, g):
        raise ConfigError("params", "model.input_gravity", f"is {cfg.input_gravity}, but the windows in {windows_dir} "
                          f"remove {g} m/s^2 (window.gravity); leave it unset: training takes it from the windows")
    return replace(cfg, input_gravity=g)


def train_patterns(patterns: list[Pattern | str], model_cfg: ModelConfig, train_cfg: TrainConfig,
                   windows_dir: str | Path, out: TrainOutputs, *, callbacks=(), logger=False,
                   members: list[dict] | None = None) -> dict[str, dict]:
    """Train the networks of ``patterns`` in one stack (see the module docstring); ``members``: instead,
    several networks keyed by name, each {"key", "pattern", "lr", "weight_decay"} (batched Optuna trials;
    ``out`` keyed by those names). -> {pattern or key: metrics}:
    best_val_loss, best_epoch (1-based; the weights in model.ckpt), epochs_run, epochs_this_run,
    resumed_from_epoch, early_stopped, train_loss / val_loss (last epoch), dead_fraction_last_layer,
    samples_per_s (training samples per second, per network, this run), wall_time_s, n_train, n_val."""
    import lightning.pytorch as pl
    import torch

    from ..data.datamodule import WindowDataModule
    from .lit_stack import StackModule

    t_start = time.perf_counter()
    names = [get_pattern(p).name if isinstance(p, str) else p.name for p in patterns]
    if members is not None:
        patterns, names = sorted({m["pattern"] for m in members}), [m["key"] for m in members]
    _check(model_cfg, "model")  # dataclasses built in code never went through the loader's check
    _check(train_cfg, "train")
    windows_dir = Path(windows_dir)
    # the networks record what their windows' accelerometer is (predict removes the same gravity)
    model_cfg = with_windows_gravity(model_cfg, windows_dir)
    # Everything that can be wrong with the inputs fails here, before the Trainer exists.
    dm = WindowDataModule(windows_dir, None, train_cfg.batch_size, train_cfg.target, train_cfg.seed,
                          window=model_cfg.window, val_batch_size=train_cfg.val_batch_size,
                          steps_per_batch=train_cfg.steps_per_batch)
    dm.setup("fit")
    norm = read_norm(windows_dir) if model_cfg.normalize else None
    hp = {"patterns": names if members is None else patterns, "model": asdict(model_cfg), "train": asdict(train_cfg),
          "norm": norm, "members": members}
    fingerprint = data_fingerprint(windows_dir)
    ckpt_path = _resume_from(out, names, hp, train_cfg, fingerprint)
    if train_cfg.num_threads > 0:
        torch.set_num_threads(train_cfg.num_threads)
    if train_cfg.malloc_tuning:
        tune_malloc()
    pl.seed_everything(train_cfg.seed, workers=True, verbose=False)
    module = StackModule(**hp)
    module.data_fingerprint = fingerprint
    if model_cfg.scales_stats() and ckpt_path is None:
        _fit_stats_scaling(module, dm)
    if train_cfg.skip_init == "ridge" and ckpt_path is None:
        _ridge_start(module, dm, model_cfg)
        _epoch_zero(module, dm)
    _fit(_trainer(train_cfg, out.state_dir, callbacks, logger), module, dm, ckpt_path, train_cfg.flush_denormal)
    if train_cfg.refit_skip:
        _refit_skip(module, dm)
    _write_models(module, out)
    first = max(module.history.values(), key=len)  # the network that trained longest (restack: the others left)
    start = len(first) if module.history_start is None else module.history_start  # None: nothing left to run
    train_time = sum(h["train_time_s"] for h in first[start:])
    speed = round(dm.n_train * (len(first) - start) / train_time, 1) if train_time > 0 else None
    wall = round(time.perf_counter() - t_start, 3)
    out = {}
    for p in names:
        m = summarize_history(p, module.history[p], start, ckpt_path is not None, module.stopped.get(p))
        if p in module.best:  # the epoch of model.ckpt's weights (0: the ridge start; refit_skip: refitted after)
            m.update(best_val_loss=module.best[p]["val_loss"], best_epoch=module.best[p]["epoch"])
        if p in module.ridge_alpha:  # the ridge start's strength (relative to the number of samples)
            m["ridge_alpha"] = module.ridge_alpha[p]
        if train_cfg.refit_skip:  # model.ckpt's skip path is fitted on train + val (the train-only one kept beside it)
            m["refit_skip"] = 1
        out[p] = {"pattern": module.pattern_of[p].name, **m, "samples_per_s": speed, "wall_time_s": wall,
                  "n_train": dm.n_train, "n_val": dm.n_val}
        if p in module.diverged:  # members only: the others went on
            out[p]["diverged_epoch"] = module.diverged[p]
    return out


def train(pattern: Pattern | str, model_cfg: ModelConfig, train_cfg: TrainConfig, windows_dir: str | Path,
          out_dir: str | Path, *, callbacks=(), logger=False) -> dict:
    """Train one pattern's network into ``out_dir`` (model.ckpt, last.ckpt, train_metrics.json); returns
    the metrics of ``train_patterns``."""
    name = get_pattern(pattern).name if isinstance(pattern, str) else pattern.name
    out_dir = Path(out_dir)
    metrics = train_patterns([name], model_cfg, train_cfg, windows_dir, TrainOutputs({name: out_dir}, out_dir),
                             callbacks=callbacks, logger=logger)[name]
    write_json(out_dir / "train_metrics.json", metrics)
    return metrics

