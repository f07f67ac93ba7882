"""Diagnostic for docs/training.md: how much of the gap to the linear reference is the day shift?

The pipeline's splits are whole days (the test day is slow manoeuvring, the training days are not), so a
network is always judged on a day it has not seen. This script re-splits the same windows by 100-s blocks
drawn across all days (65 % train, 17.5 % validation, 17.5 % test, seeded), so that every split holds
every day, and writes them with their own training-split normalisation. Train and score on it with
``research/recipe/recipe_ablation.py --windows <out>``; it is a diagnostic only, never a pipeline input.

Usage: python research/recipe/mixed_split.py [--windows data/windows] [--out /tmp/mixed_windows] [--block-s 100]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from libeamsnet.data.windowing import norm_stats
from libeamsnet.io import save_npz, write_json
from libeamsnet.models.checkpoint import windows_gravity

SPLITS = ("train", "val", "test")
FRACTIONS = (0.65, 0.175)  # train, val; the rest is test


def block_keys(parts: list[dict], block_s: float) -> np.ndarray:
    """One key per window: (source split, mission, time block). The source split is part of the key
    because a mission may be cut between two splits (its windows then come from both)."""
    keys = [
        np.stack(
            [np.full(len(p["time"]), i), p["mission"].astype(np.int64), (p["time"] // block_s).astype(np.int64)], axis=1
        )
        for i, p in enumerate(parts)
    ]
    return np.concatenate(keys)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", default="data/windows")
    ap.add_argument("--out", default="/tmp/mixed_windows")
    ap.add_argument("--block-s", type=float, default=100.0)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    parts = [dict(np.load(Path(a.windows) / f"{s}.npz")) for s in SPLITS]
    merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    blocks, inverse = np.unique(block_keys(parts, a.block_s), axis=0, return_inverse=True)
    draw = np.random.default_rng(a.seed).random(len(blocks))[inverse.ravel()]
    cut = np.cumsum(FRACTIONS)
    masks = {"train": draw < cut[0], "val": (draw >= cut[0]) & (draw < cut[1]), "test": draw >= cut[1]}
    out = Path(a.out)
    for name, mask in masks.items():
        split = {k: v[mask] for k, v in merged.items()}
        save_npz(out / f"{name}.npz", **split)
        speed = np.linalg.norm(split["v"].astype(np.float64), axis=1)
        print(f"{name}: {mask.sum()} windows, mean speed {speed.mean():.3f} m/s")
    # input_gravity carried over: windows made with window.gravity: remove stay marked as such
    g = windows_gravity(a.windows)
    write_json(out / "norm.json", {**norm_stats({k: v[masks["train"]] for k, v in merged.items()}), "input_gravity": g})


if __name__ == "__main__":
    main()
