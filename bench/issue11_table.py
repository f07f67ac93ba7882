"""Issue #11's results table (README, docs/training.md) from a pipeline run's metrics files.

    python bench/issue11_table.py [--eval metrics/eval] [--train metrics/train.json] [--real]

Per pattern, test split: LiBeamsNet's speed RMSE [m/s], the linear, MMSE, IMU-ablation and LS-4 rows, the
ratios #11 judges (with its marks: ✓ met, ✗ missed, — no target), the dead fraction of the last hidden
layer and the best epoch; with a ``linear_trainval`` row in the metrics (a refitted network, the default
recipe) also the ratio to it, like for like (#11 judges the train-only ``linear``). ``--real``: the A-KIT marks (≤ 0.85 x MMSE and gap ≥ 1.15 on missing-1-3,
missing-2-4 and the three-missing patterns, ≤ MMSE on the others) instead of the simulated ones.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from libeamsnet.patterns import PATTERN_NAMES

FORE_AFT = ("missing-2-4", "missing-1-2-4", "missing-2-3-4")  # no remaining beam sees the forward speed
REAL_SIX = ("missing-1-3", "missing-2-4", "missing-1-2-3", "missing-1-2-4", "missing-1-3-4", "missing-2-3-4")
HEADER = (
    "| Pattern | LiBeamsNet | Linear (ridge) | MMSE | IMU ablation | LS 4 beams | / linear | / MMSE | "
    "ablation gap | dead last layer | best epoch |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
)
TV = " / linear (train + val) |"  # the like-for-like column, inserted after "/ linear"


def mark(value: float, limit: float | None, below: bool = True) -> str:
    if limit is None:
        return "—"
    return "✓" if (value <= limit if below else value >= limit) else "✗"


def dead(fraction: float | None) -> str:
    return "n/a" if fraction is None else f"{fraction:.2f}"  # None: no ReLU layer (e.g. GELU)


def limits(pattern: str, real: bool) -> tuple:
    """(linear, MMSE, gap) limits of #11 for one pattern; None: no target."""
    if real:
        return (None, 0.85, 1.15) if pattern in REAL_SIX else (None, 1.0, None)
    return (None, 1.0, None) if pattern in FORE_AFT else (0.90, 0.85, 1.15)


def row(pattern: str, test: dict, train: dict, real: bool, like_for_like: bool = False) -> str:
    m = test["model"]["rmse"]
    lin, mmse, abl = test["linear"]["rmse"], test["mmse"]["rmse"], test["imu_ablation"]["rmse"]
    lim_lin, lim_mmse, lim_gap = limits(pattern, real)
    tv = [f"{m / test['linear_trainval']['rmse']:.3f}"] if like_for_like else []
    cells = [
        f"{m:.4f}",
        f"{lin:.4f}",
        f"{mmse:.4f}",
        f"{abl:.4f}",
        f"{test['ls4']['rmse']:.4f}",
        f"{m / lin:.3f} {mark(m / lin, lim_lin)}",
        *tv,
        f"{m / mmse:.3f} {mark(m / mmse, lim_mmse)}",
        f"{abl / m:.2f} {mark(abl / m, lim_gap, below=False)}",
        dead(train.get("dead_fraction_last_layer")),
        f"{train['best_epoch']} of {train['epochs_run']}",
    ]
    return f"| {pattern} | " + " | ".join(cells) + " |"


def table(eval_dir: Path, train_json: Path, real: bool) -> str:
    train = json.loads(train_json.read_text())
    tests = {p: json.loads((eval_dir / p / "metrics.json").read_text())["test"] for p in PATTERN_NAMES}
    tv = all("linear_trainval" in t for t in tests.values())
    rows = [row(p, tests[p], train[p], real, tv) for p in PATTERN_NAMES]
    header = HEADER
    if tv:
        head, rule = HEADER.split("\n")
        header = head.replace(" / linear |", " / linear |" + TV) + "\n" + rule + "---:|"
    return "\n".join([header, *rows])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--eval", default="metrics/eval", help="the evaluate stage's metrics folder")
    ap.add_argument("--train", default="metrics/train.json", help="the train stage's metrics file")
    ap.add_argument("--real", action="store_true", help="the A-KIT marks of #11")
    a = ap.parse_args()
    print(table(Path(a.eval), Path(a.train), a.real))


if __name__ == "__main__":
    main()
