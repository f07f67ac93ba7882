"""`libeamsnet predict --method auto` on a 2,000-s recording with outages: wall time on this CPU (target
< 30 s) and every method's speed error on it.

The recording: the first mission of the pipeline's simulated test split (data/raw/test.npz with its
measured beams data/beams/test.npz and attitude channel, 2,000 pings), with contiguous outages placed
every 60-90 s: durations drawn from 5, 10, 30, 60, 120 s, the patterns cycling through missing-2-4,
-1-2-3, -1-3, -1-2, the total loss, -3-4 and -2-3-4 (seed 0). The models: the registry's champions of
`dvc repro` (mlruns/mlflow.db), the rule metrics/outage/auto_rule.json.
Timed: the whole command as a user runs it (a new process: imports, registry, models, filter), median
of ``--rounds``, one method after another in the same run.
Usage: python bench/predict_auto.py [--rounds 3] [--out bench/results/predict_auto.json]
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from libeamsnet.data.rawdata import load_split
from libeamsnet.deploy.recording import recording_from_split, save_recording
from libeamsnet.io import load_npz, write_json

REPO = Path(__file__).resolve().parents[1]
PATTERNS = [[1, 3], [0, 1, 2], [0, 2], [0, 1], [0, 1, 2, 3], [2, 3], [1, 2, 3]]  # 0-based lost beams
METHODS = ("auto", "ekf", "hybrid", "history")


def make(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Writes the recording; -> (true DVL velocity (N, 3), outage mask (N,))."""
    raw = load_split(REPO / "data/raw/test.npz")
    beams = load_npz(REPO / "data/beams/test.npz", {"beams_meas": 2})["beams_meas"]
    rec = recording_from_split(raw, beams)
    rng = np.random.default_rng(0)
    b, k, i = rec.beams.copy(), 70, 0
    while k < len(b) - 130:
        d = int(rng.choice([5, 10, 30, 60, 120]))
        b[k : k + d, PATTERNS[i % len(PATTERNS)]] = np.nan
        k, i = k + d + 60 + int(rng.integers(0, 30)), i + 1
    rec.beams = b
    save_recording(rec, path)
    return raw.dvl_v[raw.dvl_mission == raw.missions()[0]], ~np.isfinite(b).all(axis=1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", default=str(REPO / "bench/results/predict_auto.json"))
    a = ap.parse_args(argv)
    exe = Path(sys.executable).with_name("libeamsnet")
    with tempfile.TemporaryDirectory() as tmp:
        rec = Path(tmp) / "recording.npz"
        truth, outage = make(rec)
        speed = np.linalg.norm(truth, axis=1)
        result = {
            "pings": int(len(truth)),
            "outage_pings": int(outage.sum()),
            "rounds": a.rounds,
            "methods": {},
            "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
            "load_avg_start": os.getloadavg()[0],
        }
        for method in METHODS:
            times = []
            for _ in range(a.rounds):
                out = Path(tmp) / f"{method}.csv"
                t0 = time.perf_counter()
                subprocess.run(
                    [str(exe), "predict", "--input", str(rec), "--out", str(out), "--method", method],
                    cwd=REPO,
                    check=True,
                    capture_output=True,
                    text=True,
                )
                times.append(time.perf_counter() - t0)
            import pandas as pd

            err = pd.read_csv(out)["speed"].to_numpy() - speed
            result["methods"][method] = {
                "seconds_median": float(np.median(times)),
                "seconds": times,
                "outage_rmse": float(np.sqrt(np.nanmean(err[outage] ** 2))),
                "all_rmse": float(np.sqrt(np.nanmean(err**2))),
                "nan_rows": int(np.isnan(err).sum()),
            }
            print(
                f"{method:8s} {np.median(times):6.2f} s  outage speed RMSE {result['methods'][method]['outage_rmse']:.4f} m/s"
            )
    result["load_avg_end"] = os.getloadavg()[0]
    result["target_s"], result["ok"] = 30.0, result["methods"]["auto"]["seconds_median"] < 30.0
    write_json(a.out, result)
    print(f"-> {a.out}")


if __name__ == "__main__":
    main()
