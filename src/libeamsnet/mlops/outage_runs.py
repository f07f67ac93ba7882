"""MLflow runs of the outage stage: experiment ``<tracking.experiment>-outage``, one parent run per
stage run (the filter's health metrics, the curves as artifacts) and one child per estimator and
pattern, whose metrics are ``<duration>s_rmse``, ``<duration>s_vaf``, ``<duration>s_drift_m`` and
``<duration>s_n`` (``all_rmse`` ... for pattern ``none``: all four beams, no outage).

A separate experiment: the pipeline's experiment holds one child run per trained variant, which the
registry and the promotion read; the outage runs are not models.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

from ..config import flatten, read_params
from ..uris import redact
from .runs import PARENT_TAG, TAG_KEY, TAG_PATTERN, TAG_ROLE
from .side_runs import open_parent

TAG_ESTIMATOR = "estimator"


def cell_metrics(by_duration: dict) -> dict[str, float]:
    """{duration: {rmse, vaf, drift_m, n}} -> flat numeric metrics (undefined values left out)."""
    return {f"{d}{'' if d == 'all' else 's'}_{k}": float(v) for d, cell in by_duration.items()
            for k, v in cell.items() if isinstance(v, (int, float)) and v == v}


def log_outage(summary: dict, health: dict, artifacts: Iterable[str | os.PathLike],
               params_path: str | os.PathLike = "params.yaml", overrides: list[str] | None = None,
               windows_dir: str | os.PathLike = "data/windows") -> str | None:
    """Log the test summary ``{estimator: {pattern: {duration: metrics}}}``; returns the parent run id
    (None when tracking is off)."""
    from mlflow.entities import Param

    params = read_params(params_path, overrides)
    opened = open_parent(params, "outage", windows_dir)
    if opened is None:
        return None
    tracker, parent, tags = opened
    try:
        flat = [Param(k, str(v)[:6000]) for k, v in
                flatten({"outage": params.get("outage") or {}, "ekf": params.get("ekf") or {}}).items()]
        tracker.log_metrics(parent, {k: float(v) for k, v in health.items() if isinstance(v, (int, float))})
        tracker.log_artifacts(parent, [Path(a) for a in artifacts], "outage")
        n = 0
        for estimator, by_pattern in summary.items():
            for pattern, by_duration in by_pattern.items():
                run = tracker.write(tracker.client.create_run, tracker.experiment_id, run_name=f"{estimator} {pattern}",
                                    tags={PARENT_TAG: parent, TAG_ROLE: "outage-cell", TAG_ESTIMATOR: estimator,
                                          TAG_PATTERN: pattern, TAG_KEY: tags[TAG_KEY]}).info.run_id
                metrics = cell_metrics(by_duration)
                if metrics:
                    tracker.log_metrics(run, metrics)
                for i in range(0, len(flat), 100):  # MLflow's batch limit
                    tracker.write(tracker.client.log_batch, run, params=flat[i:i + 100])
                tracker.finish_run(run)
                n += 1
    except BaseException:
        tracker.finish_run(parent, "FAILED")
        raise
    tracker.finish_run(parent)
    print(f"mlflow: outage run {parent} with {n} child runs (estimator x pattern) in {redact(tracker.uri)}, "
          f"experiment {tracker.experiment}")
    return parent
