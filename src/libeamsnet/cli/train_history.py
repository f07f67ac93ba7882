"""DVC stage `train_history`: per pattern, the history network (models/history.py) trained on outages
drawn from the training split and validated on those of the validation split.

Reads data/raw/{train,val}.npz and meta.json (vehicle), data/beams/{train,val}.npz, with
`history.memoryless` models/<pattern>/model.ckpt (the memoryless networks, an input), and the `history`,
`synthesize` (tilt), `window` and `patterns` sections. Writes <out>/<pattern>.pt and <metrics> ({pattern:
{val_loss, val_loss_dead_reckoning, best_over_dead_reckoning, best_epoch, n_train, n_val, seconds}}, DVC
metrics) and logs experiment `<tracking.experiment>-history` in MLflow (mlops/history_runs.py).
Usage: libeamsnet train_history [--pattern missing-2-4 ...] [--params params.yaml] [--set k=v]
       [--raw data/raw] [--beams data/beams] [--models models] [--out history_models] [--metrics metrics/history_train.json]
"""

import time
from pathlib import Path

from ..config import load_section, read_params
from ..data.rawdata import load_split, load_vehicle
from ..data.windows import beam_error_model
from ..errors import DataError
from ..io import load_npz, write_json
from ..physics.beams import ERROR_MODEL_FILE, check_error_model
from .common import base_parser, selected_patterns


def _split(a, name: str):
    raw = load_split(Path(a.raw) / f"{name}.npz")
    if raw.dvl_attitude is None:
        raise DataError(Path(a.raw) / f"{name}.npz", "dvl_attitude", "the history network needs the attitude channel")
    return raw, load_npz(Path(a.beams) / f"{name}.npz", {"beams_meas": 2})["beams_meas"]


def _memoryless_nets(models: Path, names: list[str]) -> dict:
    """The patterns' LiBeamsNet models (history.memoryless: their regression is an input): the final
    networks, the ones the outage stage and predict feed it (with train.refit_skip their regression is
    then in-sample on val as on train)."""
    from ..models.checkpoint import load_model

    missing = [n for n in names if not (models / n / "model.ckpt").is_file()]
    if missing:
        raise DataError(
            models / missing[0] / "model.ckpt",
            "file",
            "missing: history.memoryless needs the pattern's "
            "trained LiBeamsNet (stage train), or set history.memoryless: false",
        )
    return {n: load_model(models / n / "model.ckpt", n) for n in names}


def main(argv=None):
    p = base_parser(__doc__.splitlines()[0])
    p.add_argument(
        "--pattern", action="append", default=None, help="e.g. missing-2-4 (repeatable; default: params.yaml)"
    )
    for name, default in (
        ("raw", "data/raw"),
        ("beams", "data/beams"),
        ("models", "models"),
        ("out", "history_models"),
        ("metrics", "metrics/history_train.json"),
    ):
        p.add_argument(f"--{name}", default=default)
    a = p.parse_args(argv)
    names = selected_patterns(read_params(a.params, a.overrides), a.pattern, a.params)
    cfg = load_section("history", a.params, a.overrides)
    synth = load_section("synthesize", a.params, a.overrides)
    check_error_model(beam_error_model(a.beams), synth, str(Path(a.beams) / ERROR_MODEL_FILE))
    tilt = synth.tilt_deg
    vehicle = load_vehicle(a.raw)
    from ..mlops.side_runs import check_side_store
    from ..models.history import draw, geometry, save_history  # lazy: torch once the inputs are known
    from ..models.history_stack import fit_histories

    check_side_store(read_params(a.params, a.overrides), "history")  # a dead server: before training and writing

    geo = geometry(vehicle, tilt)
    window = load_section("window", a.params, a.overrides)
    nets = _memoryless_nets(Path(a.models), names) if cfg.memoryless else {}
    train, val = (draw(*_split(a, name), geo, cfg, window) for name in ("train", "val"))  # shared by every pattern
    t0 = time.perf_counter()
    trained = fit_histories(names, train, val, cfg, nets)  # the patterns of one shape as one stack
    metrics, fits = {}, {}
    for name, (net, info) in trained.items():
        # the file holds no timing: equal weights give equal bytes (DVC then skips the outage stage)
        save_history(Path(a.out) / f"{name}.pt", net, name, cfg, {k: v for k, v in info.items() if k != "seconds"})
        info["best_over_dead_reckoning"] = info["val_loss"] / info["val_loss_dead_reckoning"]
        fits[name] = info
        metrics[name] = {k: v for k, v in info.items() if k != "curve"}  # seconds: of its (stack's) fit
        print(
            f"train_history {name}: validation MSE {info['val_loss']:.5f} (dead reckoning alone "
            f"{info['val_loss_dead_reckoning']:.5f}), {info['n_train']} training samples",
            flush=True,
        )
    print(f"train_history: {len(names)} networks in {time.perf_counter() - t0:.1f} s", flush=True)
    write_json(a.metrics, metrics)
    from ..mlops.history_runs import log_history

    log_history(fits, a.out, a.params, a.overrides, a.beams)
    return metrics
