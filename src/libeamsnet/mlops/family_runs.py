"""The ``families`` stage in MLflow: a child run per pattern x family under the pipeline's parent run, its
model registered as a version of ``libeamsnet-<pattern>``, and the validation choice on every version.

A family's run holds its params, ``val_*`` / ``test_*`` metrics (the names ``evaluate`` gives the
network's), the per-iteration validation curve (``val_missing_rmse``, step = boosting round or ridge
strength index), its feature importances (``importances.json`` and a figure) and the windows as its dataset.
Its version carries the promotion tags (``test_vaf``, ``test_rmse``, ``test_mmse_rmse``) and, like the
network's version of the same pipeline run, ``family``, ``val_rmse``, ``val_choice`` (chosen | runner-up |
other) and ``choice_group`` (the parent run): promote competes only the chosen ones (registry).
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from pathlib import Path

from ..config import flatten
from . import family_flavor, registry
from .runs import RunRecord, Tracker, data_hash
from .store import store_lock, with_retry

CHOICE_TAGS = ("family", "val_rmse", "val_choice", "choice_group")


def run_metrics(scores: dict[str, dict]) -> dict[str, float]:
    """{split: score_fitted} -> flat MLflow metrics ``val_rmse``, ``test_vaf``, ``test_missing_beam_rmse``."""
    return {
        f"{split}_{k}": float(v)
        for split, block in scores.items()
        for k, v in block.items()
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    }


def _curve_and_figure(tracker: Tracker, run_id: str, fitted, folder: Path) -> None:
    from mlflow.entities import Metric

    ts = int(time.time() * 1000)
    items = [Metric("val_missing_rmse", float(v), ts, i) for i, v in enumerate(fitted.curve) if math.isfinite(v)]
    for i in range(0, len(items), 500):
        tracker.write(tracker.client.log_batch, run_id, metrics=items[i : i + 500])
    if not fitted.importances:
        return
    (folder / "importances.json").write_text(json.dumps(fitted.importances, indent=1) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    top = sorted(fitted.importances.items(), key=lambda kv: kv[1])[-20:]
    fig, ax = plt.subplots(figsize=(6, 0.25 * len(top) + 1))
    ax.barh([k for k, _ in top], [v for _, v in top])
    ax.set_xlabel("share of importance")
    ax.set_title(f"{fitted.family}, {fitted.pattern.name}: top features")
    fig.tight_layout()
    fig.savefig(folder / "importances.png", dpi=80)
    plt.close(fig)
    tracker.log_artifacts(run_id, [folder / "importances.json", folder / "importances.png"], "importances")


def log_family(
    tracker: Tracker, record: RunRecord, res, src, windows_dir: str | Path, serving, mmse_test_rmse: float | None
) -> str:
    """One family's child run and registered version (``res``: evaluation.families.FamilyResult, ``src``:
    publish.ModelSource, ``serving``: its
    family_flavor.FamilyServing); -> the version. A version registered before from the same run is kept."""
    fitted = res.fitted
    pattern = fitted.pattern.name
    run_id = tracker.start_child_run(
        pattern,
        record.parent_run_id,
        {**flatten({"family": fitted.family, fitted.family: fitted.params}), "fit_s": round(res.fit_s, 3)},
        tags={"libeamsnet.family": fitted.family},
        run_name=f"{pattern} {fitted.family}",
    )
    tracker.log_dataset(run_id, windows_dir, data_hash(windows_dir))
    tracker.log_metrics(run_id, run_metrics(res.scores))
    test = res.scores.get(src.split) or {}
    scores = {"test_vaf": test.get("vaf"), "test_rmse": test.get("rmse"), "test_mmse_rmse": mmse_test_rmse}
    with tempfile.TemporaryDirectory() as tmp:
        _curve_and_figure(tracker, run_id, fitted, Path(tmp))
    name = registry.model_name(pattern)
    existing = registry.find_version(tracker.client, name, run_id, src.data_source, src.split)
    if existing is None:
        tracker.write(registry.ensure_registered_model, tracker.client, name, pattern)
        with store_lock(tracker.uri), tracker.active_run(run_id):
            info = with_retry(family_flavor.log_model, serving, metadata={"data_source": src.data_source})
            mv = registry.register_version(
                run_id, info.model_uri, pattern, scores, src.data_source, src.split, client=tracker.client
            )
        version = str(mv.version)
    else:
        version = str(existing.version)
    tracker.finish_run(run_id, "FINISHED")
    return version


def tag_choice(tracker: Tracker, pattern: str, versions: dict[str, str], choice, group: str) -> None:
    """Every learner's version of this pipeline run gets its validation score and role."""
    name = registry.model_name(pattern)
    scores = dict(choice.ranking)
    for learner, version in versions.items():
        tags = {
            "family": learner,
            "val_rmse": repr(float(scores[learner])),
            "val_choice": choice.role(learner),
            "choice_group": group,
        }
        for k, v in tags.items():
            tracker.write(tracker.client.set_model_version_tag, name, version, k, v)


def network_version(tracker: Tracker, record: RunRecord, src) -> str | None:
    """The network's version registered by ``evaluate`` from its run (None: not registered)."""
    v = registry.find_version(
        tracker.client, registry.model_name(src.pattern), record.run_id, src.data_source, src.split
    )
    return str(v.version) if v is not None else None
