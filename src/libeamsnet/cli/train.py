"""DVC stage `train@<pattern>`: train LiBeamsNet for one missing-beam pattern.

Reads the `model`, `train` and `tracking` sections of params.yaml, trains on <windows>/{train,val}.npz
and writes <out>/model.ckpt (best validation loss), <out>/last.ckpt, <out>/train_metrics.json and
<out>/mlflow_run.json (the MLflow child run this model belongs to). `--resume` continues from
<out>/last.ckpt (same as --set train.resume=true).
Usage: libeamsnet train --pattern missing-2-4 [--params params.yaml] [--set train.epochs=1 ...]
       [--windows data/windows] [--out models/missing-2-4] [--resume]
"""

import json
from pathlib import Path

from .common import base_parser
from ..config import load_section
from ..models.config import load_model_config
from ..patterns import get_pattern


def main(argv=None):
    p = base_parser(__doc__.splitlines()[0])
    p.add_argument("--pattern", required=True, help="e.g. missing-2-4 (the beams that are missing)")
    p.add_argument("--windows", default="data/windows", help="folder with train.npz, val.npz, norm.json")
    p.add_argument("--out", help="output folder (default models/<pattern>)")
    p.add_argument("--resume", action="store_true", help="continue from <out>/last.ckpt if present")
    a = p.parse_args(argv)
    pattern = get_pattern(a.pattern)
    overrides = a.overrides + (["train.resume=true"] if a.resume else [])
    model_cfg = load_model_config(a.params, overrides)
    train_cfg = load_section("train", a.params, overrides)
    out = Path(a.out or f"models/{pattern.name}")

    from ..mlops import publish  # mlflow, torch, Lightning: only once the config is valid
    from ..models.training import train

    # The tracking store is checked (a dead server fails here, before any training step).
    with publish.training_run(pattern.name, a.params, overrides, out_dir=out, windows_dir=a.windows) as tr:
        metrics = train(pattern, model_cfg, train_cfg, a.windows, out, logger=tr.logger)
        tr.log_result(metrics)
    print(json.dumps(metrics))
    return metrics

