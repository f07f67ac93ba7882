"""The ``promote`` stage's work: move the aliases of every pattern's model, then close the pipeline's
parent runs (the promotion table as their artifact). The alias rules are in ``registry``."""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path

from ..io import write_json
from ..uris import redact
from . import registry
from .promotion_table import format_table
from .runs import RUN_FILE, RunRecord, Tracker
from .store import TrackingConfig, TrackingError, require_existing_store, resolve_uri, with_retry


def _records(models_dir: Path, patterns: list[str]) -> list[RunRecord]:
    """The run records of the patterns' trained models (tracking enabled ones only)."""
    out = []
    for name in patterns:
        path = Path(models_dir) / name / RUN_FILE
        if path.is_file():
            rec = RunRecord.read(path)
            if rec.enabled and rec.run_id:
                out.append(rec)
    return out


def promotion_store(cfg: TrackingConfig, records: list[RunRecord], models_dir: Path) -> str:
    """The store to promote in: the configured one ($MLFLOW_TRACKING_URI, tracking.uri, the default), which
    must be the one the run records were logged into (a models/ folder of another checkout or store would
    otherwise have promote write there, or create an empty store at its path)."""
    uri = resolve_uri(cfg)
    logged = sorted({r.tracking_uri for r in records if r.tracking_uri} - {uri})
    if logged:
        raise TrackingError(
            f"{models_dir}: the models' run records were logged into {redact(logged[0])}, but the "
            f"configured store is {redact(uri)}: promote in the store they were evaluated in (set "
            "MLFLOW_TRACKING_URI or tracking.uri to it), or retrain into this one (dvc repro -f train)"
        )
    return uri


def close_parents(tracker: Tracker, records: list[RunRecord], table: str, summary: dict) -> list[str]:
    """Every RUNNING parent of ``records`` gets the promotion table and is marked FINISHED."""
    finished = []
    for pid in sorted({r.parent_run_id for r in records if r.parent_run_id}):
        try:
            run_info = with_retry(tracker.client.get_run, pid).info
        except Exception as e:  # noqa: BLE001 - a parent from another store: report, do not fail
            print(f"promote: parent run {pid} not found in the store ({type(e).__name__}); skipped")
            continue
        if run_info.status != "RUNNING":
            continue
        with tempfile.TemporaryDirectory() as tmp:
            (Path(tmp) / "promotion.txt").write_text(table + "\n")
            write_json(Path(tmp) / "promotion.json", summary)
            tracker.log_artifacts(pid, [Path(tmp) / "promotion.txt", Path(tmp) / "promotion.json"], "promotion")
        tracker.write(tracker.client.set_tag, pid, "libeamsnet.promoted", "true")
        tracker.finish_run(pid, "FINISHED")
        finished.append(pid)
    return finished


def promote_stage(
    cfg: TrackingConfig,
    patterns: list[str],
    data_source: str,
    models_dir: Path,
    split: str = "test",
    guard: registry.PromoteConfig | None = None,
) -> dict:
    """Promote, print the table, close the parents; -> the summary written to metrics/promotion.json."""
    summary = {"enabled": cfg.enabled, "data_source": data_source, "split": split, "patterns": {}}
    if not cfg.enabled:
        print("promote: tracking disabled (tracking.enabled: false); nothing promoted")
        return summary
    records = _records(models_dir, patterns)
    uri = promotion_store(cfg, records, models_dir)
    require_existing_store(uri, "promote")
    tracker = Tracker.open(cfg, uri=uri)
    try:
        rows = registry.promote(patterns, data_source, tracker.client, split=split, cfg=guard)
    except BaseException:  # the pipeline's parent runs must not stay RUNNING whatever happens
        for pid in sorted({r.parent_run_id for r in records if r.parent_run_id}):
            with contextlib.suppress(Exception):
                tracker.finish_run(pid, "FAILED", only_if_running=True)
        raise
    table = format_table(rows)
    print(f"promote: data source {data_source!r}, split {split}\n{table}")
    for r in rows:
        d = r.as_dict()
        for k in ("champion_version", "candidate_version", "previous_champion"):
            d[k] = int(d[k]) if d[k] is not None else None
        for v, reason in r.blocked.items():
            print(f"promote: {r.pattern} v{v} not eligible: {reason}")
        if r.note:
            print(f"promote: {r.pattern}: {r.note}")
        if r.champion_version is not None:  # which learner serves (the versions' tag family, stage families)
            mv = with_retry(tracker.client.get_model_version, r.registered_model, str(r.champion_version))
            d["champion_family"] = mv.tags.get("family", "libeamsnet")
        summary["patterns"][r.pattern] = d
    summary["parents_finished"] = close_parents(tracker, records, table, summary)
    return summary
