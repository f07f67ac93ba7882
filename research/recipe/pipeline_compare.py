"""Two pipeline runs side by side, test split: a base and a variant made by changing one setting.

Used for ``window.alignment: causal`` against the paper's ``forward`` (with ``forward`` a network's window
is the IMU second after its ping, so in the outage benchmark libeamsnet, hybrid and auto look 1 s ahead
of the causal filter) and for ``window.gravity: remove``:

    git clone . /tmp/causal && cd /tmp/causal && sed -i 's/^  alignment: forward /  alignment: causal  /' params.yaml
    dvc repro && cd - && python research/recipe/pipeline_compare.py --base . --variant /tmp/causal --out research/recipe/results/alignment_causal.json

Per pattern: the evaluate stage's test RMSE of both and their ratio, and #11's simulated marks of the
variant (``--real``: the A-KIT marks); per outage method: the ratio variant / base over the test cells
(pattern x duration), and for both runs how many cells >= 30 s the hybrid is <= ekf and auto's count
within 5 % of the best single method.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from libeamsnet.io import write_json

FORE_AFT = ("missing-2-4", "missing-1-2-4", "missing-2-3-4")
REAL_SIX = ("missing-1-3", "missing-2-4", "missing-1-2-3", "missing-1-2-4", "missing-1-3-4", "missing-2-3-4")
SINGLE = ("ekf", "hybrid", "history", "libeamsnet")


def load(root: str, rel: str) -> dict:
    return json.loads((Path(root) / rel).read_text())


def cells(summary: dict, method: str):
    for p, by_d in summary.get(method, {}).items():
        for d, m in by_d.items():
            if p != "none" and isinstance(m, dict) and m.get("rmse") is not None:
                yield p, d, m["rmse"]


def outage_counts(s: dict) -> dict:
    hyb = [(r, s["ekf"][p][d]["rmse"]) for p, d, r in cells(s, "hybrid") if int(d) >= 30]
    auto = [
        (r, min(s[m][p][d]["rmse"] for m in SINGLE if s.get(m, {}).get(p, {}).get(d, {}).get("rmse")))
        for p, d, r in cells(s, "auto")
    ]
    return {
        "hybrid_le_ekf_30s_up": f"{sum(h <= e for h, e in hyb)} of {len(hyb)}",
        "auto_within_5pct": f"{sum(a <= 1.05 * b for a, b in auto)} of {len(auto)}",
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default=".")
    ap.add_argument("--variant", required=True)
    ap.add_argument("--real", action="store_true", help="the A-KIT marks of #11 instead of the simulated ones")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    ef, ec = load(a.base, "metrics/eval_test.json"), load(a.variant, "metrics/eval_test.json")
    evals = {}
    for p, m in ef.items():
        if isinstance(m, dict) and "rmse" in m:
            c = ec[p]
            gap = c["imu_ablation_gap"] >= 1.15
            if a.real:
                ok = c["rmse"] <= 0.85 * c["mmse_rmse"] and gap if p in REAL_SIX else c["rmse"] <= c["mmse_rmse"]
            else:
                ok = (
                    c["rmse"] <= c["mmse_rmse"]
                    if p in FORE_AFT
                    else c["rmse"] <= 0.9 * c["linear_rmse"] and c["rmse"] <= 0.85 * c["mmse_rmse"] and gap
                )
            evals[p] = {
                "base": round(m["rmse"], 4),
                "variant": round(c["rmse"], 4),
                "ratio": round(c["rmse"] / m["rmse"], 3),
                "variant_over_linear": round(c["rmse"] / c["linear_rmse"], 3),
                "variant_over_mmse": round(c["rmse"] / c["mmse_rmse"], 3),
                "variant_gap": round(c["imu_ablation_gap"], 2),
                "variant_meets_11": bool(ok),
            }
    sf, sc = load(a.base, "metrics/outage/summary.json"), load(a.variant, "metrics/outage/summary.json")
    outage = {}
    for method in ("ekf", "ins", "mmse", "libeamsnet", "hybrid", "history", "auto"):
        r = np.array([sc[method][p][d]["rmse"] / x for p, d, x in cells(sf, method)])
        outage[method] = {
            "cells": len(r),
            "min": round(float(r.min()), 3),
            "median": round(float(np.median(r)), 3),
            "max": round(float(r.max()), 3),
        }
    out = {
        "base": str(a.base),
        "variant": str(a.variant),
        "eval_test": evals,
        "outage_variant_over_base": outage,
        "outage_counts": {"base": outage_counts(sf), "variant": outage_counts(sc)},
    }
    print(json.dumps(out, indent=1))
    write_json(a.out, out)


if __name__ == "__main__":
    main()
