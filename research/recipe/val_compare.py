"""A variant of the windows or the recipe against the base, on the **validation** split only: the
quantities of docs/training.md's adoption rule, from two ``research/recipe/seed_spread.py --keep`` folders.

Per seed: the mean over the seven observable patterns of the validation speed RMSE over the *base's*
``linear`` reference (one denominator for both, so a variant that changes the IMU inputs is not judged
against its own linear fit), the same over MMSE, the fore/aft three's mean RMSE over MMSE, and the #11
marks each meets on validation (simulated: <= 0.90 x linear, <= 0.85 x MMSE and gap >= 1.15 on the
seven, fore/aft <= MMSE; ``--real``: <= 0.85 x MMSE and gap >= 1.15 on the six, <= MMSE on the four
others), with the marks the base meets and the variant breaks. The rule (docs/training.md, round 3):
adopt only if the seven's mean is lower under every seed and no seed breaks a mark the base meets.

Usage: python research/recipe/val_compare.py --base /tmp/ss_base --variant /tmp/ss_var [--real] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from libeamsnet.io import write_json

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


def val_metrics(folder: Path, seed: str, pattern: str) -> dict:
    m = json.loads((folder / seed / "eval" / pattern / "metrics.json").read_text())["val"]
    return {
        "rmse": m["model"]["rmse"],
        "linear": m["linear"]["rmse"],
        "mmse": m["mmse"]["rmse"],
        "gap": m["imu_ablation_gap"],
    }


def meets(p: str, m: dict, linear: float, real: bool) -> bool:
    if real:
        return m["rmse"] <= 0.85 * m["mmse"] and m["gap"] >= 1.15 if p in REAL_SIX else m["rmse"] <= m["mmse"]
    if p in FORE_AFT:
        return m["rmse"] <= m["mmse"]
    return m["rmse"] <= 0.9 * linear and m["rmse"] <= 0.85 * m["mmse"] and m["gap"] >= 1.15


def compare_seed(base: Path, var: Path, seed: str, real: bool) -> dict:
    b = {p: val_metrics(base, seed, p) for p in OBSERVABLE + FORE_AFT}
    v = {p: val_metrics(var, seed, p) for p in OBSERVABLE + FORE_AFT}
    mean = lambda d, ps, den: statistics.fmean(d[p]["rmse"] / den(p) for p in ps)  # noqa: E731
    met_b = [p for p in b if meets(p, b[p], b[p]["linear"], real)]
    met_v = [p for p in v if meets(p, v[p], b[p]["linear"], real)]
    return {
        "seven_over_base_linear": [round(mean(d, OBSERVABLE, lambda p: b[p]["linear"]), 3) for d in (b, v)],
        "seven_over_mmse": [round(mean(d, OBSERVABLE, lambda p: b[p]["mmse"]), 3) for d in (b, v)],
        "fore_aft_over_mmse": [round(mean(d, FORE_AFT, lambda p: b[p]["mmse"]), 3) for d in (b, v)],
        "marks_met": [len(met_b), len(met_v)],
        "broken": [p for p in met_b if p not in met_v],
        "rmse": {p: [round(b[p]["rmse"], 4), round(v[p]["rmse"], 4)] for p in b},
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True)
    ap.add_argument("--variant", required=True)
    ap.add_argument("--real", action="store_true")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    base, var = Path(a.base), Path(a.variant)
    seeds = sorted(d.name for d in base.iterdir() if d.is_dir() and (var / d.name).is_dir())
    out = {"split": "val", "pairs": "[base, variant]", **{s: compare_seed(base, var, s, a.real) for s in seeds}}
    lower = all(out[s]["seven_over_base_linear"][1] < out[s]["seven_over_base_linear"][0] for s in seeds)
    out["rule"] = {"seven_lower_every_seed": lower, "no_mark_broken": not any(out[s]["broken"] for s in seeds)}
    out["rule"]["adopt"] = lower and out["rule"]["no_mark_broken"]
    for s in seeds:
        print(
            s,
            {
                k: out[s][k]
                for k in ("seven_over_base_linear", "seven_over_mmse", "fore_aft_over_mmse", "marks_met", "broken")
            },
        )
    print("rule:", out["rule"])
    if a.out:
        write_json(a.out, out)


if __name__ == "__main__":
    main()
