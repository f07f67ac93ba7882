"""params.yaml section ``optuna`` (``OptunaConfig``) and its search space (``SearchSpace``).

No torch / Optuna / Lightning at import time: loading params stays cheap. The search space names
params.yaml keys (``train.lr``, ``model.hidden``, ...), so a trial's sample is also the set of
``-S key=value`` overrides that reproduce it through the normal pipeline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from ..config import build, read_params, require
from ..errors import config_section
from ..models.config import NORMS, OPTIMIZERS
from ..patterns import PATTERN_NAMES
from ..uris import redact, scheme

SECTION = "optuna"
OBJECTIVES = {"val_vaf": "maximize", "val_rmse": "minimize"}  # validation speed VAF [%] / RMSE [m/s]
PRUNERS = ("median", "hyperband", "none")


@dataclass
class FloatRange:
    """A float searched in [low, high]; ``log``: sampled uniformly in log space (low must be > 0)."""

    low: float = math.nan  # NaN: not given (an error)
    high: float = math.nan
    log: bool = False

    def check(self) -> None:
        require(
            not (math.isnan(self.low) or math.isnan(self.high)),
            "low/high",
            "both are required, e.g. {low: 0.0001, high: 0.01, log: true}",
        )
        require(
            math.isfinite(self.low) and math.isfinite(self.high),
            "low/high",
            f"must be finite numbers, got [{self.low}, {self.high}]",
        )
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
    # the default recipe's knobs (docs/training.md); null: as params.yaml / the recipe
    normalize: list[bool] | None = field(default_factory=lambda: [True, False])  # model.normalize (paper: false)
    stats: list[bool] | None = field(default_factory=lambda: [True, False])  # model.stats: per-window IMU statistics
    skip: list[bool] | None = field(
        default_factory=lambda: [True, False]
    )  # model.skip (false: train.skip_init default)
    pool: list[int] | None = field(default_factory=lambda: [1, 5, 10])  # model.pool
    scheduler: list[str] | None = field(default_factory=lambda: ["none", "cosine"])  # train.scheduler
    norm: list[str] | None = field(default_factory=lambda: ["none", "layer"])  # model.norm (LayerNorm)
    # model.stats_clip (the statistics clipped to their training quantiles): not tuned by default; e.g.
    # [0.0, 0.01] on real data (docs/training.md: better on A-KIT, worse on the simulated day shift)
    stats_clip: list[float] | None = None
    # model.stats_log (the stds' log): null here, as it needs model.stats; params.yaml tunes it beside stats
    stats_log: list[bool] | None = None

    def check(self) -> None:
        for name in ("lr", "weight_decay", "dropout"):
            r = getattr(self, name)
            if r is not None:
                with config_section("", name):
                    r.check()
        if self.lr is not None:
            require(self.lr.low > 0, "lr.low", f"a learning rate must be > 0, got {self.lr.low}")
        if self.weight_decay is not None:
            require(self.weight_decay.low >= 0, "weight_decay.low", f"must be >= 0, got {self.weight_decay.low}")
        if self.dropout is not None:
            require(
                0.0 <= self.dropout.low and self.dropout.high < 1.0,
                "dropout",
                f"must lie in [0, 1), got [{self.dropout.low}, {self.dropout.high}]",
            )
        for name in (
            "batch_size",
            "conv_filters",
            "optimizer",
            "normalize",
            "stats",
            "skip",
            "pool",
            "scheduler",
            "norm",
            "stats_clip",
            "stats_log",
        ):
            choices = getattr(self, name)
            if choices is not None:
                require(len(choices) >= 1, name, "empty list of choices (use null to keep the params.yaml value)")
                require(len(set(choices)) == len(choices), name, f"has duplicates: {choices}")
        for name in ("batch_size", "conv_filters", "pool"):
            choices = getattr(self, name)
            if choices is not None:
                require(all(c >= 1 for c in choices), name, f"every choice must be >= 1, got {choices}")
        if self.stats_clip is not None:
            require(
                all(0.0 <= c < 0.5 for c in self.stats_clip),
                "stats_clip",
                f"every choice must be a quantile in [0, 0.5), got {self.stats_clip}",
            )
        for name, known in (("optimizer", OPTIMIZERS), ("norm", NORMS)):
            bad = [c for c in getattr(self, name) or [] if c not in known]
            require(not bad, name, f"unknown {name} {bad[0]!r} (known: {list(known)})" if bad else "")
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
    batch_trials: int = 1  # > 1: ask this many trials at once and train those that differ only in lr and
    #                        weight decay (adam/adamw) as one stack (hpo/batch.py; no pruning inside a stack)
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
        require(
            self.batch_trials >= 1, "batch_trials", f"must be >= 1 (1: one trial at a time), got {self.batch_trials}"
        )
        require(
            math.isfinite(self.timeout_s) and self.timeout_s >= 0, "timeout_s", f"must be >= 0, got {self.timeout_s}"
        )
        require(self.trials > 0 or self.timeout_s > 0, "trials", "trials: 0 (unbounded) needs a timeout_s > 0")
        require(self.epochs >= 1, "epochs", f"must be >= 1, got {self.epochs}")
        require(self.objective in OBJECTIVES, "objective", f"must be one of {list(OBJECTIVES)}, got {self.objective!r}")
        require(bool(self.study_name.strip()), "study_name", "must not be empty")
        require(
            len(self.patterns) == 1 or "{pattern}" in self.study_name,
            "study_name",
            f"must contain {{pattern}} when several patterns are tuned (one study each), got {self.study_name!r}",
        )
        require(self.tpe_startup_trials >= 0, "tpe_startup_trials", f"must be >= 0, got {self.tpe_startup_trials}")
        require(self.pruner in PRUNERS, "pruner", f"must be one of {list(PRUNERS)}, got {self.pruner!r}")
        for name in ("n_startup_trials", "n_warmup_steps"):
            require(getattr(self, name) >= 0, name, f"must be >= 0, got {getattr(self, name)}")
        require(self.interval_steps >= 1, "interval_steps", f"must be >= 1, got {self.interval_steps}")
        require(
            self.hyperband_min_resource >= 1,
            "hyperband_min_resource",
            f"must be >= 1, got {self.hyperband_min_resource}",
        )
        require(
            self.hyperband_min_resource <= self.epochs,
            "hyperband_min_resource",
            f"must be <= epochs ({self.epochs}), got {self.hyperband_min_resource}",
        )
        require(
            self.hyperband_reduction_factor >= 2,
            "hyperband_reduction_factor",
            f"must be >= 2, got {self.hyperband_reduction_factor}",
        )
        require(self.heartbeat_s >= 1, "heartbeat_s", f"must be >= 1, got {self.heartbeat_s}")
        require(
            "{pattern}" in self.best_params_out or len(self.patterns) == 1,
            "best_params_out",
            "must contain {pattern} when several patterns are tuned",
        )
        with config_section("", "space"):
            self.space.check()
        _check_storage_syntax(self.storage)

    def study_for(self, pattern: str) -> str:
        return self.study_name.replace("{pattern}", pattern)


def _check_storage_syntax(storage: str) -> None:
    s = storage.strip()
    if not s:
        return
    require(
        scheme(s) in ("journal", "sqlite", "postgresql", "mysql"),
        "storage",
        f"must be empty (the journal file optuna/journal.log), journal:PATH, sqlite:///PATH, "
        f"postgresql://... or mysql://..., got {redact(s)!r}",
    )
    if scheme(s) == "journal":
        require(
            bool(s.split(":", 1)[1].strip()), "storage", "journal: needs a file path, e.g. journal:optuna/journal.log"
        )


def load_config(params: str | Path | dict = "params.yaml", overrides: list[str] | None = None) -> OptunaConfig:
    """The ``optuna`` section (defaults where absent) from a params file or an already read dict."""
    where = f"{params} [{SECTION}]" if not isinstance(params, dict) else f"params [{SECTION}]"
    raw = params if isinstance(params, dict) else read_params(params, overrides)
    return build(OptunaConfig, raw.get(SECTION), where)
