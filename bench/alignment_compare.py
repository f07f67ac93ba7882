"""Forward against causal window alignment: the test metrics of two pipeline runs side by side.

With the paper's ``window.alignment: forward`` (the default) a network's window is the IMU second after
its DVL ping, so in the outage benchmark the networks (libeamsnet, hybrid, auto) look 1 s ahead of the
causal filter. This compares a run with it against one with ``causal`` (the second before the ping):

    git clone . /tmp/causal && cd /tmp/causal && sed -i 's/^  alignment: forward /  alignment: causal  /' params.yaml
    dvc repro && cd - && python bench/alignment_compare.py --forward . --causal /tmp/causal

Per pattern: the evaluate stage's test RMSE of both and their ratio, and #11's marks under causal;
per outage method: the ratio causal / forward over the test cells (pattern x duration), and for both
runs how many cells >= 30 s the hybrid is <= ekf and auto's count within 5 % of the best single method.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from libeamsnet.io import write_json

FORE_AFT = ("missing-2-4", "missing-1-2-4", "missing-2-3-4")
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
    auto = [(r, min(s[m][p][d]["rmse"] for m in SINGLE if s.get(m, {}).get(p, {}).get(d, {}).get("rmse")))
            for p, d, r in cells(s, "auto")]
    return {"hybrid_le_ekf_30s_up": f"{sum(h <= e for h, e in hyb)} of {len(hyb)}",
            "auto_within_5pct": f"{sum(a <= 1.05 * b for a, b in auto)} of {len(auto)}"}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--forward", default=".")
    ap.add_argument("--causal", required=True)
    ap.add_argument("--out", default="bench/results/alignment_causal.json")
    a = ap.parse_args(argv)
    ef, ec = load(a.forward, "metrics/eval_test.json"), load(a.causal, "metrics/eval_test.json")
    evals = {}
    for p, m in ef.items():
        if isinstance(m, dict) and "rmse" in m:
            c = ec[p]
            ok = (c["rmse"] <= c["mmse_rmse"] if p in FORE_AFT else
                  c["rmse"] <= 0.9 * c["linear_rmse"] and c["rmse"] <= 0.85 * c["mmse_rmse"] and c["imu_ablation_gap"] >= 1.15)
            evals[p] = {"forward": round(m["rmse"], 4), "causal": round(c["rmse"], 4), "ratio": round(c["rmse"] / m["rmse"], 3),
                        "causal_over_linear": round(c["rmse"] / c["linear_rmse"], 3), "causal_gap": round(c["imu_ablation_gap"], 2),
                        "causal_meets_11": bool(ok)}
    sf, sc = load(a.forward, "metrics/outage/summary.json"), load(a.causal, "metrics/outage/summary.json")
    outage = {}
    for method in ("ekf", "ins", "mmse", "libeamsnet", "hybrid", "history", "auto"):
        r = np.array([sc[method][p][d]["rmse"] / x for p, d, x in cells(sf, method)])
        outage[method] = {"cells": len(r), "min": round(float(r.min()), 3), "median": round(float(np.median(r)), 3),
                          "max": round(float(r.max()), 3)}
    out = {"eval_test": evals, "outage_causal_over_forward": outage,
           "outage_counts": {"forward": outage_counts(sf), "causal": outage_counts(sc)}}
    print(json.dumps(out, indent=1))
    write_json(a.out, out)


if __name__ == "__main__":
    main()
