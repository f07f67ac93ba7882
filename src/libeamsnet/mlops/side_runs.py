"""The runs of a stage that logs beside the models' experiment (outage, train_history): its own
experiment ``<tracking.experiment>-<suffix>``, one parent per stage run with the pipeline tags, and
child runs under it."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from dataclasses import dataclass

from .runs import PARENT_TAG, TAG_KEY, TAG_PATTERN, TAG_ROLE, Tracker, data_hash, pipeline_tags
from .store import load_config


@dataclass
class SideRuns:
    tracker: Tracker
    parent: str  # run id
    key: str  # the pipeline key (tag TAG_KEY)

    def child(self, name: str, role: str, pattern: str, params_flat: dict, tags: dict | None = None) -> str:
        """A child run of the parent with its role, pattern and params; returns its id (finish it)."""
        t = self.tracker
        run = t.write(
            t.client.create_run,
            t.experiment_id,
            run_name=name,
            tags={PARENT_TAG: self.parent, TAG_ROLE: role, TAG_PATTERN: pattern, TAG_KEY: self.key, **(tags or {})},
        ).info.run_id
        t.log_params(run, params_flat)
        return run


def check_side_store(params: dict, suffix: str) -> None:
    """The store the stage will log into, reached now (a server that is down fails before the work and
    before any output is written, not after); nothing when tracking is off."""
    cfg = load_config(params)
    if cfg.enabled:
        Tracker.open(cfg.__class__(enabled=True, uri=cfg.uri, experiment=f"{cfg.experiment}-{suffix}"))


@contextlib.contextmanager
def side_runs(params: dict, suffix: str, data_dir: str | os.PathLike) -> Iterator[SideRuns | None]:
    """The parent run (None, printed, when tracking is off); FINISHED after the block, FAILED if it raises."""
    cfg = load_config(params)
    if not cfg.enabled:
        print(f"mlflow: tracking disabled (tracking.enabled: false); {suffix} runs not logged")
        yield None
        return
    tracker = Tracker.open(cfg.__class__(enabled=True, uri=cfg.uri, experiment=f"{cfg.experiment}-{suffix}"))
    tags = pipeline_tags(params, data_hash(data_dir))
    parent = tracker.write(
        tracker.client.create_run,
        tracker.experiment_id,
        tags={**tags, TAG_ROLE: suffix},
        run_name=f"{suffix}-{tags[TAG_KEY][:8]}",
    ).info.run_id
    try:
        yield SideRuns(tracker, parent, tags[TAG_KEY])
    except BaseException:
        tracker.finish_run(parent, "FAILED")
        raise
    tracker.finish_run(parent)
