"""How much worse the memoryless networks are on the test day than on validation, seen by the hybrid
(the measurement behind ``outage.hybrid_adapt_s``, docs/ekf.md "Hybrid"): per split and pattern, the RMS
error of the regressed missing beams at the 120-s outage pings, the validation RMSE the variances are
calibrated on, and the mean NIS of the pseudo-measurements in the hybrid at scale 1 and 10 (validation
MSE as variance and error-state prior, no adaptation): ~0.5 (scale 1) when the variance is right.
Usage: python research/outage/hybrid_day_shift.py [--params params.yaml] [--outage-s 120]
       [--out research/outage/results/hybrid_day_shift.json]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from libeamsnet.cli import outage as stage
from libeamsnet.cli.common import base_parser
from libeamsnet.config import load_section
from libeamsnet.data.rawdata import load_split
from libeamsnet.evaluation.hybrid import hybrid_scenario, run_hybrid
from libeamsnet.evaluation.outage import place_outages
from libeamsnet.evaluation.outage_context import network_beams
from libeamsnet.io import load_npz, write_json
from libeamsnet.patterns import get_pattern

PATTERNS = ("missing-1-2", "missing-1-3", "missing-3-4")


def main() -> None:
    p = base_parser(__doc__.splitlines()[0])
    for name, default in (
        ("raw", "data/raw"),
        ("beams", "data/beams"),
        ("windows", "data/windows"),
        ("models", "models"),
        ("history", "history_models"),
        ("out", str(Path(__file__).resolve().parent / "results" / "hybrid_day_shift.json")),
    ):
        p.add_argument(f"--{name}", default=default)
    p.add_argument("--outage-s", type=float, default=120.0, help="the outages' length [s]")
    a = p.parse_args()
    cfg = load_section("outage", a.params, a.overrides)
    meta = json.loads((Path(a.raw) / "meta.json").read_text())
    ctx, final = stage._context(a, Path(a.windows), Path(a.models), meta["vehicle"])  # ctx.models: held out
    ctx.error_state = True
    out = {
        "command": " ".join(["python", "research/outage/hybrid_day_shift.py", *sys.argv[1:]]),
        "outage_s": a.outage_s,
    }
    for split in ("val", "test"):
        if split == "test":  # as the outage stage: the networks fitted without val on val, the final ones on test
            ctx.models = final
        raw = load_split(Path(a.raw) / f"{split}.npz")
        beams = load_npz(Path(a.beams) / f"{split}.npz", {"beams_meas": 2})["beams_meas"]
        outages = place_outages(raw.dvl_time, raw.dvl_mission, a.outage_s, cfg)
        pings = np.concatenate(outages)
        for pattern in PATTERNS:
            miss = get_pattern(pattern).missing_idx
            pred = network_beams(raw, beams, pings, pattern, ctx)
            row = {
                "network_rmse": np.sqrt(np.nanmean((pred - beams[np.ix_(pings, miss)]) ** 2, axis=0)).round(4).tolist(),
                "validation_rmse": np.sqrt(ctx.pseudo_var[pattern]).round(4).tolist(),
            }
            for scale in (1.0, 10.0):
                cell = hybrid_scenario(
                    beams, outages, pattern, pred, scale * ctx.pseudo_var[pattern], ctx.pseudo_var[pattern]
                )
                _, _, nis = run_hybrid(raw, [cell], ctx)
                row[f"mean_nis_scale_{scale:g}"] = round(float(np.nanmean(nis[0][np.ix_(pings, miss)])), 3)
            out.setdefault(split, {})[pattern] = row
            print(split, pattern, row)
    write_json(Path(a.out), out)


if __name__ == "__main__":
    main()
