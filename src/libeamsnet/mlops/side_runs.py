"""The parent run of a stage that logs beside the models' experiment (outage, train_history): its own
experiment ``<tracking.experiment>-<suffix>``, the pipeline tags, one parent per stage run."""

from __future__ import annotations

import os

from .runs import TAG_KEY, TAG_ROLE, Tracker, data_hash, pipeline_tags
from .store import load_config


def open_parent(params: dict, suffix: str, data_dir: str | os.PathLike):
    """(tracker, parent run id, tags), or None (printed) when tracking is off."""
    cfg = load_config(params)
    if not cfg.enabled:
        print(f"mlflow: tracking disabled (tracking.enabled: false); {suffix} runs not logged")
        return None
    tracker = Tracker.open(cfg.__class__(enabled=True, uri=cfg.uri, experiment=f"{cfg.experiment}-{suffix}"))
    tags = pipeline_tags(params, data_hash(data_dir))
    parent = tracker.write(tracker.client.create_run, tracker.experiment_id,
                           tags={**tags, TAG_ROLE: suffix}, run_name=f"{suffix}-{tags[TAG_KEY][:8]}").info.run_id
    return tracker, parent, tags
