"""Which model family and which window features, per pattern: the ``ridge`` and ``gbt`` families
(models/families) on several feature sets, fitted on the pipeline's training split, chosen on
validation, scored on test (speed RMSE after LS [m/s]) beside LiBeamsNet and MMSE of the same run
(its eval_test.json).

For each pattern and family the feature set is chosen by validation speed RMSE; the family champion
is the family with the lowest validation RMSE (the test split chooses nothing). ``--seeds`` refits the
trees with other seeds (the ridge is deterministic).
Usage: python research/families/family_compare.py --windows data/windows --eval-test metrics/eval_test.json
       [--patterns missing-2-4,...] [--families ridge,gbt] [--sets base,moments,all] [--seeds 0,1,2]
       [--out research/families/results/simulated.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from libeamsnet.data.windows import load_windows
from libeamsnet.io import write_json
from libeamsnet.models.families import get_family
from libeamsnet.patterns import PATTERN_NAMES, get_pattern
from libeamsnet.physics.beams import beam_matrix
from libeamsnet.physics.metrics import speed_metrics

SETS = {
    "base": {"stats": ["mean", "std", "sub"]},  # the linear reference's features
    "moments": {"stats": ["mean", "std"]},
    "shape": {"stats": ["mean", "std", "range", "diff"]},
    "all": {"stats": ["mean", "std", "sub", "range", "diff", "bands"]},
}


def score(model, d: dict, H: np.ndarray) -> float:
    return round(speed_metrics(d["v"], model.velocity(d, H))["rmse"], 4)


def compare(pattern, d: dict, H, families: list[str], sets: list[str], seeds: list[int], gbt_params: dict) -> dict:
    out = {}
    for fam_name in families:
        fam = get_family(fam_name)
        rows = {}
        for s in sets:
            per_seed = []
            for seed in seeds if fam_name == "gbt" else seeds[:1]:
                t0 = time.perf_counter()
                params = {**(gbt_params if fam_name == "gbt" else {}), "features": SETS[s]}
                m = fam.fit(pattern, d["train"], d["val"], H, params, seed=seed)
                per_seed.append(
                    {"seed": seed, "val": score(m, d["val"], H), "test": score(m, d["test"], H)}
                    | {"fit_s": round(time.perf_counter() - t0, 2)}
                )
            rows[s] = {
                "val": round(float(np.mean([r["val"] for r in per_seed])), 4),
                "test": round(float(np.mean([r["test"] for r in per_seed])), 4),
                "per_seed": per_seed,
            }
        chosen = min(rows, key=lambda s: rows[s]["val"])
        out[fam_name] = {"sets": rows, "chosen_set": chosen, "val": rows[chosen]["val"], "test": rows[chosen]["test"]}
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", default="data/windows")
    ap.add_argument("--eval-test", default="metrics/eval_test.json", help="the run's LiBeamsNet / MMSE test RMSE")
    ap.add_argument("--tilt", type=float, default=20.0)
    ap.add_argument("--patterns", default=",".join(PATTERN_NAMES))
    ap.add_argument("--families", default="ridge,gbt")
    ap.add_argument("--sets", default=",".join(SETS))
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--n-estimators", type=int, default=2000, help="gbt: the most trees per beam")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "simulated.json"))
    a = ap.parse_args(argv)
    d = {s: load_windows(Path(a.windows) / f"{s}.npz", 100) for s in ("train", "val", "test")}
    refs = json.loads(Path(a.eval_test).read_text())
    H = beam_matrix(a.tilt)
    families, sets, seeds = a.families.split(","), a.sets.split(","), [int(s) for s in a.seeds.split(",")]
    result = {"command": "python research/families/family_compare.py " + " ".join(argv or []), "patterns": {}}
    for name in a.patterns.split(","):
        p = get_pattern(name)
        r = compare(p, d, H, families, sets, seeds, {"n_estimators": a.n_estimators})
        champ = min(r, key=lambda f: r[f]["val"])
        ref = refs.get(name, {})
        row = {"families": r, "champion": champ, "champion_test": r[champ]["test"]}
        row |= {"libeamsnet_test": ref.get("rmse"), "mmse_test": ref.get("mmse_rmse")}
        if ref.get("mmse_rmse"):
            row["champion_over_mmse"] = round(r[champ]["test"] / ref["mmse_rmse"], 3)
            row["libeamsnet_over_mmse"] = round(ref["rmse"] / ref["mmse_rmse"], 3)
        result["patterns"][name] = row
        print(name, champ, {f: (r[f]["chosen_set"], r[f]["val"], r[f]["test"]) for f in r}, row.get("mmse_test"))
    write_json(a.out, result)
    print(f"-> {a.out}")


if __name__ == "__main__":
    main()
