"""DVC stage `evaluate@<pattern>`: score one LiBeamsNet variant against LS-4, MMSE and an IMU ablation.

Writes <out>/metrics.json (DVC metrics), <out>/speed.csv (DVC plots, x=sample) and <out>/estimates.npz.
Usage: libeamsnet evaluate --pattern missing-2-4 [--params params.yaml] [--set k=v]
       [--windows data/windows] [--model models/<pattern>/model.ckpt] [--out metrics/<pattern>]
"""

from pathlib import Path

from .common import base_parser
from ..config import load_section
from ..errors import DataError
from ..patterns import get_pattern


def main(argv=None):
    p = base_parser(__doc__.splitlines()[0])
    p.add_argument("--pattern", required=True, help="missing-beam pattern, e.g. missing-2-4")
    p.add_argument("--windows", default="data/windows", help="folder with {train,val,test}.npz")
    p.add_argument("--model", default=None, help="checkpoint (default models/<pattern>/model.ckpt)")
    p.add_argument("--out", default=None, help="output folder (default metrics/<pattern>)")
    a = p.parse_args(argv)
    pattern = get_pattern(a.pattern)
    synth_cfg = load_section("synthesize", a.params, a.overrides)
    eval_cfg = load_section("evaluate", a.params, a.overrides)
    model_path = Path(a.model or f"models/{pattern.name}/model.ckpt")
    out = Path(a.out or f"metrics/{pattern.name}")
    if not model_path.is_file():
        raise DataError(model_path, "file", f"does not exist (train it first: dvc repro train@{pattern.name})")

    from ..evaluation.evaluate import evaluate
    from ..models.checkpoint import load_model  # lazy: torch only once the inputs are known to exist

    model = load_model(model_path, expected_pattern=pattern.name)
    res = evaluate(pattern, model, a.windows, synth_cfg, out, eval_cfg)
    from ..mlops import publish  # log into the train stage's MLflow run, register the model version

    publish.log_evaluation_stage(model_path.parent / publish.RUN_FILE, res, [out], model, a.params, a.overrides)
    r = res[eval_cfg.plot_split]
    fmt = lambda x, d: "n/a" if x is None else f"{x:.{d}f}"
    for m in ("model", "ls4", "mmse", "imu_ablation"):
        print(f"{pattern.name} {eval_cfg.plot_split} {m:12s}: RMSE {fmt(r[m]['rmse'], 4)} m/s "
              f"({fmt(r[m]['rmse_pct'], 2)} %), VAF {fmt(r[m]['vaf'], 2)} %")
    return res

