"""DVC stage `promote`: move the registry aliases champion / challenger of every variant's model.

For each pattern in params.yaml, among the versions of registered model libeamsnet-<pattern> evaluated on
the current data source (download.source) and split, the highest test VAF holds `champion` and
`champion-<source>`; a newer version that is not better gets `challenger`; ties keep the incumbent;
versions of other data sources are never compared (docs/mlflow.md). Then the pipeline's parent runs
(from models/<pattern>/mlflow_run.json) get the table as an artifact and are marked FINISHED.
Writes <out> (DVC metrics, keyed by pattern) and prints the table. Idempotent.
Usage: python pipelines/promote.py [--params params.yaml] [--set k=v] [--models models]
       [--out metrics/promotion.json] [--split test]      (or: libeamsnet promote ...)
"""

import sys
import tempfile
from pathlib import Path

from libeamsnet.cli import base_parser, run
from libeamsnet.config import read_params
from libeamsnet.io import write_json
from libeamsnet.patterns import PATTERN_NAMES, get_pattern


def main(argv=None):
    p = base_parser(__doc__.splitlines()[0])
    p.add_argument("--models", default="models", help="folder with <pattern>/mlflow_run.json (default models)")
    p.add_argument("--out", default="metrics/promotion.json", help="output JSON (default metrics/promotion.json)")
    p.add_argument("--split", default="test", help="the split whose VAF ranks the versions (default test)")
    a = p.parse_args(argv)
    params = read_params(a.params, a.overrides)
    patterns = [get_pattern(n).name for n in (params.get("patterns") or PATTERN_NAMES)]
    source = str((params.get("download") or {}).get("source", "simulated"))

    from libeamsnet import registry, tracking  # lazy: mlflow only once the params are known to be valid

    cfg = tracking.load_config(params)
    summary = {"enabled": cfg.enabled, "data_source": source, "split": a.split, "patterns": {}}
    if not cfg.enabled:
        print("promote: tracking disabled (tracking.enabled: false); nothing promoted")
        write_json(a.out, summary)
        return summary

    records = []
    for name in patterns:
        path = Path(a.models) / name / tracking.RUN_FILE
        if path.is_file():
            rec = tracking.RunRecord.read(path)
            if rec.enabled and rec.run_id:
                records.append(rec)
    uri = next((r.tracking_uri for r in records if r.tracking_uri), None)
    tracker = tracking.Tracker.open(cfg, uri=uri)
    rows = registry.promote(patterns, source, tracker.client, split=a.split)
    table = registry.format_table(rows)
    print(f"promote: {tracker.uri}, data source {source!r}, split {a.split}\n{table}")
    summary["tracking_uri"] = tracker.uri
    for r in rows:
        d = r.as_dict()
        for k in ("champion_version", "candidate_version", "previous_champion"):
            d[k] = int(d[k]) if d[k] is not None else None
        summary["patterns"][r.pattern] = d

    parents = sorted({r.parent_run_id for r in records if r.parent_run_id})
    finished = []
    for pid in parents:
        try:
            run_info = tracking.with_retry(tracker.client.get_run, pid).info
        except Exception as e:  # noqa: BLE001 - a parent from another store: report, do not fail
            print(f"promote: parent run {pid} not found in {tracker.uri} ({type(e).__name__}); skipped")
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
    summary["parents_finished"] = finished
    write_json(a.out, summary)
    return summary


if __name__ == "__main__":
    sys.exit(run(main))
