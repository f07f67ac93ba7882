"""``window.gravity: remove`` against ``keep`` on A-KIT by leave-one-run-out over runs 1-7 only.

The option was found by reading the test runs (8, 9: research/akit/akit_attitude.py) and accepted on the single
validation run 7 (research/recipe/val_compare.py). This asks the training runs: each of runs 1-7 in turn is the
validation run, the other six train, the same pipeline stages as ``dvc repro`` run with ``--set`` (default
recipe, seed 0), and only the validation split is evaluated (``evaluate.splits: [val]``): runs 8 and 9 are
not scored. Per fold and option: each pattern's val speed RMSE over MMSE and the IMU ablation gap; per fold
the six patterns' (#11's A-KIT six) and the other four's mean ratio, and whether remove is lower; per
pattern the median ratio over the folds and in how many folds remove is lower.

Needs the A-KIT files served over HTTP (no network here):
  python -m http.server 8765 --bind 127.0.0.1 --directory ../shared/data/akit &
Usage: python research/akit/akit_gravity_cv.py [--url http://127.0.0.1:8765] [--work /tmp/akit_cv]
                                       [--runs 1,2,...,7] [--set KEY=VALUE ...]
                                       [--out research/akit/results/gravity_run_cv.json]
A quick look: ``--runs 1,2 --set train.epochs=1`` (two folds of one training run each).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

from libeamsnet.io import write_json

RUNS = [1, 2, 3, 4, 5, 6, 7]
SIX = ["missing-1-3", "missing-2-4", "missing-1-2-3", "missing-1-2-4", "missing-1-3-4", "missing-2-3-4"]
OTHERS = ["missing-1-2", "missing-1-4", "missing-2-3", "missing-3-4"]


def stage(name: str, sets: list[str], *args: str) -> None:
    cmd = [sys.executable, "-m", "libeamsnet.cli", name, *[x for s in sets for x in ("--set", s)], *args]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr[-3000:]}")


def fold(k: int, url: str, work: Path, runs: list[int], extra: list[str]) -> dict:
    d = work / f"val{k}"
    train = [r for r in runs if r != k]
    sets = [
        "download.source=akit",
        f"download.akit.base_url={url}",
        f"download.akit.train={train}",
        f"download.akit.val=[{k}]",
        f"download.cache_dir={work / 'cache'}",
        "download.progress=false",
        "tracking.enabled=false",
        "train.progress_bar=false",
        "evaluate.splits=[val]",
        "evaluate.plot_split=val",
        *extra,
    ]
    stage("download", sets, "--out", str(d / "raw"))
    stage("synthesize", sets, "--raw", str(d / "raw"), "--out", str(d / "beams"))
    out = {}
    for g in ("keep", "remove"):
        o, s = d / g, sets + [f"window.gravity={g}"]
        stage(
            "window",
            s,
            "--raw",
            str(d / "raw"),
            "--beams",
            str(d / "beams"),
            "--out",
            str(o / "windows"),
            "--summary",
            str(o / "window_summary.json"),
        )
        stage(
            "train", s, "--windows", str(o / "windows"), "--out", str(o / "models"), "--metrics", str(o / "train.json")
        )
        stage(
            "evaluate",
            s,
            "--windows",
            str(o / "windows"),
            "--models",
            str(o / "models"),
            "--out",
            str(o / "eval"),
            "--plots",
            str(o / "plots"),
            "--estimates",
            str(o / "est"),
        )
        rows = {}
        for p in SIX + OTHERS:
            m = json.loads((o / "eval" / p / "metrics.json").read_text())["val"]
            rows[p] = {
                "rmse": round(m["model"]["rmse"], 4),
                "x_mmse": round(m["model"]["rmse"] / m["mmse"]["rmse"], 3),
                "gap": round(m["imu_ablation_gap"], 3),
            }
        out[g] = {
            "patterns": rows,
            "six_mean_x_mmse": round(statistics.mean(rows[p]["x_mmse"] for p in SIX), 3),
            "others_mean_x_mmse": round(statistics.mean(rows[p]["x_mmse"] for p in OTHERS), 3),
            "six_le_0.85_mmse": sum(rows[p]["x_mmse"] <= 0.85 for p in SIX),
        }
        print(
            f"val run {k} {g}: six {out[g]['six_mean_x_mmse']} x MMSE ({out[g]['six_le_0.85_mmse']}/6 <= 0.85), "
            f"others {out[g]['others_mean_x_mmse']}",
            flush=True,
        )
    out["remove_lower_six"] = out["remove"]["six_mean_x_mmse"] < out["keep"]["six_mean_x_mmse"]
    out["remove_lower_others"] = out["remove"]["others_mean_x_mmse"] < out["keep"]["others_mean_x_mmse"]
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="http://127.0.0.1:8765")
    ap.add_argument("--work", default="/tmp/akit_cv")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "gravity_run_cv.json"))
    ap.add_argument("--runs", default=",".join(map(str, RUNS)), help="the runs of the folds (each is val once)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="extra params for every stage")
    a = ap.parse_args(argv)
    runs = [int(r) for r in a.runs.split(",")]
    folds = {f"val_run_{k}": fold(k, a.url, Path(a.work), runs, a.set) for k in runs}
    summary = {
        g: {
            "six_mean_x_mmse": [f[g]["six_mean_x_mmse"] for f in folds.values()],
            "others_mean_x_mmse": [f[g]["others_mean_x_mmse"] for f in folds.values()],
            "six_le_0.85_mmse": [f[g]["six_le_0.85_mmse"] for f in folds.values()],
        }
        for g in ("keep", "remove")
    }
    summary["per_pattern"] = {
        p: {
            "keep_median_x_mmse": statistics.median(f["keep"]["patterns"][p]["x_mmse"] for f in folds.values()),
            "remove_median_x_mmse": statistics.median(f["remove"]["patterns"][p]["x_mmse"] for f in folds.values()),
            "remove_lower_folds": sum(
                f["remove"]["patterns"][p]["x_mmse"] < f["keep"]["patterns"][p]["x_mmse"] for f in folds.values()
            ),
        }
        for p in SIX + OTHERS
    }
    summary["remove_lower_six_folds"] = sum(f["remove_lower_six"] for f in folds.values())
    summary["remove_lower_others_folds"] = sum(f["remove_lower_others"] for f in folds.values())
    write_json(
        a.out,
        {
            "command": " ".join(
                ["python", "research/akit/akit_gravity_cv.py", *(sys.argv[1:] if argv is None else argv)]
            ),
            "recipe": "default, seed 0",
            "splits": "train: runs 1-7 less the validation run; val: that run; runs 8-9 not scored",
            "summary": summary,
            "folds": folds,
        },
    )
    print(json.dumps(summary))
    print(f"-> {a.out}")


if __name__ == "__main__":
    main()
