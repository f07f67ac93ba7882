"""`libeamsnet predict --method auto` on a 2,000-s recording with outages: wall time on this CPU (target
< 30 s) and every method's speed error on it.

The recording: the first mission of the pipeline's simulated test split (data/raw/test.npz with its
measured beams data/beams/test.npz and attitude channel, 2,000 pings), with contiguous outages placed
every 60-90 s: durations drawn from 5, 10, 30, 60, 120 s, the patterns cycling through missing-2-4,
-1-2-3, -1-3, -1-2, the total loss, -3-4 and -2-3-4 (seed 0). The models: the registry's champions of
`dvc repro` (mlruns/mlflow.db), the rule metrics/outage/auto_rule.json, all of ``--root`` (default:
this checkout; the command runs there). Timed: the whole command as a user runs it (a new process:
imports, registry, models, filter), ``--rounds`` times, one method after another in the same run.
Main figure (bench/harness.py schema): ``--method auto`` seconds per round, target < 30 s; every
method's seconds and speed errors under ``values``.
Usage: python bench/predict_auto.py [--rounds 3] [--root .] [--tiny] [--out bench/results/predict_auto.json]
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import harness
import numpy as np

from libeamsnet.data.rawdata import load_split
from libeamsnet.deploy.recording import recording_from_split, save_recording
from libeamsnet.io import load_npz

PATTERNS = [[1, 3], [0, 1, 2], [0, 2], [0, 1], [0, 1, 2, 3], [2, 3], [1, 2, 3]]  # 0-based lost beams
METHODS = ("auto", "ekf", "hybrid", "history")


def make(root: Path, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Writes the recording; -> (true DVL velocity (N, 3), outage mask (N,))."""
    raw = load_split(root / "data/raw/test.npz")
    beams = load_npz(root / "data/beams/test.npz", {"beams_meas": 2})["beams_meas"]
    rec = recording_from_split(raw, beams)
    rng = np.random.default_rng(0)
    b, k, i = rec.beams.copy(), min(70, len(rec.beams) // 4), 0
    durations = [d for d in (5, 10, 30, 60, 120) if d <= len(b) // 4]
    while k < len(b) - min(130, len(b) // 4):
        d = int(rng.choice(durations))
        b[k : k + d, PATTERNS[i % len(PATTERNS)]] = np.nan
        k, i = k + d + 60 + int(rng.integers(0, 30)), i + 1
    rec.beams = b
    save_recording(rec, path)
    return raw.dvl_v[raw.dvl_mission == raw.missions()[0]], ~np.isfinite(b).all(axis=1)


def run_method(exe: Path, root: Path, rec: Path, out: Path, method: str, rounds: int) -> list[float]:
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        done = subprocess.run(
            [str(exe), "predict", "--input", str(rec), "--out", str(out), "--method", method],
            cwd=root,
            capture_output=True,
            text=True,
        )
        times.append(time.perf_counter() - t0)
        if done.returncode:
            sys.exit(f"libeamsnet predict --method {method} failed in {root}:\n{done.stderr[-3000:]}")
    return times


def main(argv=None):
    ap = harness.parser("predict_auto", __doc__)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--root", default=str(harness.REPO), help="a pipeline's checkout (its data/, metrics/, mlruns/)")
    a = ap.parse_args(argv)
    if a.tiny:
        a.rounds = 1
    mach = harness.machine()
    root = Path(a.root).resolve()
    exe = Path(sys.executable).with_name("libeamsnet")
    import pandas as pd

    values, times = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        rec = Path(tmp) / "recording.npz"
        truth, outage = make(root, rec)
        speed = np.linalg.norm(truth, axis=1)
        values.update(pings=int(len(truth)), outage_pings=int(outage.sum()))
        for method in METHODS:
            out = Path(tmp) / f"{method}.csv"
            times[method] = run_method(exe, root, rec, out, method, a.rounds)
            err = pd.read_csv(out)["speed"].to_numpy() - speed
            values[method] = {
                "seconds_median": statistics.median(times[method]),
                "outage_rmse": float(np.sqrt(np.nanmean(err[outage] ** 2))),
                "all_rmse": float(np.sqrt(np.nanmean(err**2))),
                "nan_rows": int(np.isnan(err).sum()),
            }
            print(
                f"{method:8s} {values[method]['seconds_median']:6.2f} s  outage speed RMSE {values[method]['outage_rmse']:.4f} m/s"
            )
    res = harness.record("predict_auto", "s", times["auto"], target=30.0, values=values, mach=mach, argv=argv)
    harness.write(a.out, res)


if __name__ == "__main__":
    main()
