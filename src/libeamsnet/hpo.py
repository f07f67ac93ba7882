"""Optuna hyperparameter studies per missing-beam pattern (docs/hpo.md).

``run_study(pattern, cfg, ...)`` runs ``cfg.trials`` trials of one pattern's study in this process
(one *worker*; any number of workers may share a study through its storage):

* a trial samples ``cfg.space`` (``hpo_space.suggest``), trains with ``training.train`` on
  ``windows/{train,val}.npz`` (the epochs capped at ``cfg.epochs``) in a temporary folder, and
  returns the **validation** speed metric (``val_vaf`` or ``val_rmse`` of LS on the measured available
  + the regressed missing beams) of the checkpoint with the best val_loss - the model that the train
  stage would keep. ``test.npz`` is never opened.
* pruning: ``ValSpeedMetric`` (a Lightning callback) logs the same metric after every validation
  into ``trainer.callback_metrics``; optuna-integration's ``PyTorchLightningPruningCallback``, after
  it in the callback list, reports it to the trial and raises ``TrialPruned``.
* storage: ``""`` = a journal file (``optuna/journal.log``, safe for several processes on one host),
  ``journal:PATH``, or an RDB URL (``postgresql://...`` for workers on several hosts; a trial
  heartbeat fails the trials of a worker that died). On start, a worker also fails the RUNNING trials
  of dead workers on its own host (pid gone), so a SIGKILLed worker's trial is FAIL, never RUNNING
  for ever, and a restarted worker simply continues the study.
* sampling: TPE, reseeded per trial from (``sampler_seed``, trial number): reproducible, and two
  workers (or a resumed run) never replay the same random start-up points.

The config (``OptunaConfig``), the search space and the best-params file are in ``hpo_space``;
storages, workers, sampler and pruner in ``hpo_storage``; MLflow runs and plots in ``hpo_report``.
Everything is re-exported here (``from libeamsnet import hpo``).
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .config import flatten
from .hpo_space import (OBJECTIVES, FloatRange, OptunaConfig, SearchSpace, apply_sample, dvc_flags,  # noqa: F401
                        load_config, overrides_from, read_best_params, redact, sample_from_params, suggest,
                        write_best_params)
from .hpo_storage import (DEFAULT_JOURNAL, HPOError, TrialFailed, Worker, check_storage,  # noqa: F401
                          fail_dead_local_trials, make_pruner, make_sampler, open_storage, storage_location)
from .patterns import Pattern, get_pattern


# ------------------------------------------------------------------------------ validation metric
@dataclass
class ValData:
    """The validation split's arrays the speed metric needs, plus the beam matrix."""

    pattern: Pattern
    acc: Any
    gyro: Any
    v: Any
    beams_meas: Any
    H: Any

    @classmethod
    def load(cls, windows_dir: str | os.PathLike, pattern: Pattern, window: int, tilt_deg: float) -> "ValData":
        from .errormodel import beam_matrix
        from .evaluation import load_windows

        d = load_windows(Path(windows_dir) / "val.npz", window, {"acc": 3, "gyro": 3, "v": 2, "beams_meas": 2})
        return cls(pattern, d["acc"], d["gyro"], d["v"], d["beams_meas"], beam_matrix(tilt_deg))


def val_speed_metrics(model, val: ValData, batch_size: int = 4096) -> dict:
    """``metrics.speed_metrics`` of the model's velocity on the validation split (as evaluate's
    ``val`` / ``model`` entry). A non-finite network output raises TrialFailed."""
    import numpy as np

    from .errors import DataError
    from .evaluation import model_velocity, predict_missing
    from .metrics import speed_metrics

    avail = val.pattern.available_idx
    try:
        pred = predict_missing(model, val.acc, val.gyro, val.beams_meas[:, avail], batch_size)
    except DataError as e:
        raise TrialFailed(f"the network's validation output is unusable ({e.problem})") from None
    est = model_velocity(val.H, val.pattern, val.beams_meas.astype(np.float64), pred)
    return speed_metrics(val.v.astype(np.float64), est)


def objective_value(metrics: dict, objective: str) -> float:
    value = metrics.get(objective.removeprefix("val_"))
    if value is None or not math.isfinite(value):
        raise TrialFailed(f"{objective} is undefined on the validation split ({value!r})")
    return float(value)


def val_metric_callback(val: ValData, objective: str):
    """A Lightning callback logging ``val_vaf`` and ``val_rmse`` after every validation epoch, in time
    for callbacks that read ``trainer.callback_metrics`` in ``on_validation_end`` (the pruner)."""
    from lightning.pytorch.callbacks import Callback

    class ValSpeedMetric(Callback):
        def __init__(self):
            self.history: list[dict] = []

        def on_validation_epoch_end(self, trainer, pl_module) -> None:
            if trainer.sanity_checking:
                return
            m = val_speed_metrics(pl_module.model, val)
            value = objective_value(m, objective)
            for name in OBJECTIVES:
                v = m.get(name.removeprefix("val_"))
                if v is not None:
                    pl_module.log(name, float(v), on_step=False, on_epoch=True)
            self.history.append({"epoch": trainer.current_epoch + 1, objective: value})

    return ValSpeedMetric()


# ---------------------------------------------------------------------------------------- studies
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

    def summary(self) -> str:
        best = "none" if self.best_value is None else f"{self.best_value:.4f} (trial {self.best_trial})"
        return (f"{self.study_name}: {len(self.trials_this_run)} trials this run, {self.n_trials} in the study "
                f"({self.n_complete} complete, {self.n_pruned} pruned, {self.n_fail} failed); "
                f"best {self.objective} {best}; {self.wall_time_s:.1f} s")


def _counts(study) -> dict[str, int]:
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    n = lambda s: sum(t.state == s for t in trials)
    return {"n_trials": len(trials), "n_complete": n(TrialState.COMPLETE), "n_pruned": n(TrialState.PRUNED),
            "n_fail": n(TrialState.FAIL), "n_running": n(TrialState.RUNNING)}


def reconcile_runs(study, tracking) -> None:
    """Child runs of trials that were failed by someone else (heartbeat, reaper) -> FAILED."""
    from optuna.trial import TrialState

    for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,)):
        run_id = t.user_attrs.get("mlflow_run_id")
        if run_id:
            tracking.mark_failed_if_running(run_id, "the trial's worker died (failed by another worker)")


def run_study(pattern: Pattern | str, cfg: OptunaConfig, model_cfg, train_cfg, windows_dir: str | os.PathLike,
              *, tilt_deg: float = 20.0, tracking_cfg=None, root: str | os.PathLike | None = None,
              study_name: str | None = None, trials: int | None = None, timeout_s: float | None = None,
              trial_dir: str | os.PathLike | None = None, sampler=None, pruner=None) -> StudyResult:
    """Run (or continue) the study of ``pattern``; returns a StudyResult. Everything that can be
    wrong with the inputs (config, storage, tracking store, validation data) fails before trial 1.

    ``tracking_cfg``: a ``tracking.TrackingConfig`` (None or disabled: no MLflow). ``trial_dir``: where
    the trials' temporary training folders go (default: the system's temp folder). ``sampler`` /
    ``pruner``: Optuna objects instead of the configured ones (tests, experiments)."""
    import optuna
    from optuna.trial import TrialState
    from optuna_integration import PyTorchLightningPruningCallback

    from .hpo_report import StudyTracking, save_plots
    from .lit_module import TrainingDiverged
    from .training import load_model, train
    from .tracking import repo_root

    t0 = time.perf_counter()
    pattern = get_pattern(pattern) if isinstance(pattern, str) else pattern
    root = Path(root) if root is not None else repo_root()
    cfg.check()
    name = study_name or cfg.study_for(pattern.name)
    n_trials = cfg.trials if trials is None else trials
    timeout = cfg.timeout_s if timeout_s is None else timeout_s
    _, _ = apply_sample({}, model_cfg, train_cfg)  # the fixed configs themselves are valid
    storage_display = check_storage(cfg.storage, root)
    val = ValData.load(windows_dir, pattern, model_cfg.window, tilt_deg)
    _check_training_inputs(windows_dir, model_cfg, cfg.space)
    me = Worker.current()

    tracking = None
    if tracking_cfg is not None and tracking_cfg.enabled:
        experiment = cfg.experiment or f"{tracking_cfg.experiment}-optuna"
        tracking = StudyTracking.open(tracking_cfg, experiment, name, storage_display, pattern.name, cfg.direction,
                                      cfg.objective, flatten({"optuna": cfg}))

    def on_stale(study, trial) -> None:  # RDB heartbeat: a trial of a dead worker was failed
        print(f"optuna: trial {trial.number} of {study.study_name} failed: no heartbeat from its worker")
        if tracking is not None and trial.user_attrs.get("mlflow_run_id"):
            tracking.mark_failed_if_running(trial.user_attrs["mlflow_run_id"], "no heartbeat from its worker")

    storage = open_storage(cfg.storage, root, cfg.heartbeat_s, on_stale)
    study = optuna.create_study(storage=storage, study_name=name, direction=cfg.direction, sampler=sampler or make_sampler(cfg),
                                pruner=pruner or make_pruner(cfg), load_if_exists=True)
    for key, value in (("pattern", pattern.name), ("objective", cfg.objective)):
        old = study.user_attrs.get(key)
        if old is None:
            study.set_user_attr(key, value)
        elif old != value:
            raise HPOError(f"study {name!r} in {storage_display} is for {key} {old!r}, not {value!r}; "
                           "use another --study-name")
    if study.direction.name.lower() != cfg.direction:
        raise HPOError(f"study {name!r} in {storage_display} was created to {study.direction.name.lower()}; "
                       f"objective {cfg.objective} must {cfg.direction}: use another --study-name")

    reaped = fail_dead_local_trials(study, me)
    if tracking is not None:
        reconcile_runs(study, tracking)
    tmp_root = Path(trial_dir) if trial_dir is not None else None
    if tmp_root is not None:
        tmp_root.mkdir(parents=True, exist_ok=True)
    ran: list[int] = []

    def objective(trial) -> float:
        ran.append(trial.number)
        trial.set_user_attr("worker", me.as_attr())
        sample = suggest(trial, cfg.space)
        m_cfg, t_cfg = apply_sample(sample, model_cfg, train_cfg, epochs=cfg.epochs, progress_bar=False,
                                    resume=False, compile_optimizer=cfg.compile_optimizer)
        run_id = logger = None
        if tracking is not None:
            run_id = tracking.start_trial(trial.number, pattern.name, sample, m_cfg, t_cfg, me.label)
            trial.set_user_attr("mlflow_run_id", run_id)
            logger = tracking.lightning_logger(run_id)
        out = Path(tempfile.mkdtemp(prefix=f"trial-{trial.number}-", dir=tmp_root))
        metric_cb = val_metric_callback(val, cfg.objective)
        # order matters: the metric callback writes callback_metrics, the pruner reads them
        callbacks = [metric_cb, PyTorchLightningPruningCallback(trial, monitor=cfg.objective)]
        state, result, final, error = "FAIL", {}, {}, None
        try:
            try:
                result = train(pattern, m_cfg, t_cfg, windows_dir, out, callbacks=callbacks, logger=logger or False)
            except SystemExit as e:  # Lightning exits on Ctrl+C: let Optuna mark the trial FAIL and stop
                raise KeyboardInterrupt(f"training stopped (exit {e.code})") from e
            final = val_speed_metrics(load_model(out / "model.ckpt", pattern.name), val)
            value = objective_value(final, cfg.objective)
            state = "COMPLETE"
            trial.set_user_attr("best_epoch", result.get("best_epoch"))
            trial.set_user_attr("epochs_run", result.get("epochs_run"))
            return value
        except optuna.TrialPruned:
            state = "PRUNED"
            trial.set_user_attr("epochs_run", len(metric_cb.history))
            raise
        except TrainingDiverged as e:
            error = str(e)
            raise TrialFailed(error) from e
        except BaseException as e:
            error = f"{type(e).__name__}: {e}"
            raise
        finally:
            shutil.rmtree(out, ignore_errors=True)
            if tracking is not None:
                metrics = {f"final_val_{k}": v for k, v in final.items()}
                if state == "COMPLETE":
                    metrics["objective"] = final.get(cfg.objective.removeprefix("val_"))
                metrics.update({k: v for k, v in result.items() if k not in ("train_loss", "val_loss", "pattern")})
                tracking.end_trial(run_id, state, metrics, error)

    try:
        study.optimize(objective, n_trials=n_trials or None, timeout=timeout or None, catch=(TrialFailed,),
                       gc_after_trial=True)
    except KeyboardInterrupt:
        if tracking is not None:
            tracking.kill()
        raise

    res = StudyResult(pattern.name, name, storage_display, cfg.objective, cfg.direction, ran, reaped=reaped,
                      parent_run_id=tracking.parent_id if tracking else None, **_counts(study))
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    artifacts = []
    if complete:
        best = study.best_trial
        res.best_trial, res.best_value = best.number, float(best.value)
        res.best_params = sample_from_params(best.params)
        out_path = _resolve(cfg.best_params_out.replace("{pattern}", pattern.name).replace("{study}", name), root)
        header = [f"best trial {best.number} of Optuna study {name} ({storage_display})",
                  f"{cfg.objective} = {best.value:.6g} on the validation split, trained {cfg.epochs} epochs at most "
                  f"({res.n_complete} complete / {res.n_trials} trials)",
                  "retrain through the pipeline (train.epochs stays as in params.yaml):",
                  f"  eval \"dvc exp run $(libeamsnet tune --apply {out_path})\""]
        write_best_params(out_path, res.best_params, header)
        res.best_params_path = str(out_path)
        artifacts.append((out_path, "best_params"))
    if cfg.plots and res.n_trials:
        plots_dir = _resolve(cfg.plots_dir.replace("{pattern}", pattern.name).replace("{study}", name), root)
        res.plots = [str(p) for p in save_plots(study, plots_dir, cfg.objective)]
        artifacts += [(p, "plots") for p in res.plots]
    res.wall_time_s = round(time.perf_counter() - t0, 3)
    if tracking is not None:
        tracking.finish({f"best_{cfg.objective}": res.best_value, "n_trials": res.n_trials,
                         "n_complete": res.n_complete, "n_pruned": res.n_pruned, "n_fail": res.n_fail},
                        artifacts, study_still_running=_counts(study)["n_running"] > 0, best_trial=res.best_trial)
    return res


def _check_training_inputs(windows_dir, model_cfg, space: SearchSpace) -> None:
    """train.npz (and norm.json where a trial may normalise) are readable: a bad file fails here,
    not in trial 1. test.npz is not looked at."""
    from .evaluation import load_windows
    from .training import read_norm

    load_windows(Path(windows_dir) / "train.npz", model_cfg.window,
                 {"acc": 3, "gyro": 3, "v": 2, "beams_ref": 2, "beams_meas": 2})
    if model_cfg.normalize or (space.normalize and True in space.normalize):
        read_norm(windows_dir)


def _resolve(path: str, root: Path) -> Path:
    p = Path(path).expanduser()
    return p if p.is_absolute() else root / p
