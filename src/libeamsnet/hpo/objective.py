"""What one Optuna trial does: sample, train, score on the validation split, report (docs/hpo.md).

* a trial samples ``cfg.space`` (``space.suggest``), trains with ``models.training.train`` on
  ``windows/{train,val}.npz`` (the epochs capped at ``cfg.epochs``) in a temporary folder, and
  returns the **validation** speed metric (``val_vaf`` or ``val_rmse`` of LS on the measured available
  + the regressed missing beams) of the checkpoint with the best val_loss - the model that the train
  stage would keep. ``test.npz`` is never opened.
* pruning: ``ValSpeedMetric`` (a Lightning callback) logs the same metric after every validation
  into ``trainer.callback_metrics``; optuna-integration's ``PyTorchLightningPruningCallback``, after
  it in the callback list, reports it to the trial and raises ``TrialPruned``.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..data.windows import load_windows
from ..errors import DataError
from ..models.config import ModelConfig, TrainConfig
from ..models.inference import model_velocity, predict_missing
from ..patterns import Pattern
from ..physics.beams import beam_matrix
from ..physics.metrics import speed_metrics
from .config import OBJECTIVES, OptunaConfig
from .space import apply_sample, suggest
from .storage import TrialFailed, Worker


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
    def load(cls, windows_dir: str | os.PathLike, pattern: Pattern, window: int, tilt_deg: float) -> ValData:
        d = load_windows(Path(windows_dir) / "val.npz", window, ("acc", "gyro", "v", "beams_meas"))
        return cls(pattern, d["acc"], d["gyro"], d["v"], d["beams_meas"], beam_matrix(tilt_deg))


def val_speed_metrics(model, val: ValData, batch_size: int = 4096) -> dict:
    """``physics.metrics.speed_metrics`` of the model's velocity on the validation split (as evaluate's
    ``val`` / ``model`` entry). A non-finite network output raises TrialFailed."""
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


def val_metric_callback(val: ValData, objective: str, log_epoch=None):
    """A Lightning callback logging ``val_vaf`` and ``val_rmse`` after every validation epoch, in time
    for callbacks that read ``trainer.callback_metrics`` in ``on_validation_end`` (the pruner);
    ``log_epoch(metrics, epoch)`` also records them (the trial's MLflow run, step = epoch)."""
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
            if log_epoch is not None:
                log_epoch(
                    {
                        k: float(m[k.removeprefix("val_")])
                        for k in OBJECTIVES
                        if m.get(k.removeprefix("val_")) is not None
                    },
                    trainer.current_epoch + 1,
                )

    return ValSpeedMetric()


# ----------------------------------------------------------------------------------------- trials
@dataclass
class TrialRunner:
    """``study.optimize(TrialRunner(...))``: one call = one trial (see the module docstring)."""

    pattern: Pattern
    cfg: OptunaConfig
    model_cfg: ModelConfig
    train_cfg: TrainConfig
    windows_dir: Path
    val: ValData
    tracking: Any = None  # runs.StudyTracking, or None (no MLflow)
    trial_dir: Path | None = None  # parent of the trials' temporary training folders
    worker: Worker = field(default_factory=Worker.current)
    ran: list[int] = field(default_factory=list)  # trial numbers run by this worker

    def __call__(self, trial) -> float:
        return self.run(trial, suggest(trial, self.cfg.space))

    def configs(self, sample: dict):
        """(model_cfg, train_cfg) of a trial's sample (the trials' fixed settings applied)."""
        # refit_skip off: a trial is judged on the validation split, which the refit would fit
        return apply_sample(
            sample,
            self.model_cfg,
            self.train_cfg,
            epochs=self.cfg.epochs,
            progress_bar=False,
            resume=False,
            compile_optimizer=self.cfg.compile_optimizer,
            refit_skip=False,
        )

    def run(self, trial, sample: dict) -> float:
        """Train and score one trial alone (with pruning)."""
        self.ran.append(trial.number)
        trial.set_user_attr("worker", self.worker.as_attr())
        m_cfg, t_cfg = self.configs(sample)
        run_id, loggers = None, []
        if self.tracking is not None:
            run_id = self.tracking.start_trial(trial.number, self.pattern.name, sample, m_cfg, t_cfg, self.worker.label)
            trial.set_user_attr("mlflow_run_id", run_id)
            loggers = self.tracking.epoch_loggers(run_id, self.pattern.name)
        out = Path(tempfile.mkdtemp(prefix=f"trial-{trial.number}-", dir=self.trial_dir))
        outcome = {"state": "FAIL", "result": {}, "final": {}, "error": None}
        try:
            return self._train_and_score(trial, m_cfg, t_cfg, out, loggers, outcome)
        finally:
            shutil.rmtree(out, ignore_errors=True)
            self._end(run_id, outcome)

    def _train_and_score(self, trial, m_cfg, t_cfg, out: Path, loggers: list, outcome: dict) -> float:
        import optuna
        from optuna_integration import PyTorchLightningPruningCallback

        from ..models.checkpoint import load_model
        from ..models.lit_stack import TrainingDiverged
        from ..models.training import train

        metric_cb = val_metric_callback(self.val, self.cfg.objective, loggers[1] if loggers else None)
        # order matters: the metric callback writes callback_metrics, the pruner reads them
        callbacks = [metric_cb, PyTorchLightningPruningCallback(trial, monitor=self.cfg.objective), *loggers[:1]]
        try:
            try:
                outcome["result"] = train(self.pattern, m_cfg, t_cfg, self.windows_dir, out, callbacks=callbacks)
            except SystemExit as e:  # Lightning exits on Ctrl+C: let Optuna mark the trial FAIL and stop
                raise KeyboardInterrupt(f"training stopped (exit {e.code})") from e
            outcome["final"] = val_speed_metrics(load_model(out / "model.ckpt", self.pattern.name), self.val)
            value = objective_value(outcome["final"], self.cfg.objective)
        except optuna.TrialPruned:
            outcome["state"] = "PRUNED"
            trial.set_user_attr("epochs_run", len(metric_cb.history))
            raise
        except TrainingDiverged as e:
            outcome["error"] = str(e)
            raise TrialFailed(str(e)) from e
        except BaseException as e:
            outcome["error"] = f"{type(e).__name__}: {e}"
            raise
        outcome["state"] = "COMPLETE"
        trial.set_user_attr("best_epoch", outcome["result"].get("best_epoch"))
        trial.set_user_attr("epochs_run", outcome["result"].get("epochs_run"))
        return value

    def _end(self, run_id: str | None, outcome: dict) -> None:
        if self.tracking is None:
            return
        metrics = {f"final_val_{k}": v for k, v in outcome["final"].items()}
        if outcome["state"] == "COMPLETE":
            metrics["objective"] = outcome["final"].get(self.cfg.objective.removeprefix("val_"))
        metrics.update({k: v for k, v in outcome["result"].items() if k not in ("train_loss", "val_loss", "pattern")})
        self.tracking.end_trial(run_id, outcome["state"], metrics, outcome["error"])
