"""Optuna trials per hour: one trial at a time against `optuna.batch_trials` (trials that differ only in
learning rate and weight decay trained as one stack), in the same run, on this CPU.

The pipeline's windows (data/windows, ~10,400 training windows), pattern ``--pattern`` (missing-1-3), the default recipe
of params.yaml (AdamW), a search space of train.lr (1e-4..1e-2, log) and train.weight_decay (1e-6..1e-2,
log) only, ``--trials`` trials of ``--epochs`` epochs each, no pruning, TPE with seed 0 (its first 5 trials
are random, so the same in both modes: their values must agree), a journal file in a temporary folder,
MLflow off. The two modes alternate ``--rounds`` times. Main figure (bench/harness.py schema): batched
trials per hour per round; ``values``: one at a time, their ratio, and how far the random start-up
trials' values differ between the modes (they should not).
Usage: python bench/hpo_batch.py [--pattern missing-1-3] [--trials 8] [--batch 8] [--epochs 3] [--rounds 2]
       [--windows data/windows] [--params params.yaml] [--tiny] [--out bench/results/hpo_batch.json]
"""

from __future__ import annotations

import logging
import sys
import tempfile
import time
import warnings
from pathlib import Path

import harness
import numpy as np

from libeamsnet.config import build, load_section
from libeamsnet.hpo.config import OptunaConfig
from libeamsnet.mlops.store import TrackingConfig
from libeamsnet.models.config import load_model_config, load_train_config

REPO = harness.REPO
FIXED = (
    "dropout",
    "batch_size",
    "conv_filters",
    "hidden",
    "optimizer",
    "normalize",
    "stats",
    "skip",
    "pool",
    "scheduler",
    "norm",
)


def run(batch: int, a, tmp: Path, tag: str) -> dict:
    from libeamsnet.hpo.study import StudySetup, run_study

    space = {
        **{k: None for k in FIXED},
        "lr": {"low": 1e-4, "high": 1e-2, "log": True},
        "weight_decay": {"low": 1e-6, "high": 1e-2, "log": True},
    }
    cfg = build(
        OptunaConfig,
        {
            "trials": a.trials,
            "epochs": a.epochs,
            "batch_trials": batch,
            "pruner": "none",
            "storage": f"journal:{tmp / f'{tag}.log'}",
            "study_name": f"bench-{tag}",
            "plots": False,
            "best_params_out": str(tmp / f"best-{tag}.yaml"),
            "space": space,
        },
        "bench [optuna]",
    )
    params = Path(a.params)
    # the default recipe warms up for 3 epochs: none here, so that trials of --epochs 3 are valid
    setup = StudySetup(
        load_model_config(params, []),
        load_train_config(params, ["train.warmup_epochs=0"]),
        Path(a.windows),
        tilt_deg=load_section("synthesize", params, []).tilt_deg,
        tracking_cfg=TrackingConfig(enabled=False),
        trial_dir=tmp / "trials",
    )
    t0 = time.perf_counter()
    res = run_study(a.pattern, cfg, setup)
    wall = time.perf_counter() - t0
    import optuna

    from libeamsnet.hpo.storage import open_storage

    study = optuna.load_study(study_name=cfg.study_for(a.pattern), storage=open_storage(cfg.storage, "/"))
    return {
        "seconds": wall,
        "trials_per_hour": 3600 * res.n_complete / wall,
        "n_complete": res.n_complete,
        "best_value": res.best_value,
        "values": [t.value for t in study.trials],
    }


def main(argv=None):
    ap = harness.parser("hpo_batch", __doc__)
    ap.add_argument("--pattern", default="missing-1-3")
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--windows", default=str(REPO / "data" / "windows"))
    ap.add_argument("--params", default=str(REPO / "params.yaml"))
    a = ap.parse_args(argv)
    if a.tiny:
        a.trials, a.batch, a.epochs, a.rounds = 2, 2, 1, 1
    mach = harness.machine()
    import lightning.pytorch  # noqa: F401
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)

    for name in ("lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", message=".*log_every_n_steps.*")
    rows = {"one_at_a_time": [], "batched": []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.rounds):
            rows["one_at_a_time"].append(run(1, a, Path(tmp), f"solo{r}"))
            rows["batched"].append(run(a.batch, a, Path(tmp), f"batch{r}"))
            print({k: round(v[-1]["trials_per_hour"], 1) for k, v in rows.items()}, flush=True)
    med = {k: float(np.median([x["trials_per_hour"] for x in v])) for k, v in rows.items()}
    same = [
        abs(x - y)
        for r0, r1 in zip(rows["one_at_a_time"], rows["batched"])
        for x, y in zip(r0["values"][:5], r1["values"][:5])
    ]  # the random startup trials: the same samples
    values = {
        "one_at_a_time_trials_per_hour": med["one_at_a_time"],
        "ratio": med["batched"] / med["one_at_a_time"],
        "max_abs_diff_startup_values": max(same),
        "trials": a.trials,
        "batch_trials": a.batch,
        "epochs": a.epochs,
        "seconds": {k: [x["seconds"] for x in v] for k, v in rows.items()},
    }
    figures = [x["trials_per_hour"] for x in rows["batched"]]
    harness.write(
        a.out, harness.record("hpo_batch", "trials/h", figures, target=None, values=values, mach=mach, argv=argv)
    )


if __name__ == "__main__":
    main()
    sys.exit(0)
