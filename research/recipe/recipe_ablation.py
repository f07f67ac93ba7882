"""The training recipe, chosen on the validation split: every variant trains the ten patterns at once
(one stack) and is scored on the val split only; the test split is never read.

Per pattern and variant: validation speed RMSE of the network (after LS), of the ``linear`` ridge
reference and of MMSE, the IMU-ablation gap (ablation RMSE / model RMSE) and the dead fraction of the
last hidden layer. The variants are the default recipe (``models/recipes/default.yaml``) with one
choice changed at a time (in two rounds, see ``ROUND1``), plus the paper recipe.

Usage: python research/recipe/recipe_ablation.py [--windows data/windows] [--variants default,paper,...]
       [--epochs N] [--seeds 0,1,2] [--out research/recipe/results/recipe_ablation.json]

With ``--seeds`` every variant is trained once per ``train.seed`` and stored with its per-seed scores and,
under ``val``, the per-pattern median over the seeds (a choice between recipes should not rest on one
seed's luck: README, "Seed to seed").
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from libeamsnet.data.windows import load_windows
from libeamsnet.evaluation.evaluate import References
from libeamsnet.io import write_json
from libeamsnet.models.checkpoint import load_model
from libeamsnet.models.config import ModelConfig, TrainConfig, load_recipe
from libeamsnet.models.inference import imu_mean_windows, model_velocity, predict_missing
from libeamsnet.models.training import TrainOutputs, train_patterns
from libeamsnet.patterns import PATTERN_NAMES, get_pattern
from libeamsnet.physics.beams import SynthesizeConfig, beam_matrix
from libeamsnet.physics.metrics import speed_metrics

# Round 1: one change at a time to the default recipe of that time (dropout 0.1, lr 2e-3, warm-up 1
# epoch); its best change was no dropout. Round 2: one change at a time to that (no dropout, lr 2e-3,
# warm-up 1); "no-dropout+lr-1e-3+warmup-3" tied it on validation RMSE with every last layer under 50 %
# dead, and is today's default (docs/training.md).
ROUND1 = {
    "dropout-0.1": ({}, {}),  # the round-1 base itself
    "no-normalize": ({"normalize": False}, {}),
    "kaiming-init": ({"init": "kaiming_uniform"}, {}),
    "no-stats": ({"stats": False}, {}),
    "no-skip": ({"skip": False}, {"skip_init": "default"}),  # no path for the ridge start
    "no-fuse": ({"fuse_beams": False}, {}),
    "no-pool": ({"pool": 1}, {}),
    "paper-widths": ({"hidden": [512, 256, 64]}, {}),
    "no-dropout": ({"dropout": 0.0}, {}),  # the base of round 2
    "dropout-0.3": ({"dropout": 0.3}, {}),
    "gelu": ({"activation": "gelu"}, {}),
    "layernorm": ({"norm": "layer"}, {}),
    "no-ridge-start": ({}, {"skip_init": "default"}),
    "rmsprop": ({}, {"optimizer": "rmsprop", "lr": 1e-3}),
    "constant-lr": ({}, {"scheduler": "none"}),
    "no-clip": ({}, {"grad_clip": 0.0}),
    "no-early-stop": ({}, {"patience": 0}),
    "batch-32": ({}, {"batch_size": 32}),
    "reference-target": ({}, {"target": "reference"}),
    "lr-5e-3": ({}, {"lr": 5e-3}),
    "lr-1e-3": ({}, {"lr": 1e-3}),
}
ROUND2 = {  # the base is round 1's "no-dropout"
    "no-dropout+layernorm": ({"norm": "layer"}, {}),
    "no-dropout+lr-1e-3": ({}, {"lr": 1e-3}),
    "no-dropout+wd-1e-3": ({}, {"weight_decay": 1e-3}),
    "no-dropout+wide": ({"hidden": [512, 256]}, {}),
    "no-dropout+lr-7e-4": ({}, {"lr": 7e-4}),
    "no-dropout+lr-1e-3+warmup-3": ({}, {"lr": 1e-3, "warmup_epochs": 3.0}),
}
# Round 3, three seeds each (--seeds 0,1,2), one change at a time to today's default ("no-stats-log").
# A change is adopted only if its seed-median validation RMSE / linear over the seven observable patterns
# is lower AND no seed breaks a mark the base meets on validation (fore/aft <= MMSE among them). stats-log
# is better on the seven (every seed) but puts seed 0's fore/aft networks above MMSE: not adopted.
ROUND3 = {
    "no-stats-log": ({"stats_log": False}, {}),  # the base of round 3 = today's default
    "stats-log": ({"stats_log": True}, {}),  # the stds' log, then all 36 statistics standardised
    "stats-log+wd-1e-3": ({"stats_log": True}, {"weight_decay": 1e-3}),
    "stats-log+lr-7e-4": ({"stats_log": True}, {"lr": 7e-4}),
}
# name -> (model changes, train changes) on top of the default recipe; None: the paper recipe as is
EARLIER = {"lr": 2e-3, "warmup_epochs": 1.0}  # the train values both rounds' bases had
VARIANTS = {
    **{k: ({"dropout": 0.1, **m}, {**EARLIER, **t}) for k, (m, t) in ROUND1.items()},
    "paper": None,
    **{k: (m, {**EARLIER, **t}) for k, (m, t) in ROUND2.items()},
    "default": ({}, {}),
    **ROUND3,
}


def configs(name: str, epochs: int | None, seed: int | None = None) -> tuple[ModelConfig, TrainConfig]:
    speed = {"progress_bar": False, **({} if seed is None else {"seed": seed})}
    if VARIANTS[name] is None:
        paper = load_recipe("paper")
        m, t = ModelConfig(**paper["model"]), TrainConfig(**{**paper["train"], "recipe": "paper", **speed})
    else:
        dm, dt = VARIANTS[name]
        default = load_recipe("default")
        m = ModelConfig(**{**default["model"], **dm})
        # refit_skip off: the variants are scored on the validation split, which the refit would fit
        t = TrainConfig(**{**default["train"], "recipe": "default", "refit_skip": False, **dt, **speed})
    if epochs:
        t = dataclasses.replace(t, epochs=epochs, warmup_epochs=min(t.warmup_epochs, epochs - 1))
    return m, t


def score(windows: Path, folder: Path, patterns: list[str]) -> dict:
    """Validation metrics of the trained networks and the references."""
    H = beam_matrix(SynthesizeConfig().tilt_deg)
    keys = ("acc", "gyro", "v", "beams_meas", "beams_ref")
    train, val = load_windows(windows / "train.npz", 100, keys), load_windows(windows / "val.npz", 100, keys)
    v = val["v"].astype(np.float64)
    beams = val["beams_meas"].astype(np.float64)
    out = {}
    for name in patterns:
        p = get_pattern(name)
        refs = References.fit(p, train, val, H, SynthesizeConfig(), True)
        model = load_model(folder / name / "model.ckpt", name)
        pred = predict_missing(model, val["acc"], val["gyro"], val["beams_meas"][:, p.available_idx])
        abl = predict_missing(model, *imu_mean_windows(train), val["beams_meas"][:, p.available_idx])
        rmse = speed_metrics(v, model_velocity(H, p, beams, pred))["rmse"]
        out[name] = {
            "rmse": rmse,
            "ablation_rmse": speed_metrics(v, model_velocity(H, p, beams, abl))["rmse"],
            "linear_rmse": speed_metrics(v, refs.linear.velocity(val, H))["rmse"],
            "mmse_rmse": speed_metrics(v, refs.mmse.predict(beams))["rmse"],
        }
        out[name]["ablation_gap"] = out[name]["ablation_rmse"] / rmse
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", default="data/windows")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--epochs", type=int, default=None, help="override every variant's epochs (a quick look)")
    ap.add_argument("--seeds", default=None, help="comma-separated train.seed values: per-seed runs and medians")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "recipe_ablation.json"))
    a = ap.parse_args()
    windows = Path(a.windows)
    results = json.loads(Path(a.out).read_text()) if Path(a.out).is_file() else {"variants": {}}
    seeds = [int(x) for x in a.seeds.split(",")] if a.seeds else [None]
    for name in a.variants.split(","):
        runs = {}
        for seed in seeds:
            m, t = configs(name, a.epochs, seed)
            runs[t.seed] = run_variant(m, t, windows)
            val = runs[t.seed]["val"]
            ratio = np.mean([val[p]["rmse"] / val[p]["linear_rmse"] for p in val])
            print(
                f"{name:18s} seed {t.seed} {runs[t.seed]['seconds']:6.0f} s  mean val RMSE / linear {ratio:.3f}  "
                + " ".join(f"{p[8:]}:{val[p]['rmse']:.3f}/{val[p]['linear_rmse']:.3f}" for p in val),
                flush=True,
            )
        entry = {"model": dataclasses.asdict(m), "train": dataclasses.asdict(t)}  # with --seeds: the last seed's
        if a.seeds:
            entry.update(seeds=runs, val=median_over_seeds([r["val"] for r in runs.values()]))
        else:
            entry.update(runs[t.seed])
        results["variants"][name] = entry
        results["command"] = "python research/recipe/recipe_ablation.py " + " ".join(
            f"--{k} {v}" for k, v in (("windows", a.windows), ("epochs", a.epochs), ("seeds", a.seeds)) if v
        )
        write_json(a.out, results)


def run_variant(m: ModelConfig, t: TrainConfig, windows: Path) -> dict:
    """Train the ten patterns as one stack, score them on validation: {"seconds", "val": pattern -> scores}."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        tm = train_patterns(list(PATTERN_NAMES), m, t, windows, TrainOutputs.in_root(tmp, list(PATTERN_NAMES)))
        seconds = time.perf_counter() - t0
        val = score(windows, Path(tmp), list(PATTERN_NAMES))
    for p in val:
        val[p].update(
            dead_last=tm[p]["dead_fraction_last_layer"], best_epoch=tm[p]["best_epoch"], epochs_run=tm[p]["epochs_run"]
        )
    return {"seconds": round(seconds, 1), "val": val}


def median_over_seeds(vals: list[dict]) -> dict:
    """Per pattern and score, the median over the seeds' validation scores."""
    return {p: {k: float(np.median([v[p][k] for v in vals])) for k in vals[0][p]} for p in vals[0]}


if __name__ == "__main__":
    main()
