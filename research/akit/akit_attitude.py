"""Where the A-KIT test error comes from: the test runs' attitudes against the training runs'.

Run 9 climbs and dives (GT pitch beyond +-8 degrees most of the time, up to +19.5 nose up) where the
training runs 1-6 never pitch nose up by more than ~2.5 degrees; the gravity projection then puts the
windows' mean forward specific force far outside its training range and the networks extrapolate.
Per run: the GT pitch at the DVL pings (data/raw, the attitude channel: A-KIT's GT attitude) and the
windows' mean forward specific force against the training windows' range (data/windows); per
pattern and test run: LiBeamsNet's test speed RMSE over MMSE's and the IMU-ablation gap, from the
evaluate stage's estimates (data/eval), and on a run with steep pings split into level (|pitch| <=
``--pitch`` degrees), nose up and nose down (bins of >= 10 pings).
Usage (in an A-KIT worktree after `dvc repro`, README "A-KIT"):
    python research/akit/akit_attitude.py --root <akit> [--out research/akit/results/attitude.json]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from libeamsnet.io import write_json
from libeamsnet.patterns import PATTERN_NAMES


def rmse(est: np.ndarray, ref: np.ndarray) -> float:
    return float(np.sqrt(np.mean((est - ref) ** 2)))


def pitch_by_run(root: Path, limit: float) -> tuple[dict, dict]:
    """{run: pitch statistics}, {run: (dvl times, pitch in degrees)}."""
    stats, series = {}, {}
    for split in ("train", "val", "test"):
        d = np.load(root / "data" / "raw" / f"{split}.npz")
        for run in np.unique(d["dvl_mission"]):
            k = d["dvl_mission"] == run
            p = np.rad2deg(d["dvl_attitude"][k, 1])
            series[int(run)] = (d["dvl_time"][k], p)
            stats[int(run)] = {
                "split": split,
                "min_deg": round(float(p.min()), 1),
                "max_deg": round(float(p.max()), 1),
                f"frac_above_+{limit:g}": round(float((p > limit).mean()), 3),
                f"frac_below_-{limit:g}": round(float((p < -limit).mean()), 3),
            }
    return stats, series


def forward_force(root: Path) -> dict:
    """The windows' mean forward specific force (acc x, ~ g sin(pitch) when steady): the training windows'
    0.5-99.5 % range and, per validation / test run, the share of windows outside it and the extremes."""
    w = {s: np.load(root / "data" / "windows" / f"{s}.npz") for s in ("train", "val", "test")}
    fx = {s: w[s]["acc"][:, 0, :].mean(axis=1) for s in w}
    lo, hi = np.quantile(fx["train"], [0.005, 0.995])
    out = {"train_q0.5_q99.5_mps2": [round(float(lo), 2), round(float(hi), 2)]}
    for s in ("val", "test"):
        for run in np.unique(w[s]["mission"]):
            f = fx[s][w[s]["mission"] == run]
            out[f"run{run}"] = {
                "frac_outside": round(float(((f < lo) | (f > hi)).mean()), 3),
                "min_mps2": round(float(f.min()), 2),
                "max_mps2": round(float(f.max()), 2),
            }
    return out


def ratios(e: dict, k: np.ndarray) -> dict:
    s = e["speed_ref"][k]
    model = rmse(e["speed_model"][k], s)
    return {
        "n": int(k.sum()),
        "over_mmse": round(model / rmse(e["speed_mmse"][k], s), 3),
        "gap": round(rmse(e["speed_imu_ablation"][k], s) / model, 2),
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", required=True, help="the A-KIT worktree (its data/raw and data/eval)")
    ap.add_argument("--pitch", type=float, default=8.0)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "attitude.json"))
    a = ap.parse_args(argv)
    root = Path(a.root)
    stats, series = pitch_by_run(root, a.pitch)
    out = {"pitch_by_run": stats, "forward_specific_force": forward_force(root), "patterns": {}}
    for name in PATTERN_NAMES:
        e = dict(np.load(root / "data" / "eval" / f"{name}.npz"))
        row = {}
        for run in np.unique(e["mission"]):
            k = e["mission"] == run
            row[f"run{run}"] = ratios(e, k)
            t, p = series[int(run)]
            i = np.clip(np.searchsorted(t, e["time"][k] - 1e-3), 0, len(t) - 1)
            if np.abs(t[i] - e["time"][k]).max() > 1e-3:
                raise SystemExit(f"{root}/data/eval/{name}.npz: run {run} times do not match data/raw's DVL times")
            pitch = np.full(len(k), np.nan)
            pitch[np.flatnonzero(k)] = p[i]
            bins = {"level": np.abs(pitch) <= a.pitch, "nose_up": pitch > a.pitch, "nose_down": pitch < -a.pitch}
            if not bins["level"][k].all():
                row.update({f"run{run}_{b}": ratios(e, m) for b, m in bins.items() if m.sum() >= 10})
        out["patterns"][name] = row
        print(name, row)
    write_json(a.out, {"command": f"python research/akit/akit_attitude.py --root <akit> --pitch {a.pitch:g}", **out})
    print(f"-> {a.out}")


if __name__ == "__main__":
    main()
