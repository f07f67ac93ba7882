"""Optuna hyperparameter studies per missing-beam pattern (docs/hpo.md).

``run_study(pattern, cfg, setup)`` runs ``cfg.trials`` trials of one pattern's study in this process
(one *worker*; any number of workers may share a study through its storage). What a trial does is in
``objective``; storages, workers, sampler and pruner in ``storage``; MLflow runs in ``runs``; plots in
``plots``; the config and search space in ``config`` / ``space``.

* storage: ``""`` = a journal file (``optuna/journal.log``, safe for several processes on one host),
  ``journal:PATH``, or an RDB URL (``postgresql://...`` for workers on several hosts; a trial
  heartbeat fails the trials of a worker that died). On start, a worker also fails the RUNNING trials
  of dead workers on its own host (pid gone), so a SIGKILLed worker's trial is FAIL, never RUNNING
  for ever, and a restarted worker simply continues the study.
* sampling: TPE, reseeded per trial from (``sampler_seed``, trial number): reproducible, and two
  workers (or a resumed run) never replay the same random start-up points.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..config import flatten
from ..data.windows import load_windows
from ..models.config import ModelConfig, TrainConfig
from ..patterns import Pattern, get_pattern
from ..uris import redact
from .config import OptunaConfig, SearchSpace
from .objective import TrialRunner, ValData
from .space import apply_sample, sample_from_params, write_best_params
from .storage import (
    HPOError,
    TrialFailed,
    check_storage,
    fail_dead_local_trials,
    make_pruner,
    make_sampler,
    open_storage,
)


@dataclass
class StudySetup:
    """What a study trains on, besides the ``optuna`` section: the fixed model/train configs (the values
    that are not tuned), the windows, the beam tilt, the MLflow store (None: no tracking), the repository
    root (relative output paths) and where the trials' temporary folders go (None: the system's)."""

    model_cfg: ModelConfig
    train_cfg: TrainConfig
    windows_dir: Path
    tilt_deg: float = 20.0
    tracking_cfg: Any = None
    root: Path | None = None
    trial_dir: Path | None = None


@dataclass
class StudyResult:
    pattern: str
    study_name: str
    storage: str
    objective: str
    direction: str
    trials_this_run: list[int] = field(default_factory=list)
    n_trials: int = 0
    n_complete: int = 0
    n_pruned: int = 0
    n_fail: int = 0
    n_running: int = 0
    best_trial: int | None = None
    best_value: float | None = None
    best_params: dict[str, Any] = field(default_factory=dict)
    best_params_path: str | None = None
    plots: list[str] = field(default_factory=list)
    reaped: list[int] = field(default_factory=list)
    parent_run_id: str | None = None
    wall_time_s: float = 0.0

    @classmethod
    def of(cls, study, pattern: str, storage_display: str, cfg: OptunaConfig, ran, reaped, tracking) -> StudyResult:
        """The result of a worker's run of ``study`` (counts read from the storage now)."""
        parent = tracking.parent_id if tracking else None
        return cls(pattern, study.study_name, storage_display, cfg.objective, cfg.direction, ran,
                   reaped=reaped, parent_run_id=parent, **_counts(study))  # fmt: skip

    def summary(self) -> str:
        best = "none" if self.best_value is None else f"{self.best_value:.4f} (trial {self.best_trial})"
        return (
            f"{self.study_name}: {len(self.trials_this_run)} trials this run, {self.n_trials} in the study "
            f"({self.n_complete} complete, {self.n_pruned} pruned, {self.n_fail} failed); "
            f"best {self.objective} {best}; {self.wall_time_s:.1f} s"
        )


def _counts(study) -> dict[str, int]:
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    n = lambda s: sum(t.state == s for t in trials)
    return {
        "n_trials": len(trials),
        "n_complete": n(TrialState.COMPLETE),
        "n_pruned": n(TrialState.PRUNED),
        "n_fail": n(TrialState.FAIL),
        "n_running": n(TrialState.RUNNING),
    }


def reconcile_runs(study, tracking) -> None:
    """Child runs of trials that were failed by someone else (heartbeat, reaper) -> FAILED."""
    from optuna.trial import TrialState

    for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,)):
        run_id = t.user_attrs.get("mlflow_run_id")
        if run_id:
            tracking.mark_failed_if_running(run_id, "the trial's worker died (failed by another worker)")


def _open_study(pattern: Pattern, cfg: OptunaConfig, storage_display: str, root: Path, tracking, sampler, pruner):
    """Create or load the study; refuse one made for another pattern, objective or direction."""
    import optuna

    name = cfg.study_for(pattern.name)

    def on_stale(study, trial) -> None:  # RDB heartbeat: a trial of a dead worker was failed
        print(f"optuna: trial {trial.number} of {study.study_name} failed: no heartbeat from its worker")
        if tracking is not None and trial.user_attrs.get("mlflow_run_id"):
            tracking.mark_failed_if_running(trial.user_attrs["mlflow_run_id"], "no heartbeat from its worker")

    storage = open_storage(cfg.storage, root, cfg.heartbeat_s, on_stale)
    study = optuna.create_study(
        storage=storage,
        study_name=name,
        direction=cfg.direction,
        sampler=sampler or make_sampler(cfg),
        pruner=pruner or make_pruner(cfg),
        load_if_exists=True,
    )
    # the search space too: Optuna refuses another distribution under a parameter's name only inside a trial
    # (a traceback, a failed trial), and a study's sampler assumes one space
    space = json.dumps(dataclasses.asdict(cfg.space), sort_keys=True)
    for key, value in (("pattern", pattern.name), ("objective", cfg.objective), ("space", space)):
        old = study.user_attrs.get(key)
        if old is None:
            study.set_user_attr(key, value)
        elif old != value and key == "space":
            raise HPOError(
                f"study {name!r} in {storage_display} was created with another search space (optuna.space: "
                f"{old}); use another --study-name for this one"
            )
        elif old != value:
            raise HPOError(
                f"study {name!r} in {storage_display} is for {key} {old!r}, not {value!r}; use another --study-name"
            )
    if study.direction.name.lower() != cfg.direction:
        raise HPOError(
            f"study {name!r} in {storage_display} was created to {study.direction.name.lower()}; "
            f"objective {cfg.objective} must {cfg.direction}: use another --study-name"
        )
    return study


def _open_tracking(pattern: Pattern, cfg: OptunaConfig, tracking_cfg, storage_display: str):
    if tracking_cfg is None or not tracking_cfg.enabled:
        return None
    from .runs import StudyTracking

    experiment = cfg.experiment or f"{tracking_cfg.experiment}-optuna"
    return StudyTracking.open(
        tracking_cfg,
        experiment,
        cfg.study_for(pattern.name),
        storage_display,
        pattern.name,
        cfg.direction,
        cfg.objective,
        _shown_params(cfg),
    )


def _shown_params(cfg: OptunaConfig) -> dict:
    """The study's settings as MLflow params, a storage URI without its password."""
    return {k: redact(v) if isinstance(v, str) else v for k, v in flatten({"optuna": cfg}).items()}


def run_study(
    pattern: Pattern | str, cfg: OptunaConfig, setup: StudySetup, *, sampler=None, pruner=None
) -> StudyResult:
    """Run (or continue) the study of ``pattern``; returns a StudyResult. Everything that can be
    wrong with the inputs (config, storage, tracking store, validation data) fails before trial 1.
    ``sampler`` / ``pruner``: Optuna objects instead of the configured ones (tests, experiments)."""
    t0 = time.perf_counter()
    pattern = get_pattern(pattern) if isinstance(pattern, str) else pattern
    root = Path(setup.root) if setup.root is not None else _repo_root()
    cfg.check()
    apply_sample({}, setup.model_cfg, setup.train_cfg)  # the fixed configs themselves are valid
    storage_display = check_storage(cfg.storage, root)
    val = ValData.load(setup.windows_dir, pattern, setup.model_cfg.window, setup.tilt_deg)
    _check_training_inputs(setup.windows_dir, setup.model_cfg, cfg.space)
    runner = TrialRunner(
        pattern,
        cfg,
        setup.model_cfg,
        setup.train_cfg,
        Path(setup.windows_dir),
        val,
        trial_dir=Path(setup.trial_dir) if setup.trial_dir is not None else None,
    )
    runner.tracking = tracking = _open_tracking(pattern, cfg, setup.tracking_cfg, storage_display)
    try:
        study = _open_study(pattern, cfg, storage_display, root, tracking, sampler, pruner)
    except HPOError:
        if tracking is not None:  # its parent run was opened (RUNNING) for a study that does not run
            tracking.kill()
        raise
    reaped = fail_dead_local_trials(study, runner.worker)
    if tracking is not None:
        reconcile_runs(study, tracking)
    if runner.trial_dir is not None:
        runner.trial_dir.mkdir(parents=True, exist_ok=True)
    try:
        if cfg.batch_trials > 1:
            from .batch import optimize_batched

            optimize_batched(study, runner, cfg.trials, cfg.timeout_s, cfg.batch_trials)
        else:
            study.optimize(
                runner,
                n_trials=cfg.trials or None,
                timeout=cfg.timeout_s or None,
                catch=(TrialFailed,),
                gc_after_trial=True,
            )
    except KeyboardInterrupt:
        if tracking is not None:
            tracking.kill()
        raise
    res = StudyResult.of(study, pattern.name, storage_display, cfg, runner.ran, reaped, tracking)
    _finish(study, cfg, res, root, tracking)
    res.wall_time_s = round(time.perf_counter() - t0, 3)
    return res


def _finish(study, cfg: OptunaConfig, res: StudyResult, root: Path, tracking) -> None:
    """The best parameters file, the plots, and the parent run's summary."""
    from optuna.trial import TrialState

    from .plots import save_plots

    name = study.study_name
    artifacts = []
    if study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        best = study.best_trial
        res.best_trial, res.best_value = best.number, float(best.value)
        res.best_params = sample_from_params(best.params)
        out_path = _resolve(cfg.best_params_out.replace("{pattern}", res.pattern).replace("{study}", name), root)
        header = [
            f"best trial {best.number} of Optuna study {name} ({res.storage})",
            f"{cfg.objective} = {best.value:.6g} on the validation split, trained {cfg.epochs} epochs at most "
            f"({res.n_complete} complete / {res.n_trials} trials)",
            "retrain through the pipeline (train.epochs stays as in params.yaml):",
            f'  eval "dvc exp run $(libeamsnet tune --apply {out_path})"',
        ]
        res.best_params_path = str(write_best_params(out_path, res.best_params, header))
        artifacts.append((out_path, "best_params"))
    if cfg.plots and res.n_trials:
        plots_dir = _resolve(cfg.plots_dir.replace("{pattern}", res.pattern).replace("{study}", name), root)
        res.plots = [str(p) for p in save_plots(study, plots_dir, cfg.objective)]
        artifacts += [(p, "plots") for p in res.plots]
    if tracking is not None:
        tracking.finish(
            {
                f"best_{cfg.objective}": res.best_value,
                "n_trials": res.n_trials,
                "n_complete": res.n_complete,
                "n_pruned": res.n_pruned,
                "n_fail": res.n_fail,
            },
            artifacts,
            study_still_running=_counts(study)["n_running"] > 0,
            best_trial=res.best_trial,
        )


def _repo_root() -> Path:
    from ..mlops.store import repo_root

    return repo_root()


def _check_training_inputs(windows_dir, model_cfg, space: SearchSpace) -> None:
    """train.npz (and norm.json where a trial may normalise) are readable: a bad file fails here,
    not in trial 1. test.npz is not looked at."""
    from ..models.checkpoint import read_norm

    load_windows(Path(windows_dir) / "train.npz", model_cfg.window, ("acc", "gyro", "v", "beams_ref", "beams_meas"))
    if model_cfg.normalize or (space.normalize and True in space.normalize):
        read_norm(windows_dir)


def _resolve(path: str, root: Path) -> Path:
    p = Path(path).expanduser()
    return p if p.is_absolute() else root / p
