"""DVC stage `evaluate`: score every pattern's network against LS-4, MMSE, the IMU ablation and the
linear reference, in one process, and log each into its MLflow run (registering the model).

Per pattern: <out>/<pattern>/metrics.json (every number), <plots>/<pattern>.csv (DVC plots: sample,
method, speed; one line per method) and <estimates>/<pattern>.npz (per-sample estimates); for all of
them <headline> ({pattern: test speed RMSE/VAF and the references' RMSE}: the DVC metrics).
Usage: libeamsnet evaluate [--pattern missing-2-4 ...] [--params params.yaml] [--set k=v]
       [--windows data/windows] [--models models] [--out metrics/eval] [--plots metrics/plots/speed]
       [--estimates data/eval] [--headline metrics/eval_test.json]
"""

from pathlib import Path

from ..config import load_section, read_params
from ..data.windows import beam_error_model
from ..errors import DataError
from ..io import write_json
from ..patterns import get_pattern
from ..physics.beams import check_error_model
from .common import base_parser, selected_patterns


def _report(name: str, res: dict, split: str) -> None:
    r = res[split]
    fmt = lambda x, d: "n/a" if x is None else f"{x:.{d}f}"
    for m in ("model", "ls4", "mmse", "imu_ablation", "linear", "linear_trainval"):
        if m not in r:  # not scored on this split (linear_trainval on the splits it was fitted on)
            continue
        print(
            f"{name} {split} {m:12s}: RMSE {fmt(r[m]['rmse'], 4)} m/s ({fmt(r[m]['rmse_pct'], 2)} %), "
            f"VAF {fmt(r[m]['vaf'], 2)} %"
        )
    print(f"{name} {split} IMU ablation gap (ablation RMSE / model RMSE): {fmt(r['imu_ablation_gap'], 3)}")


def main(argv=None):
    p = base_parser(__doc__.splitlines()[0])
    p.add_argument(
        "--pattern", action="append", default=None, help="e.g. missing-2-4 (repeatable; default: params.yaml)"
    )
    p.add_argument("--windows", default="data/windows", help="folder with {train,val,test}.npz")
    p.add_argument("--models", default="models", help="folder with <pattern>/model.ckpt and mlflow_run.json")
    p.add_argument("--out", default="metrics/eval", help="metrics: <out>/<pattern>/metrics.json")
    p.add_argument("--plots", default="metrics/plots/speed", help="speed plots: <plots>/<pattern>.csv")
    p.add_argument("--estimates", default="data/eval", help="per-sample estimates: <estimates>/<pattern>.npz")
    p.add_argument("--headline", default=None, help="the few numbers per pattern for `dvc metrics show` (JSON)")
    a = p.parse_args(argv)
    names = selected_patterns(read_params(a.params, a.overrides), a.pattern, a.params)
    synth_cfg = load_section("synthesize", a.params, a.overrides)
    eval_cfg = load_section("evaluate", a.params, a.overrides)
    # LS-4, MMSE and the serving model's tilt use the synthesize section: it must be what the beams were made with
    check_error_model(beam_error_model(a.windows), synth_cfg, str(Path(a.windows) / "norm.json"))
    for name in names:
        if not (Path(a.models) / name / "model.ckpt").is_file():
            raise DataError(
                Path(a.models) / name / "model.ckpt", "file", "does not exist (train it first: dvc repro train)"
            )

    from ..evaluation.evaluate import EvalOutputs, evaluate
    from ..mlops import publish  # log into the train stage's MLflow run, register the model version
    from ..models.checkpoint import load_model  # lazy: torch only once the inputs are known to exist
    from ..models.inference import check_windows_gravity

    results, trackers = {}, {}  # trackers: one MLflow store opened for all the patterns
    for name in names:  # every pattern's run checked first: a stale record stops it before any output or log
        publish.evaluation_run(Path(a.models) / name / publish.RUN_FILE, a.params, a.overrides, trackers, quiet=True)
    for name in names:
        model_path = Path(a.models) / name / "model.ckpt"
        model = load_model(model_path, expected_pattern=name)
        check_windows_gravity(model, model_path, a.windows)
        held = load_model(model_path, name, held_out=True) if model.refitted else None  # val stays held out
        outs = EvalOutputs(
            metrics=Path(a.out) / name / "metrics.json",
            plot=Path(a.plots) / f"{name}.csv",
            estimates=Path(a.estimates) / f"{name}.npz",
        )
        res = evaluate(get_pattern(name), model, a.windows, synth_cfg, outs, eval_cfg, held)
        publish.log_evaluation_stage(
            model_path.parent / publish.RUN_FILE, res, [outs.metrics, outs.plot], model, a.params, a.overrides, trackers
        )
        _report(name, res, eval_cfg.plot_split)
        results[name] = res
    if a.headline:
        from ..evaluation.evaluate import headline

        split = "test" if "test" in eval_cfg.splits else eval_cfg.splits[-1]
        write_json(a.headline, {name: headline(res, split) for name, res in results.items()})
    return results
