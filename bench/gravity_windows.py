"""Diagnostic for docs/training.md: the pipeline's windows with gravity's projection removed from the
accelerometer, using the attitude channel at each ping (A-KIT: its GT roll and pitch; simulated: the
AHRS channel). At rest the specific force in body axes is g (sin(pitch), -sin(roll) cos(pitch),
-cos(roll) cos(pitch)); that vector is subtracted from every sample of the ping's window, so a climb or
a dive no longer shifts the window's mean forward specific force (bench/akit_attitude.py: A-KIT's test
run 9 puts it outside the training runs' range). Written with its own training-split normalisation
(norm.json); train and score on it with ``bench/seed_spread.py --windows <out>``, compare the validation
split with ``bench/val_compare.py``. A diagnostic only, never a pipeline input: the pipeline, predict and
the exported models take the raw specific force, as the paper does (docs/deviations.md).

Usage: python bench/gravity_windows.py [--data data] [--out /tmp/gravity/windows] [--g 9.81]
       (--data: a project's data folder, holding raw/ and windows/ of the same `dvc repro`)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from libeamsnet.data.windowing import norm_stats
from libeamsnet.io import save_npz, write_json

SPLITS = ("train", "val", "test")


def gravity_body(attitude: np.ndarray, g: float) -> np.ndarray:
    """(N, 3) roll, pitch, yaw [rad] -> (N, 3) the specific force of a vehicle at rest, body axes (NED, z down)."""
    roll, pitch = attitude[:, 0], attitude[:, 1]
    return g * np.stack([np.sin(pitch), -np.sin(roll) * np.cos(pitch), -np.cos(roll) * np.cos(pitch)], axis=1)


def ping_rows(raw: dict, w: dict, where: Path) -> np.ndarray:
    """The raw split's DVL row of every window, matched on (mission, time)."""
    key = {(int(m), round(float(t), 6)): i for i, (m, t) in enumerate(zip(raw["dvl_mission"], raw["dvl_time"]))}
    try:
        return np.array([key[(int(m), round(float(t), 6))] for m, t in zip(w["mission"], w["time"])], dtype=np.int64)
    except KeyError as e:
        raise SystemExit(f"{where}: window (mission, time) {e.args[0]} has no DVL ping in the raw split "
                         "(raw/ and windows/ of different runs?)") from None


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="data")
    ap.add_argument("--out", default="/tmp/gravity/windows")
    ap.add_argument("--g", type=float, default=9.81)
    a = ap.parse_args(argv)
    data, out, windows = Path(a.data), Path(a.out), {}
    for split in SPLITS:
        raw, w = np.load(data / "raw" / f"{split}.npz"), dict(np.load(data / "windows" / f"{split}.npz"))
        if "dvl_attitude" not in raw.files or not np.isfinite(raw["dvl_attitude"]).all():
            raise SystemExit(f"{data}/raw/{split}.npz: dvl_attitude missing or not finite (this source has no attitude channel)")
        grav = gravity_body(raw["dvl_attitude"][ping_rows(raw, w, data / "windows" / f"{split}.npz")], a.g)
        before = w["acc"].mean(axis=2).mean(axis=0)
        w["acc"] = (w["acc"] - grav[:, :, None]).astype(w["acc"].dtype)
        print(f"{split}: mean specific force {np.round(before, 3)} -> {np.round(w['acc'].mean(axis=2).mean(axis=0), 3)} m/s^2")
        windows[split] = w
    for split, w in windows.items():  # written only after every split succeeded
        save_npz(out / f"{split}.npz", **w)
    write_json(out / "norm.json", norm_stats(windows["train"]))
    print(f"-> {out}")


if __name__ == "__main__":
    main()
