"""MLflow runs of the train_history stage: experiment ``<tracking.experiment>-history``, one parent run
per stage run and one child per pattern with the `history` params, the per-epoch ``train_loss`` /
``val_loss`` (step = epoch; epoch 0 = dead reckoning alone, before training), the fit's numbers and
the model file as an artifact. Not registered yet (docs/ekf.md "History")."""

from __future__ import annotations

import os
from pathlib import Path

from ..config import flatten, read_params
from ..uris import redact
from .side_runs import side_runs


def log_history(
    fits: dict,
    model_dir: str | os.PathLike,
    params_path: str | os.PathLike = "params.yaml",
    overrides: list[str] | None = None,
    data_dir: str | os.PathLike = "data/beams",
) -> str | None:
    """``fits`` = {pattern: fit_history's info}; returns the parent run id (None when tracking is off)."""
    from mlflow.entities import Metric

    params = read_params(params_path, overrides)
    flat = flatten({"history": params.get("history") or {}})
    with side_runs(params, "history", data_dir) as side:
        if side is None:
            return None
        t = side.tracker
        for pattern, info in fits.items():
            run = side.child(f"history {pattern}", "history-model", pattern, flat)
            curve = [
                Metric(k, float(row[k]), 0, int(row["epoch"]))
                for row in info["curve"]
                for k in ("train_loss", "val_loss")
                if k in row
            ]
            for i in range(0, len(curve), 1000):  # MLflow's batch limit
                t.write(t.client.log_batch, run, metrics=curve[i : i + 1000])
            t.log_metrics(
                run,
                {
                    f"best_{k}" if k == "val_loss" else k: float(v)
                    for k, v in info.items()
                    if isinstance(v, (int, float))
                },
            )
            t.log_artifacts(run, [Path(model_dir) / f"{pattern}.pt"], "model")
            t.finish_run(run)
    print(
        f"mlflow: history run {side.parent} with {len(fits)} child runs in {redact(t.uri)}, experiment {t.experiment}"
    )
    return side.parent
