"""How much of issue #11's table is the training seed: the default recipe trained and evaluated with
several ``train.seed`` values on the pipeline's windows, the #11 ratios per seed and pattern.

    python research/recipe/seed_spread.py [--seed 0 --seed 1 --seed 2] [--windows data/windows] [--params params.yaml]
                                [--set model.stats_log=true ...] [--keep DIR] [--real]
                                [--out research/recipe/results/seed_spread.json]

Per seed, in fresh processes and a temporary folder: ``pipelines/train.py`` and ``pipelines/evaluate.py``
with ``--set train.seed=<seed> --set tracking.enabled=false`` (nothing logged, nothing registered; the
references — MMSE, linear, LS-4 — do not depend on the seed). Written per seed and pattern: the test
RMSE of the network, its ratio to the ``linear`` reference, to ``linear_trainval`` (the same ridge
refitted on train + val: like for like with the default recipe's refitted networks) and to MMSE, the
IMU-ablation gap; under ``ensemble`` the same for the seeds' networks averaged (their mean velocity per
window); and per
seed the number of the seven observable patterns that meet each of #11's marks (≤ 0.90 x linear,
≤ 0.85 x MMSE, gap ≥ 1.15; with ``--real``, the real-data marks instead: ≤ 0.85 x MMSE and gap ≥ 1.15
on missing-1-3, missing-2-4 and the four three-missing patterns, ≤ MMSE on the four others). Without
``--set``, seed 0 is the pipeline's own (params.yaml): its row should equal metrics/eval of the last
``dvc repro`` on the same machine (README, "Run to run").
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from libeamsnet.io import write_json
from libeamsnet.physics.metrics import speed_metrics

ROOT = Path(__file__).resolve().parents[2]
OBSERVABLE = [
    "missing-1-2",
    "missing-1-3",
    "missing-1-4",
    "missing-2-3",
    "missing-3-4",
    "missing-1-2-3",
    "missing-1-3-4",
]
FORE_AFT = ["missing-2-4", "missing-1-2-4", "missing-2-3-4"]


REAL_SIX = ["missing-1-3", "missing-2-4", "missing-1-2-3", "missing-1-2-4", "missing-1-3-4", "missing-2-3-4"]


def run_seed(seed: int, windows: Path, params: Path, tmp: Path, extra: list[str] = ()) -> dict:
    sets = [
        "--params",
        str(params),
        "--set",
        f"train.seed={seed}",
        "--set",
        "tracking.enabled=false",
        "--set",
        "train.progress_bar=false",
        *[x for kv in extra for x in ("--set", kv)],
    ]
    d = tmp / f"seed{seed}"
    steps = [
        [
            sys.executable,
            "pipelines/train.py",
            "--windows",
            str(windows),
            "--out",
            str(d / "models"),
            "--metrics",
            str(d / "train.json"),
            *sets,
        ],
        [
            sys.executable,
            "pipelines/evaluate.py",
            "--windows",
            str(windows),
            "--models",
            str(d / "models"),
            "--out",
            str(d / "eval"),
            "--plots",
            str(d / "plots"),
            "--estimates",
            str(d / "est"),
            *sets,
        ],
    ]
    for cmd in steps:
        r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        if r.returncode != 0:
            sys.exit(f"seed {seed}: {' '.join(cmd[1:3])} failed:\n{r.stderr[-3000:]}")
    out = {}
    for p in OBSERVABLE + FORE_AFT:
        t = json.loads((d / "eval" / p / "metrics.json").read_text())["test"]
        m = t["model"]["rmse"]
        out[p] = {
            "rmse": m,
            "over_linear": m / t["linear"]["rmse"],
            "over_linear_trainval": m / t["linear_trainval"]["rmse"],
            "over_mmse": m / t["mmse"]["rmse"],
            "imu_gap": t["imu_ablation"]["rmse"] / m,
        }
    return out


def ensemble(folder: Path, seeds: list[int]) -> dict:
    """The seeds' networks as one ensemble: per pattern the test RMSE of their mean velocity (each seed's
    est/<pattern>.npz from the evaluate stage) and its ratios, and the mean of the members' RMSEs."""
    out = {}
    for p in OBSERVABLE + FORE_AFT:
        est = [np.load(folder / f"seed{s}" / "est" / f"{p}.npz") for s in seeds]
        v = est[0]["v_ref"]
        rmse = speed_metrics(v, np.mean([e["v_model"] for e in est], axis=0))["rmse"]
        out[p] = {
            "rmse": rmse,
            "over_linear": rmse / speed_metrics(v, est[0]["v_linear"])["rmse"],
            "over_linear_trainval": rmse / speed_metrics(v, est[0]["v_linear_trainval"])["rmse"],
            "over_mmse": rmse / speed_metrics(v, est[0]["v_mmse"])["rmse"],
            "members_mean_rmse": float(np.mean([speed_metrics(v, e["v_model"])["rmse"] for e in est])),
        }
    return out


def marks(rows: dict, real: bool = False) -> dict:
    if real:
        six, rest = [rows[p] for p in REAL_SIX], [r for p, r in rows.items() if p not in REAL_SIX]
        return {
            "six_mmse_0.85": sum(r["over_mmse"] <= 0.85 for r in six),
            "six_gap_1.15": sum(r["imu_gap"] >= 1.15 for r in six),
            "others_le_mmse": sum(r["over_mmse"] <= 1.0 for r in rest),
        }
    obs = [rows[p] for p in OBSERVABLE]
    return {
        "linear_0.90": sum(r["over_linear"] <= 0.90 for r in obs),
        "linear_trainval_0.90": sum(r["over_linear_trainval"] <= 0.90 for r in obs),
        "mmse_0.85": sum(r["over_mmse"] <= 0.85 for r in obs),
        "gap_1.15": sum(r["imu_gap"] >= 1.15 for r in obs),
        "fore_aft_le_mmse": sum(rows[p]["over_mmse"] <= 1.0 for p in FORE_AFT),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, action="append", default=None)
    ap.add_argument("--windows", default="data/windows")
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="params override for every seed's train and evaluate (e.g. model.stats_log=true)",
    )
    ap.add_argument(
        "--keep",
        default=None,
        metavar="DIR",
        help="keep each seed's models and metrics in DIR/seed<N> (research/recipe/val_compare.py reads them)",
    )
    ap.add_argument("--real", action="store_true", help="report the real-data (A-KIT) marks of #11")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "seed_spread.json"))
    a = ap.parse_args()
    seeds = a.seed or [0, 1, 2]
    windows = Path(a.windows).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(a.keep).resolve() if a.keep else Path(tmp)
        per_seed = {}
        for s in seeds:
            per_seed[str(s)] = run_seed(s, windows, Path(a.params).resolve(), folder, a.set)
            print(f"seed {s}: {marks(per_seed[str(s)], a.real)}", flush=True)
        ens = ensemble(folder, seeds)
    print(
        "the seeds' mean velocity, per pattern: "
        + ", ".join(f"{p[8:]} {e['over_linear']:.3f}" for p, e in ens.items())
        + " x linear"
    )
    spread = {
        p: {
            k: [per_seed[str(s)][p][k] for s in seeds]
            for k in ("over_linear", "over_linear_trainval", "over_mmse", "imu_gap")
        }
        for p in OBSERVABLE + FORE_AFT
    }
    summary = {
        p: {k: {"min": min(v), "median": statistics.median(v), "max": max(v)} for k, v in d.items()}
        for p, d in spread.items()
    }
    result = {
        "command": " ".join(["python", "research/recipe/seed_spread.py", *sys.argv[1:]]),
        "seeds": seeds,
        "marks_per_seed": {s: marks(r, a.real) for s, r in per_seed.items()},
        "summary": summary,
        "per_seed": per_seed,
        "ensemble": ens,
    }
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, result)  # temp file, then rename
    for p, d in summary.items():
        print(
            f"{p:14s} x linear {d['over_linear']['min']:.3f}-{d['over_linear']['max']:.3f}  "
            f"x linear (train + val) {d['over_linear_trainval']['min']:.3f}-{d['over_linear_trainval']['max']:.3f}  "
            f"x MMSE {d['over_mmse']['min']:.3f}-{d['over_mmse']['max']:.3f}  gap {d['imu_gap']['min']:.2f}-{d['imu_gap']['max']:.2f}"
        )
    print(f"({out})")


if __name__ == "__main__":
    main()
