"""MLflow runs of the train_history stage: experiment ``<tracking.experiment>-history``, one parent run
per stage run and one child per pattern with the `history` params, the per-epoch ``train_loss`` /
``val_loss`` (step = epoch; epoch 0 = dead reckoning alone, before training), the fit's numbers and
the model file as an artifact. Not registered yet (docs/ekf.md "History")."""

from __future__ import annotations

import os
from pathlib import Path

from ..config import flatten, read_params
from ..uris import redact
from .runs import PARENT_TAG, TAG_KEY, TAG_PATTERN, TAG_ROLE
from .side_runs import open_parent


def log_history(fits: dict, model_dir: str | os.PathLike, params_path: str | os.PathLike = "params.yaml",
                overrides: list[str] | None = None, data_dir: str | os.PathLike = "data/beams") -> str | None:
    """``fits`` = {pattern: fit_history's info}; returns the parent run id (None when tracking is off)."""
    from mlflow.entities import Metric, Param

    params = read_params(params_path, overrides)
    opened = open_parent(params, "history", data_dir)
    if opened is None:
        return None
    tracker, parent, tags = opened
    flat = [Param(k, str(v)[:6000]) for k, v in flatten({"history": params.get("history") or {}}).items()]
    try:
        for pattern, info in fits.items():
            run = tracker.write(tracker.client.create_run, tracker.experiment_id, run_name=f"history {pattern}",
                                tags={PARENT_TAG: parent, TAG_ROLE: "history-model", TAG_PATTERN: pattern,
                                      TAG_KEY: tags[TAG_KEY]}).info.run_id
            tracker.write(tracker.client.log_batch, run, params=flat[:100])
            curve = [Metric(k, float(row[k]), 0, int(row["epoch"])) for row in info["curve"]
                     for k in ("train_loss", "val_loss") if k in row]
            for i in range(0, len(curve), 1000):  # MLflow's batch limit
                tracker.write(tracker.client.log_batch, run, metrics=curve[i:i + 1000])
            tracker.log_metrics(run, {f"best_{k}" if k == "val_loss" else k: float(v) for k, v in info.items()
                                      if isinstance(v, (int, float))})
            tracker.log_artifacts(run, [Path(model_dir) / f"{pattern}.pt"], "model")
            tracker.finish_run(run)
    except BaseException:
        tracker.finish_run(parent, "FAILED")
        raise
    tracker.finish_run(parent)
    print(f"mlflow: history run {parent} with {len(fits)} child runs in {redact(tracker.uri)}, "
          f"experiment {tracker.experiment}")
    return parent
