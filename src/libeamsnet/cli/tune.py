"""Optuna hyperparameter study of LiBeamsNet, one study per missing-beam pattern (docs/hpo.md).

usage: libeamsnet tune [--pattern missing-2-4 ...] [--family gbt] [--trials N] [--timeout S] [--study-name NAME]
                                [--storage URI] [--seed N] [--epochs N] [--windows data/windows]
                                [--params params.yaml] [--set optuna.pruner=hyperband ...]
       libeamsnet tune --apply optuna/best-missing-2-4.yaml [--apply-as set]  # print its -S (--set) flags

Reads the ``optuna`` section of params.yaml (search space, pruner, storage; the flags above override
it) and the ``model`` / ``train`` sections (the values that are not tuned). Trials train on
<windows>/train.npz and are scored on <windows>/val.npz; test.npz is never read. Running again with
the same study name (and storage) continues the study; several processes (``--storage
postgresql://...`` across hosts) may work on one study at once. Writes the best trial's parameters to
``optuna.best_params_out`` (default optuna/best-<pattern>.yaml) and the plots to ``optuna.plots_dir``.
Retrain the pattern with them through the normal pipeline (the registry and promotion decide the champion):
    eval "dvc exp run $(libeamsnet tune --apply optuna/best-missing-2-4.yaml)"
"""

from __future__ import annotations

import dataclasses
import json
import logging
import sys
from pathlib import Path

from .common import base_parser


def _parser():
    p = base_parser(__doc__.splitlines()[0])
    p.add_argument(
        "--pattern",
        dest="patterns",
        action="extend",
        nargs="+",
        default=None,
        metavar="PATTERN",
        help="pattern(s) to tune, e.g. missing-2-4 (default: optuna.patterns)",
    )
    p.add_argument("--trials", type=int, help="trials to run in this process (default: optuna.trials)")
    p.add_argument("--timeout", type=float, help="stop starting trials after S seconds (default: optuna.timeout_s)")
    p.add_argument("--study-name", help="study name; {pattern} is replaced (default: optuna.study_name)")
    p.add_argument("--storage", help="journal:PATH | sqlite:///PATH | postgresql://... (default: optuna.storage)")
    p.add_argument("--seed", type=int, help="sampler seed (default: optuna.sampler_seed)")
    p.add_argument("--epochs", type=int, help="epochs cap of a trial (default: optuna.epochs)")
    p.add_argument(
        "--batch-trials",
        type=int,
        help="trials asked at once; those differing only in lr / weight decay "
        "train as one stack (default: optuna.batch_trials)",
    )
    p.add_argument("--windows", default="data/windows", help="folder with train.npz, val.npz (norm.json)")
    p.add_argument(
        "--family",
        default="libeamsnet",
        help="the learner to tune: libeamsnet (the network, default) or a family of families.names, e.g. gbt",
    )
    p.add_argument(
        "--apply", metavar="BEST_YAML", help="print the `dvc exp run` -S flags of a best-parameters file and exit"
    )
    p.add_argument(
        "--apply-as",
        choices=("dvc", "set"),
        default="dvc",
        help="with --apply: `dvc exp run` -S flags (default) or --set flags for a pipelines/ script",
    )
    return p


def _quiet_lightning() -> None:
    import warnings

    import lightning.pytorch  # noqa: F401 - sets its loggers to INFO on import; quieten them after that

    for name in ("lightning.pytorch", "lightning.fabric"):  # per-trial "GPU available: False ..." lines
        logging.getLogger(name).setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", message=".*log_every_n_steps.*")


def main(argv=None):
    a = _parser().parse_args(argv)

    from ..hpo import space

    if a.apply:
        values = space.read_best_params(a.apply)
        print(space.dvc_flags(values) if a.apply_as == "dvc" else space.set_flags(values))
        return None

    from ..config import build, load_section, read_params
    from ..errors import config_section
    from ..hpo.config import OptunaConfig, load_config
    from ..hpo.space import apply_sample
    from ..mlops.store import load_config as tracking_config
    from ..models.config import load_model_config, load_train_config
    from ..patterns import get_pattern

    raw = read_params(a.params, a.overrides)
    cfg = load_config(raw)
    flags = {
        "patterns": a.patterns,
        "trials": a.trials,
        "timeout_s": a.timeout,
        "study_name": a.study_name,
        "storage": a.storage,
        "sampler_seed": a.seed,
        "epochs": a.epochs,
        "batch_trials": a.batch_trials,
    }
    given = {k: v for k, v in flags.items() if v is not None}
    if given:  # through the loader again: the same checks and messages as params.yaml values
        cfg = build(OptunaConfig, {**dataclasses.asdict(cfg), **given}, "command line [optuna]")
    if a.family != "libeamsnet":
        return _tune_family(a, raw, cfg)
    model_cfg = load_model_config(a.params, a.overrides)
    train_cfg = load_train_config(a.params, a.overrides)
    with config_section(f"{a.params} [train] with optuna.epochs={cfg.epochs}"):
        apply_sample({}, model_cfg, train_cfg, epochs=cfg.epochs)  # the trials' fixed values, before a study
    synth_cfg = load_section("synthesize", a.params, a.overrides)
    track_cfg = tracking_config(raw)
    patterns = [get_pattern(name) for name in cfg.patterns]

    _quiet_lightning()
    from ..hpo.study import StudySetup, run_study
    from ..models.training import with_windows_gravity

    model_cfg = with_windows_gravity(model_cfg, a.windows)  # the trials' logged config as trained
    setup = StudySetup(model_cfg, train_cfg, Path(a.windows), tilt_deg=synth_cfg.tilt_deg, tracking_cfg=track_cfg)
    results = []
    for pattern in patterns:
        try:
            res = run_study(pattern, cfg, setup)
        except KeyboardInterrupt:
            print(
                f"interrupted: study {cfg.study_for(pattern.name)} is kept; run the same command to continue",
                file=sys.stderr,
            )
            raise SystemExit(130) from None
        print(res.summary())
        if res.best_params_path:
            print(
                f'best parameters: {res.best_params_path}\n  retrain: eval "dvc exp run '
                f'$(libeamsnet tune --apply {res.best_params_path})"'
            )
        results.append(dataclasses.asdict(res))
    print(json.dumps(results if len(results) > 1 else results[0]))
    return results


def _tune_family(a, raw: dict, cfg):
    """``--family gbt``: the family's own space, fitted per trial (hpo/family_study.py)."""
    from ..config import load_section
    from ..hpo.family_study import FamilySetup, run_family_study
    from ..mlops.store import load_config as tracking_config
    from ..models.families import get_family
    from ..patterns import get_pattern

    get_family(a.family)  # an unknown name: one line naming the choices
    fams = load_section("families", a.params, a.overrides)
    setup = FamilySetup(
        a.family,
        Path(a.windows),
        window=load_section("window", a.params, a.overrides).length,
        tilt_deg=load_section("synthesize", a.params, a.overrides).tilt_deg,
        base_params=fams.params(a.family),
        seed=fams.seed,
        tracking_cfg=tracking_config(raw),
    )
    results = []
    for name in cfg.patterns:
        res = run_family_study(get_pattern(name), cfg, setup)
        print(res.summary())
        if res.best_params_path:
            print(
                f'best parameters: {res.best_params_path}\n  refit: eval "dvc exp run $(libeamsnet tune --apply {res.best_params_path})"'
            )
        results.append(dataclasses.asdict(res))
    print(json.dumps(results if len(results) > 1 else results[0]))
    return results
