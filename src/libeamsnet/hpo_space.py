"""Optuna studies, part 1: params.yaml section ``optuna`` (``OptunaConfig``), the search space, how a
trial's sample becomes model/train configs, and the best-parameters file.

No torch / Optuna / Lightning at import time (the config loader imports section classes lazily so that
reading one section stays cheap); the study machinery is in ``libeamsnet.hpo``.

The search space names params.yaml keys (``train.lr``, ``model.hidden``, ...). A trial's sample is
therefore also the set of ``-S key=value`` overrides that reproduce it through the normal pipeline,
and the best-parameters file (``optuna/best-<pattern>.yaml``) is a flat mapping of those dotted keys.
"""

from __future__ import annotations

import dataclasses
import math
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from . import config
from .config import require
from .errors import ConfigError, DataError
from .patterns import PATTERN_NAMES

SECTION = "optuna"
# Until libeamsnet.config.SECTIONS lists the section itself, importing this module registers it, so
# that params.yaml may hold an ``optuna:`` section and ``--set optuna.<key>=...`` works (idempotent).
config.SECTIONS.setdefault(SECTION, "libeamsnet.hpo_space:OptunaConfig")

OBJECTIVES = {"val_vaf": "maximize", "val_rmse": "minimize"}  # validation speed VAF [%] / RMSE [m/s]
PRUNERS = ("median", "hyperband", "none")
TUNED_OPTIMIZERS = ("rmsprop", "adam", "adamw", "sgd")  # == training.OPTIMIZERS (checked in a test)


@dataclass
class FloatRange:
    """A float searched in [low, high]; ``log``: sampled uniformly in log space (low must be > 0)."""

    low: float = math.nan  # NaN: not given (an error)
    high: float = math.nan
    log: bool = False

    def check(self) -> None:
        require(not (math.isnan(self.low) or math.isnan(self.high)), "low/high",
                "both are required, e.g. {low: 0.0001, high: 0.01, log: true}")
        require(math.isfinite(self.low) and math.isfinite(self.high), "low/high",
                f"must be finite numbers, got [{self.low}, {self.high}]")
        require(self.low <= self.high, "low/high", f"empty range: low {self.low} > high {self.high}")
        require(not self.log or self.low > 0, "low", f"must be > 0 for a log-scale range, got {self.low}")


@dataclass
class SearchSpace:
    """What a trial samples. Each entry may be ``null``: not tuned, the value of params.yaml is kept."""

    lr: FloatRange | None = field(default_factory=lambda: FloatRange(1e-4, 3e-2, log=True))  # train.lr
    weight_decay: FloatRange | None = field(default_factory=lambda: FloatRange(1e-7, 1e-3, log=True))
    dropout: FloatRange | None = field(default_factory=lambda: FloatRange(0.0, 0.5))  # model.dropout
    batch_size: list[int] | None = field(default_factory=lambda: [16, 32, 64, 128])  # train.batch_size
    conv_filters: list[int] | None = field(default_factory=lambda: [4, 6, 8, 12])  # model.conv_filters
    # model.hidden: one list of candidate widths per hidden layer (the number of layers is len(hidden))
    hidden: list[list[int]] | None = field(default_factory=lambda: [[256, 512, 1024], [128, 256], [32, 64, 128]])
    optimizer: list[str] | None = field(default_factory=lambda: ["rmsprop", "adam", "adamw"])  # train.optimizer
    normalize: list[bool] | None = None  # model.normalize, e.g. [false, true]; null: as params.yaml (paper: false)

    def check(self) -> None:
        for name in ("lr", "weight_decay", "dropout"):
            r = getattr(self, name)
            if r is not None:
                try:
                    r.check()
                except ConfigError as e:
                    raise ConfigError("", f"{name}.{e.field}", e.problem) from None
        if self.lr is not None:
            require(self.lr.low > 0, "lr.low", f"a learning rate must be > 0, got {self.lr.low}")
        if self.weight_decay is not None:
            require(self.weight_decay.low >= 0, "weight_decay.low", f"must be >= 0, got {self.weight_decay.low}")
        if self.dropout is not None:
            require(0.0 <= self.dropout.low and self.dropout.high < 1.0, "dropout",
                    f"must lie in [0, 1), got [{self.dropout.low}, {self.dropout.high}]")
        for name in ("batch_size", "conv_filters", "optimizer", "normalize"):
            choices = getattr(self, name)
            if choices is not None:
                require(len(choices) >= 1, name, "empty list of choices (use null to keep the params.yaml value)")
                require(len(set(choices)) == len(choices), name, f"has duplicates: {choices}")
        for name in ("batch_size", "conv_filters"):
            choices = getattr(self, name)
            if choices is not None:
                require(all(c >= 1 for c in choices), name, f"every choice must be >= 1, got {choices}")
        if self.optimizer is not None:
            bad = [o for o in self.optimizer if o not in TUNED_OPTIMIZERS]
            require(not bad, "optimizer", f"unknown optimizer {bad[0]!r} (known: {list(TUNED_OPTIMIZERS)})"
                    if bad else "")
        if self.hidden is not None:
            require(len(self.hidden) >= 1, "hidden", "needs at least one hidden layer (a list of width choices each)")
            for i, choices in enumerate(self.hidden):
                require(len(choices) >= 1, f"hidden[{i}]", "empty list of width choices")
                require(all(w >= 1 for w in choices), f"hidden[{i}]", f"every width must be >= 1, got {choices}")
                require(len(set(choices)) == len(choices), f"hidden[{i}]", f"has duplicates: {choices}")


@dataclass
class OptunaConfig:
    """params.yaml section ``optuna`` (docs/hpo.md)."""

    patterns: list[str] = field(default_factory=lambda: ["missing-2-4"])  # --pattern overrides
    trials: int = 20  # trials per worker run (--trials); 0 = until timeout_s
    timeout_s: float = 0.0  # stop starting new trials after this many seconds (0 = no limit)
    epochs: int = 10  # epochs cap of a trial (train.epochs of the trials; the pipeline keeps its own)
    objective: str = "val_vaf"  # val_vaf (maximize) | val_rmse (minimize): validation speed after LS
    study_name: str = "libeamsnet-{pattern}"  # {pattern} is replaced; same name = resume that study
    storage: str = ""  # "": journal file optuna/journal.log | journal:PATH | sqlite:/// | postgresql:// | mysql://
    sampler_seed: int = 0  # TPE; trial n's sample depends only on (seed, n, the trials before it)
    tpe_startup_trials: int = 5  # random trials before TPE models the results
    pruner: str = "median"  # median | hyperband | none
    n_startup_trials: int = 3  # median: no pruning until this many trials finished
    n_warmup_steps: int = 2  # median: no pruning in a trial's first n epochs
    interval_steps: int = 1  # median: check every n epochs
    hyperband_min_resource: int = 1  # hyperband: epochs of the first rung
    hyperband_reduction_factor: int = 3
    heartbeat_s: int = 30  # RDB storages: trial heartbeat; a trial silent for 2x this is failed
    compile_optimizer: bool = False  # trials: compiled RMSprop step (recompiles for every new lr)
    best_params_out: str = "optuna/best-{pattern}.yaml"  # relative paths: to the repository root
    plots_dir: str = "optuna/plots/{study}"
    plots: bool = True
    experiment: str = ""  # MLflow experiment of the study runs; empty: <tracking.experiment>-optuna
    space: SearchSpace = field(default_factory=SearchSpace)

    @property
    def direction(self) -> str:
        return OBJECTIVES[self.objective]

    def check(self) -> None:
        require(len(self.patterns) >= 1, "patterns", "must name at least one pattern")
        for p in self.patterns:
            require(p in PATTERN_NAMES, "patterns", f"unknown pattern {p!r} (known: {list(PATTERN_NAMES)})")
        require(len(set(self.patterns)) == len(self.patterns), "patterns", f"has duplicates: {self.patterns}")
        require(self.trials >= 0, "trials", f"must be >= 0, got {self.trials}")
        require(math.isfinite(self.timeout_s) and self.timeout_s >= 0, "timeout_s", f"must be >= 0, got {self.timeout_s}")
        require(self.trials > 0 or self.timeout_s > 0, "trials", "trials: 0 (unbounded) needs a timeout_s > 0")
        require(self.epochs >= 1, "epochs", f"must be >= 1, got {self.epochs}")
        require(self.objective in OBJECTIVES, "objective", f"must be one of {list(OBJECTIVES)}, got {self.objective!r}")
        require(bool(self.study_name.strip()), "study_name", "must not be empty")
        require(len(self.patterns) == 1 or "{pattern}" in self.study_name, "study_name",
                f"must contain {{pattern}} when several patterns are tuned (one study each), got {self.study_name!r}")
        require(self.tpe_startup_trials >= 0, "tpe_startup_trials", f"must be >= 0, got {self.tpe_startup_trials}")
        require(self.pruner in PRUNERS, "pruner", f"must be one of {list(PRUNERS)}, got {self.pruner!r}")
        for name in ("n_startup_trials", "n_warmup_steps"):
            require(getattr(self, name) >= 0, name, f"must be >= 0, got {getattr(self, name)}")
        require(self.interval_steps >= 1, "interval_steps", f"must be >= 1, got {self.interval_steps}")
        require(self.hyperband_min_resource >= 1, "hyperband_min_resource",
                f"must be >= 1, got {self.hyperband_min_resource}")
        require(self.hyperband_min_resource <= self.epochs, "hyperband_min_resource",
                f"must be <= epochs ({self.epochs}), got {self.hyperband_min_resource}")
        require(self.hyperband_reduction_factor >= 2, "hyperband_reduction_factor",
                f"must be >= 2, got {self.hyperband_reduction_factor}")
        require(self.heartbeat_s >= 1, "heartbeat_s", f"must be >= 1, got {self.heartbeat_s}")
        require("{pattern}" in self.best_params_out or len(self.patterns) == 1, "best_params_out",
                "must contain {pattern} when several patterns are tuned")
        try:
            self.space.check()
        except ConfigError as e:
            raise ConfigError("", f"space.{e.field}", e.problem) from None
        _check_storage_syntax(self.storage)

    def study_for(self, pattern: str) -> str:
        return self.study_name.replace("{pattern}", pattern)


def _check_storage_syntax(storage: str) -> None:
    s = storage.strip()
    if not s:
        return
    scheme = s.split(":", 1)[0].split("+")[0].lower() if ":" in s else ""
    require(scheme in ("journal", "sqlite", "postgresql", "mysql"), "storage",
            f"must be empty (the journal file optuna/journal.log), journal:PATH, sqlite:///PATH, "
            f"postgresql://... or mysql://..., got {redact(s)!r}")
    if scheme == "journal":
        require(bool(s.split(":", 1)[1].strip()), "storage", "journal: needs a file path, e.g. journal:optuna/journal.log")


def redact(uri: str) -> str:
    """``postgresql://user:secret@host/db`` -> ``postgresql://user:***@host/db`` (for messages, tags)."""
    from urllib.parse import urlsplit, urlunsplit

    try:
        parts = urlsplit(uri)
    except ValueError:
        return uri
    if parts.password:
        netloc = parts.netloc.replace(f":{parts.password}@", ":***@", 1)
        return urlunsplit(parts._replace(netloc=netloc))
    return uri


def load_config(params: str | Path | dict = "params.yaml", overrides: list[str] | None = None) -> OptunaConfig:
    """The ``optuna`` section (defaults where absent) from a params file or an already read dict."""
    where = f"{params} [{SECTION}]" if not isinstance(params, dict) else f"params [{SECTION}]"
    raw = params if isinstance(params, dict) else config.read_params(params, overrides)
    return config.build(OptunaConfig, raw.get(SECTION), where)


# --------------------------------------------------------------------------------------- sampling
def suggest(trial, space: SearchSpace) -> dict[str, Any]:
    """Sample one point; returns {dotted params.yaml key: value} (only the tuned keys).

    Optuna parameter names are the dotted keys too (``model.hidden.0`` for the first hidden layer),
    so the study's plots and the dashboard name params.yaml keys."""
    out: dict[str, Any] = {}
    for key, r in (("train.lr", space.lr), ("train.weight_decay", space.weight_decay), ("model.dropout", space.dropout)):
        if r is not None:
            out[key] = float(trial.suggest_float(key, r.low, r.high, log=r.log))
    for key, choices in (("train.batch_size", space.batch_size), ("model.conv_filters", space.conv_filters),
                         ("train.optimizer", space.optimizer), ("model.normalize", space.normalize)):
        if choices is not None:
            out[key] = trial.suggest_categorical(key, list(choices))
    if space.hidden is not None:
        out["model.hidden"] = [int(trial.suggest_categorical(f"model.hidden.{i}", list(c)))
                               for i, c in enumerate(space.hidden)]
    return out


def apply_sample(sample: dict[str, Any], model_cfg, train_cfg, **train_fixed):
    """(model_cfg, train_cfg) with the sampled values (``dataclasses.replace``) and ``train_fixed``
    (epochs cap, progress bar ...) applied to the train config; both are checked."""
    by_section: dict[str, dict[str, Any]] = {"model": {}, "train": {}}
    for key, value in sample.items():
        section, name = key.split(".", 1)
        by_section[section][name] = value
    m = dataclasses.replace(model_cfg, **by_section["model"])
    t = dataclasses.replace(train_cfg, **{**by_section["train"], **train_fixed})
    for cfg, section in ((m, "model"), (t, "train")):
        try:
            cfg.check()
        except ConfigError as e:
            raise ConfigError(f"[{section}] (trial sample)", e.field, e.problem) from None
    return m, t


def sample_from_params(params: dict[str, Any]) -> dict[str, Any]:
    """Optuna's ``trial.params`` (``model.hidden.0`` ...) -> dotted params.yaml keys (``model.hidden``)."""
    out: dict[str, Any] = {}
    hidden: dict[int, int] = {}
    for key, value in params.items():
        if key.startswith("model.hidden."):
            hidden[int(key.rsplit(".", 1)[1])] = int(value)
        else:
            out[key] = value
    if hidden:
        out["model.hidden"] = [hidden[i] for i in sorted(hidden)]
    return out


# ---------------------------------------------------------------------------------- best params
def format_value(value: Any) -> str:
    """One value as YAML flow text that both ``--set`` (PyYAML) and ``dvc exp run -S`` parse back to
    the same value: floats always carry a '.' (PyYAML reads ``1e-05`` as a string), lists as ``[a, b]``."""
    text = yaml.safe_dump(value, default_flow_style=True, width=1_000_000).strip()
    return text.removesuffix("...").strip()


def best_params_text(values: dict[str, Any], header: list[str]) -> str:
    lines = [f"# {h}" if h else "#" for h in header]
    lines += [f"{k}: {format_value(v)}" for k, v in values.items()]
    return "\n".join(lines) + "\n"


def write_best_params(path: str | Path, values: dict[str, Any], header: list[str]) -> Path:
    """Write the flat {dotted key: value} mapping atomically; returns the path."""
    from .io import write_text

    path = Path(path)
    write_text(path, best_params_text(values, header))
    return path


def read_best_params(path: str | Path) -> dict[str, Any]:
    """A best-parameters file -> {dotted key: value}; DataError if missing or malformed."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "file", "does not exist (run a study first: libeamsnet tune --pattern ...)")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise DataError(path, "file", f"is not valid YAML: {e}") from e
    if not isinstance(data, dict) or not data:
        raise DataError(path, "file", "expected a mapping of dotted params keys, e.g. 'train.lr: 0.003'")
    for k in data:
        if not (isinstance(k, str) and k.count(".") >= 1 and k.split(".", 1)[0] in config.SECTIONS):
            raise DataError(path, str(k), "expected a dotted params key like train.lr or model.hidden")
    return data


def overrides_from(values: dict[str, Any]) -> list[str]:
    """{dotted key: value} -> ["train.lr=0.003", "model.hidden=[512, 256, 64]", ...] (for --set / -S)."""
    return [f"{k}={format_value(v)}" for k, v in values.items()]


def dvc_flags(values: dict[str, Any]) -> str:
    """The ``-S`` flags of ``dvc exp run``, shell-quoted (use with ``eval``)."""
    return " ".join(f"-S {shlex.quote(o)}" for o in overrides_from(values))


def set_flags(values: dict[str, Any]) -> str:
    """The ``--set`` flags of a pipelines/ script (train.py ...), shell-quoted (use with ``eval``)."""
    return " ".join(f"--set {shlex.quote(o)}" for o in overrides_from(values))
