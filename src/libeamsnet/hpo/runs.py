"""Optuna studies in MLflow: one parent run per study, one child run per trial.

MLflow layout (experiment ``<tracking.experiment>-optuna`` unless ``optuna.experiment`` names one, so
that study runs never mix with the pipeline's runs that ``promote`` compares):

* one **parent** run per study, ``study-<study name>``, found again by its tag
  ``libeamsnet.optuna.study_key`` = hash(storage, study name) when the study is resumed or a second
  worker joins; tags ``libeamsnet.role=study``, ``optuna.study_name``, ``optuna.storage`` (password
  redacted), ``pattern``, ``optuna.direction``; params: the ``optuna`` section (flattened); metrics
  after each worker run: ``best_<objective>``, ``n_trials``, ``n_complete``, ``n_pruned``, ``n_fail``;
  artifacts: ``plots/`` and ``best_params/``.
* one **child** run per trial, ``<study>-trial-<n>`` (``mlflow.parentRunId`` = the parent), tags
  ``libeamsnet.role=trial``, ``optuna.trial_number``, ``optuna.worker`` and ``optuna.state``
  (COMPLETE | PRUNED | FAIL); params: the sample (``train.lr``, ``model.hidden``, ...) and the full
  ``model.*`` / ``train.*`` configs the trial trained with; per-epoch metrics ``train_loss``,
  ``val_loss``, ``val_vaf``, ``val_rmse`` (Lightning's logger); final metrics ``objective`` (the value
  given to Optuna), ``final_val_vaf``, ``final_val_rmse``, ... (the checkpoint with the best val_loss)
  and train()'s numbers. MLflow status: COMPLETE -> FINISHED, PRUNED -> KILLED, FAIL -> FAILED.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ..config import flatten
from ..mlops.runs import PARENT_TAG, TAG_ROLE, Tracker
from ..mlops.store import with_retry

TAG_STUDY_KEY = "libeamsnet.optuna.study_key"
TAG_STATE = "optuna.state"
MLFLOW_STATUS = {"COMPLETE": "FINISHED", "PRUNED": "KILLED", "FAIL": "FAILED"}


def study_key(storage_display: str, study_name: str) -> str:
    return hashlib.sha256(f"{storage_display}|{study_name}".encode()).hexdigest()[:16]


class StudyTracking:
    """The MLflow side of one study (all writes through ``Tracker.write``: lock + retry)."""

    def __init__(self, tracker, parent_id: str, study_name: str):
        self.tracker, self.parent_id, self.study_name = tracker, parent_id, study_name

    @property
    def uri(self) -> str:
        return self.tracker.uri

    @classmethod
    def open(
        cls,
        tracking_cfg,
        experiment: str,
        study_name: str,
        storage_display: str,
        pattern: str,
        direction: str,
        objective: str,
        config_flat: dict[str, Any],
    ) -> StudyTracking:
        """Check the store (fast failure naming the URI), then find or create the study's parent run."""
        from dataclasses import replace

        tracker = Tracker.open(replace(tracking_cfg, experiment=experiment))
        key = study_key(storage_display, study_name)
        tags = {
            TAG_ROLE: "study",
            TAG_STUDY_KEY: key,
            "optuna.study_name": study_name,
            "optuna.storage": storage_display,
            "pattern": pattern,
            "optuna.direction": direction,
            "optuna.objective": objective,
        }
        c = tracker.client
        flt = f"tags.`{TAG_STUDY_KEY}` = '{key}' and tags.`{TAG_ROLE}` = 'study'"
        run_id = tracker.find_or_create_run(flt, tags, f"study-{study_name}")
        run = with_retry(c.get_run, run_id)
        if run.info.status != "RUNNING":  # a resumed study: the parent runs again
            tracker.write(c.update_run, run_id, status="RUNNING")
        self = cls(tracker, run_id, study_name)
        self.log_params(run_id, config_flat, existing=run.data.params)
        return self

    def log_params(self, run_id: str, values: dict[str, Any], existing: dict[str, str] | None = None) -> None:
        """Params not yet on the run (MLflow params are immutable: a changed value is left as it was)."""
        from mlflow.entities import Param

        existing = existing or {}
        params = [Param(str(k)[:250], str(v)[:6000]) for k, v in values.items() if str(k)[:250] not in existing]
        for i in range(0, len(params), 100):
            self.tracker.write(self.tracker.client.log_batch, run_id, params=params[i : i + 100])

    def start_trial(
        self,
        number: int,
        pattern: str,
        sample: dict[str, Any],
        model_cfg,
        train_cfg,
        worker: str,
        configs: dict | None = None,
    ) -> str:
        """A trial's child run; ``configs``: what to log instead of the model / train configs (a family's params)."""
        tags = {
            PARENT_TAG: self.parent_id,
            TAG_ROLE: "trial",
            "pattern": pattern,
            "optuna.study_name": self.study_name,
            "optuna.trial_number": str(number),
            "optuna.worker": worker,
            TAG_STATE: "RUNNING",
        }
        c = self.tracker.client
        run = self.tracker.write(
            c.create_run, self.tracker.experiment_id, tags=tags, run_name=f"{self.study_name}-trial-{number}"
        )
        configs = configs if configs is not None else {"model": model_cfg, "train": train_cfg}
        params = {**sample, **flatten(configs), "optuna.trial_number": number}
        self.log_params(run.info.run_id, params)
        return run.info.run_id

    def epoch_loggers(self, run_id: str, pattern: str) -> list:
        """[a Lightning callback logging the trial network's epochs (losses, lr, grad norm, dead units),
        a function logging extra per-epoch metrics]: both into the trial's run with step = epoch."""
        from ..mlops.publish import epoch_logger

        return [
            epoch_logger(self.tracker, {pattern: run_id}),
            lambda metrics, epoch: self.tracker.log_metrics(run_id, metrics, step=epoch),
        ]

    def end_trial(
        self, run_id: str | None, state: str, metrics: dict[str, Any] | None = None, error: str | None = None
    ) -> None:
        if not run_id:
            return
        nums = {
            k: float(v)
            for k, v in (metrics or {}).items()
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))
        }
        if nums:
            self.tracker.log_metrics(run_id, nums)
        c = self.tracker.client
        self.tracker.write(c.set_tag, run_id, TAG_STATE, state)
        if error:
            self.tracker.write(c.set_tag, run_id, "optuna.error", error[:4000])
        self.tracker.write(c.set_terminated, run_id, MLFLOW_STATUS[state])

    def mark_failed_if_running(self, run_id: str, reason: str) -> bool:
        """A trial failed by someone else (heartbeat, a restarted worker): its child run -> FAILED."""
        try:
            run = with_retry(self.tracker.client.get_run, run_id)
        except Exception:  # noqa: BLE001 - a run of another store / deleted: nothing to fix
            return False
        if run.info.status != "RUNNING":
            return False
        self.end_trial(run_id, "FAIL", error=reason)
        return True

    def finish(
        self,
        metrics: dict[str, Any],
        artifacts: Iterable[tuple[str | os.PathLike, str]],
        study_still_running: bool,
        best_trial: int | None,
    ) -> None:
        """Summary metrics and artifacts on the parent; FINISHED unless other workers still run trials."""
        self.end_metrics = {k: v for k, v in metrics.items() if v is not None}
        nums = {k: float(v) for k, v in self.end_metrics.items() if isinstance(v, (int, float)) and math.isfinite(v)}
        if nums:
            self.tracker.log_metrics(self.parent_id, nums, step=int(nums.get("n_trials", 0)))
        c = self.tracker.client
        if best_trial is not None:
            self.tracker.write(c.set_tag, self.parent_id, "optuna.best_trial", str(best_trial))
        for path, artifact_path in artifacts:
            if Path(path).exists():
                self.tracker.log_artifacts(self.parent_id, [path], artifact_path)
        if not study_still_running:
            self.tracker.finish_run(self.parent_id, "FINISHED")

    def kill(self) -> None:
        self.tracker.finish_run(self.parent_id, "KILLED", only_if_running=True)
