"""The pipeline's stages in MLflow: the child run around training, the evaluation logged into it.

* ``train@<pattern>`` (``training_run``) checks the store (a dead server fails before any training
  step), finds or creates the parent run of this pipeline, creates the child run (params = the
  sections that shape the run), hands Lightning an ``MLFlowLogger`` attached to it (per-epoch
  ``train_loss`` / ``val_loss``) and writes ``models/<pattern>/mlflow_run.json`` - a DVC output, so a
  cached stage is not logged again and ``evaluate@<pattern>`` knows its run.
* ``evaluate@<pattern>`` (``log_evaluation_stage``) logs the metrics (``test_vaf``, ``test_rmse_pct``,
  ``val_r2``, references as ``test_ls4_vaf``, ``test_mmse_rmse``, ...), the evaluation files, the
  model (``flavor``) and registers it as a version of ``libeamsnet-<pattern>`` (``registry``).
* ``promote`` moves the ``champion`` aliases and marks the parent FINISHED, so the next ``dvc repro``
  (even with the same params and data) starts a new parent.
"""

from __future__ import annotations

import contextlib
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator

from ..config import flatten, read_params
from ..errors import DataError
from . import flavor, registry
from .runs import RUN_FILE, TAG_DATA_SOURCE, TAG_KEY, RunRecord, Tracker, data_hash, lightning_logger, pipeline_tags
from .store import TrackingConfig, TrackingError, load_config, store_lock, with_retry

METHOD_PREFIX = {"model": "", "ls4": "ls4_", "mmse": "mmse_", "imu_ablation": "imu_ablation_"}
PER_EPOCH = ("train_loss", "val_loss", "epoch")  # logged every epoch by Lightning's MLFlowLogger


def evaluation_metrics(result: dict, splits: Iterable[str] = ("train", "val", "test")) -> dict[str, float]:
    """evaluation.py's metrics dict -> flat MLflow metrics: ``test_vaf``, ``val_r2``, ``test_ls4_vaf``,
    ``test_mmse_rmse``, ``test_imu_ablation_vaf``, ``test_missing_beam_rmse``, ...; None / non-finite
    values are left out."""
    out: dict[str, float] = {}
    for split in splits:
        block = result.get(split)
        if not isinstance(block, dict):
            continue
        for method, prefix in METHOD_PREFIX.items():
            for name, value in (block.get(method) or {}).items():
                if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
                    out[f"{split}_{prefix}{name}"] = float(value)
        for method, value in (block.get("missing_beam_rmse") or {}).items():
            if method in METHOD_PREFIX and isinstance(value, (int, float)) and math.isfinite(value):
                out[f"{split}_{METHOD_PREFIX[method]}missing_beam_rmse"] = float(value)
    return out


@dataclass(frozen=True)
class ModelSource:
    """Where a registered version comes from: its pattern, data source, split and beam tilt."""

    pattern: str
    data_source: str
    split: str = "test"
    tilt_deg: float = 20.0


def register_model(tracker: Tracker, run_id: str, model, src: ModelSource, vaf: float | None) -> tuple[str, str]:
    """Log ``model`` into ``run_id`` and register it as a version of ``libeamsnet-<pattern>``; a version
    already registered from this run (for that source and split) is reused. -> (version, model URI)."""
    name = registry.model_name(src.pattern)
    existing = registry.find_version(tracker.client, name, run_id, data_source=src.data_source, split=src.split)
    if existing is not None:
        return existing.version, existing.source
    # refuse a name held by another pattern before anything is logged
    tracker.write(registry.ensure_registered_model, tracker.client, name, src.pattern)
    sv = flavor.serving_from_model(model, src.tilt_deg)
    with store_lock(tracker.uri), tracker.active_run(run_id):
        info = with_retry(flavor.log_model, sv, run_id=run_id,
                          metadata={"data_source": src.data_source, "run_id": run_id})
        mv = registry.register_version(run_id, info.model_uri, src.pattern, vaf, src.data_source, src.split,
                                       client=tracker.client)
    return mv.version, info.model_uri


def log_evaluation(tracker: Tracker, run_id: str, metrics: dict, artifacts: Iterable[str | os.PathLike], model,
                   src: ModelSource) -> dict:
    """Log one variant's evaluation into its (child) run: metrics, artifacts, the model (logged
    and registered as a version of ``libeamsnet-<pattern>``); the run ends FINISHED.
    Returns {run_id, metrics, model_uri, registered_model, version, <split>_vaf}."""
    flat = evaluation_metrics(metrics)
    vaf = (((metrics.get(src.split) or {}).get("model") or {}).get("vaf"))
    with_retry(tracker.client.get_run, run_id)  # raises if the run is not in this store
    tracker.log_metrics(run_id, flat)
    tracker.log_artifacts(run_id, artifacts)
    tracker.write(tracker.client.set_tag, run_id, "libeamsnet.evaluated", "true")
    version, uri = register_model(tracker, run_id, model, src, vaf)
    tracker.finish_run(run_id, "FINISHED")
    return {"run_id": run_id, "metrics": flat, "registered_model": registry.model_name(src.pattern),
            "version": version, "model_uri": uri, f"{src.split}_vaf": vaf}


@dataclass
class TrainingRun:
    """What ``training_run`` yields: pass ``logger`` to ``train(..., logger=...)``."""

    record: RunRecord
    logger: Any = False
    tracker: Tracker | None = None

    def log_result(self, result: dict | None) -> None:
        """Numeric scalars of train()'s result dict as metrics of the run (best_val_loss, best_epoch,
        samples_per_s, ...). ``train_loss`` / ``val_loss`` / ``epoch`` are left out: the logger already
        holds their per-epoch history."""
        if self.tracker is None or not result:
            return
        nums = {str(k): float(v) for k, v in flatten(result).items()
                if k not in PER_EPOCH and isinstance(v, (int, float)) and not isinstance(v, bool)
                and math.isfinite(float(v))}
        if nums:
            self.tracker.log_metrics(self.record.run_id, nums)


@contextlib.contextmanager
def training_run(pattern: str, params_path: str | os.PathLike = "params.yaml", overrides: list[str] | None = None,
                 out_dir: str | os.PathLike | None = None, windows_dir: str | os.PathLike = "data/windows",
                 cfg: TrackingConfig | None = None) -> Iterator[TrainingRun]:
    """Around the training of one variant (stage ``train@<pattern>``).

    Before training: checks the store (fast error if a server is down), gets/creates the parent run,
    creates the child run and logs the params. After a successful block: writes
    ``<out_dir>/mlflow_run.json`` (also when tracking is disabled: ``{"enabled": false}``, so that
    the DVC output always exists). On an exception the child run is marked FAILED."""
    params = read_params(params_path, overrides)
    cfg = cfg or load_config(params)
    out_dir = Path(out_dir) if out_dir is not None else Path("models") / pattern
    if not cfg.enabled:
        handle = TrainingRun(RunRecord(enabled=False, pattern=pattern))
        yield handle
        handle.record.write(out_dir / RUN_FILE)
        return
    tracker = Tracker.open(cfg)
    data = data_hash(windows_dir)
    tags = pipeline_tags(params, data)
    key = tags[TAG_KEY]
    parent = tracker.get_or_create_parent(key, tags)
    child = tracker.start_child_run(pattern, parent, flatten(params))
    record = RunRecord(enabled=True, run_id=child, parent_run_id=parent, tracking_uri=tracker.uri,
                       experiment_id=tracker.experiment_id, experiment=tracker.experiment, pattern=pattern,
                       pipeline_key=key, data_source=tags[TAG_DATA_SOURCE])
    handle = TrainingRun(record, lightning_logger(record), tracker)
    print(f"mlflow: run {child} (parent {parent}) in {tracker.uri}")
    try:
        yield handle
    except BaseException as e:
        with contextlib.suppress(Exception):
            tracker.finish_run(child, "KILLED" if isinstance(e, KeyboardInterrupt) else "FAILED")
        raise
    record.write(out_dir / RUN_FILE)


def log_evaluation_stage(record_path: str | os.PathLike, metrics: dict, artifacts: Iterable[str | os.PathLike],
                         model, params_path: str | os.PathLike = "params.yaml",
                         overrides: list[str] | None = None) -> dict | None:
    """For stage ``evaluate@<pattern>``: log into the run named by ``models/<pattern>/mlflow_run.json``.
    Returns log_evaluation's dict, or None when tracking is off (in params.yaml or at training)."""
    params = read_params(params_path, overrides)
    cfg = load_config(params)
    if not cfg.enabled:  # no run record needed when nothing is logged
        print("mlflow: tracking disabled (tracking.enabled: false); nothing logged")
        return None
    record = RunRecord.read(record_path)
    if not record.enabled:
        print(f"mlflow: tracking disabled when the model was trained ({record_path}); nothing logged")
        return None
    tracker = Tracker.open(TrackingConfig(enabled=True, uri=record.tracking_uri or "",
                                          experiment=record.experiment or cfg.experiment),
                           uri=record.tracking_uri or None)
    try:
        with_retry(tracker.client.get_run, record.run_id)
    except Exception as e:  # noqa: BLE001
        raise TrackingError(f"{record_path}: run {record.run_id} is not in {tracker.uri} ({type(e).__name__}); "
                            f"retrain to log a new run (dvc repro -f train@{record.pattern}) or set "
                            "tracking.enabled=false") from None
    if metrics.get("pattern") not in (None, record.pattern):
        raise DataError(record_path, "pattern", f"the run record is for {record.pattern}, the metrics for "
                                                f"{metrics.get('pattern')} (stale models/ folder? rerun dvc repro)")
    source = str((params.get("download") or {}).get("source", record.data_source or "unknown"))
    tilt = float((params.get("synthesize") or {}).get("tilt_deg", 20.0))
    res = log_evaluation(tracker, record.run_id, metrics, artifacts, model,
                         ModelSource(record.pattern or metrics.get("pattern"), source, tilt_deg=tilt))
    print(f"mlflow: logged run {record.run_id}; {res['registered_model']} version {res['version']}")
    return res
