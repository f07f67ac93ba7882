"""Diagnostic for #11 (docs/training.md, "Coverage"): is the day shift a matter of what the training
days cover? The test split is never read.

The validation day has three missions (6: slow, 7, 8). Four window sets, all judged on mission 8
(held out; never trained on, never used for early stopping); the first two early-stop on mission 6:

* ``base``: the pipeline's training days as training split;
* ``plus``: the same plus mission 7 (a slower regime than any training day);
* ``val67`` and ``val67_refit``: the training days, early stopping on missions 6 and 7, without and
  with ``train.refit_skip`` (the skip path refitted on train + those two missions after training): the
  pipeline's refit, judged on a mission it never saw.

The first three sets run with ``train.refit_skip=false`` (the default recipe's refit since 2026-12-23;
they were measured before it, when that was the default). The evaluation's ``linear_trainval`` of each
set is the ridge refitted on its train + val (the like-for-like reference of ``val67_refit``).

Each is trained and evaluated over three seeds (``research/recipe/seed_spread.py``: the pipeline's train and
evaluate stages, tracking off; the ``linear`` reference is fitted on the same training split as the
network, so the ratio to it stays a like-for-like comparison). First, without training, the ridge
reference alone: fitted on the training days, and on them plus the two other validation missions,
each validation mission held out in turn.

Usage: python research/recipe/coverage_split.py [--windows data/windows] [--params params.yaml] [--work /tmp/coverage]
       [--sets base,plus,val67,val67_refit] [--seeds 0,1,2] [--out research/recipe/results/coverage_split.json]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from libeamsnet.config import load_section
from libeamsnet.data.windows import load_windows
from libeamsnet.evaluation.linear import fit_ridge_reference
from libeamsnet.io import save_npz, write_json
from libeamsnet.patterns import PATTERN_NAMES, get_pattern
from libeamsnet.physics.beams import beam_matrix
from libeamsnet.physics.metrics import speed_metrics

ROOT = Path(__file__).resolve().parents[2]
KEYS = ("acc", "gyro", "v", "beams_ref", "beams_meas", "time", "mission")
EARLY_STOP, EVAL, ADDED = 6, 8, 7  # validation missions: early stopping, the held-out judge, the one added


def subset(d: dict, missions) -> dict:
    keep = np.isin(d["mission"], list(missions))
    return {k: v[keep] for k, v in d.items()}


def joined(a: dict, b: dict) -> dict:
    return {k: np.concatenate([a[k], b[k]]) for k in a}


def mean_speed(d: dict) -> float:
    return float(np.linalg.norm(d["v"], axis=1).mean())


def ridge_probe(train: dict, val: dict, tilt_deg: float) -> dict:
    """Per held-out validation mission: the ridge reference's RMSE fitted on the training days (alpha
    chosen on the other two missions) and refitted with those two missions added (the same alpha)."""
    H = beam_matrix(tilt_deg)
    out = {}
    for hold in np.unique(val["mission"]).tolist():
        rest, judge = subset(val, set(np.unique(val["mission"]).tolist()) - {hold}), subset(val, [hold])
        more = joined(train, rest)
        row = {"speed_mps": mean_speed(judge)}
        for name in PATTERN_NAMES:
            p = get_pattern(name)
            ref = fit_ridge_reference(p, train, rest, H)
            refit = fit_ridge_reference(p, more, rest, H, alphas=(ref.alpha,))
            rmse = [speed_metrics(judge["v"].astype(float), r.velocity(judge, H))["rmse"] for r in (ref, refit)]
            row[name] = {"train_days": rmse[0], "plus_two_missions": rmse[1], "ratio": rmse[1] / rmse[0]}
        out[str(hold)] = row
    return out


def write_set(folder: Path, splits: dict, norm: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name, d in splits.items():
        save_npz(folder / f"{name}.npz", **d)
    shutil.copy(norm, folder / "norm.json")  # the training days' normalisation, as the pipeline's


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", default="data/windows")
    ap.add_argument("--params", default="params.yaml", help="the window length, the beam tilt and the recipe")
    ap.add_argument("--work", default="/tmp/coverage", help="where the two window sets and their runs go")
    ap.add_argument(
        "--sets",
        default="base,plus,val67,val67_refit",
        help="which window sets to train (the others are kept from --out)",
    )
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "coverage_split.json"))
    ap.add_argument("--seeds", default="0,1,2", help="train.seed values of each set (seed_spread.py's default)")
    a = ap.parse_args()
    src, work = Path(a.windows), Path(a.work)
    length = load_section("window", a.params).length
    train, val = (load_windows(src / f"{s}.npz", length, KEYS) for s in ("train", "val"))
    result = {
        "command": " ".join(["python", "research/recipe/coverage_split.py", *sys.argv[1:]]),
        "ridge_probe": ridge_probe(train, val, load_section("synthesize", a.params).tilt_deg),
        "sets": {},
    }
    old = json.loads(Path(a.out).read_text()) if Path(a.out).is_file() else {}
    result["sets"] = old.get("sets", {})
    stop_6, stop_67 = subset(val, [EARLY_STOP]), subset(val, [EARLY_STOP, ADDED])
    plain = [
        "--set",
        "train.refit_skip=false",
    ]  # the default recipe refits since 2026-12-23: these sets measure without
    sets = {
        "base": (train, stop_6, plain),
        "plus": (joined(train, subset(val, [ADDED])), stop_6, plain),
        "val67": (train, stop_67, plain),
        "val67_refit": (train, stop_67, ["--set", "train.refit_skip=true"]),
    }
    for name in a.sets.split(","):
        tr, stop, extra = sets[name]
        folder = work / name
        write_set(folder, {"train": tr, "val": stop, "test": subset(val, [EVAL])}, src / "norm.json")
        out = work / f"{name}.json"
        subprocess.run(
            [
                sys.executable,
                "research/recipe/seed_spread.py",
                "--windows",
                str(folder),
                "--params",
                str(Path(a.params).resolve()),
                "--out",
                str(out),
                *[x for seed in a.seeds.split(",") for x in ("--seed", seed)],
                *extra,
            ],
            cwd=ROOT,
            check=True,
        )
        spread = json.loads(out.read_text())
        result["sets"][name] = {
            "n_train": len(tr["v"]),
            "train_speed_mps": mean_speed(tr),
            "settings": extra[1::2],
            "per_seed": spread["per_seed"],
            "marks_per_seed": spread["marks_per_seed"],
        }
        write_json(a.out, result)
    print(f"({a.out})")


if __name__ == "__main__":
    main()
