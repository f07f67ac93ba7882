"""The whole pipeline's time against the plain PyTorch loop, measured in one run.

    python bench/pipeline_time.py [--recipe default] [--recipe paper] [--epochs 4] [--rounds 3]
                                  [--windows data/windows] [--params params.yaml] [--tiny]
                                  [--out bench/results/pipeline_time.json]

For each recipe, in this order and each in a fresh process:
1. ``repro``: a from-scratch ``dvc repro`` of the default pipeline (all stages, every pattern of
   params.yaml, MLflow on, into a temporary copy of the project: dvc.yaml, pipelines/, src/, params.yaml
   with ``train.recipe`` set) -> ``repro_seconds``.
2. ``plain``: the plain PyTorch loop, one network (missing-2-4, the recipe's architecture and optimizer),
   tensors preloaded, ``x[idx]`` from a fresh ``randperm`` per epoch, forward, MSE, ``zero_grad``,
   ``backward``, step; at the recipe's batch size and at batch 32.
3. ``stack``: ``models.training.train_patterns`` on every pattern at once (the pipeline's trainer, with
   validation and checkpoints each epoch; early stopping off so that every network runs every epoch),
   at the same two batch sizes. samples/s per model = training windows / training-step seconds of an
   epoch (every network sees every window).
The first epoch of each throughput run is warm-up and dropped; medians over ``--rounds`` alternating rounds.

``repro_ratio`` = repro_seconds / the plain loop's time for the pipeline's nominal training work
(patterns x the recipe's epochs x training windows at the plain loop's samples/s at the recipe's batch
size); the target is <= 0.35. ``ratio`` = the stack's samples/s per model / the plain loop's at batch 32
(target >= 4). Early stopping makes the pipeline do less than the nominal work: ``epochs_run`` says how much.
Main figure (bench/harness.py schema): ``repro_seconds`` of the first recipe (one round); the ratios and
throughputs of every recipe under ``values``. ``--tiny``: one recipe, 2 epochs, 1 round, batch 32 only
(pass a tiny ``--params`` and ``--windows``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import harness

ROOT = harness.REPO
PARAMS = ROOT / "params.yaml"
PATTERN = "missing-2-4"


def configs(recipe: str, batch_size: int | None, epochs: int | None, params: Path = PARAMS):
    from libeamsnet.models.config import load_model_config, load_train_config

    sets = [f"train.recipe={recipe}", "train.progress_bar=false"]
    sets += [f"train.batch_size={batch_size}"] if batch_size else []
    sets += [f"train.epochs={epochs}", "train.patience=0", "train.warmup_epochs=0"] if epochs else []
    return load_model_config(params, sets), load_train_config(params, sets)


def worker_plain(windows: Path, recipe: str, batch: int, epochs: int, params: Path = PARAMS) -> dict:
    import numpy as np
    import torch

    from libeamsnet.models.checkpoint import read_norm
    from libeamsnet.models.lit_stack import make_net
    from libeamsnet.patterns import get_pattern

    model_cfg, train_cfg = configs(recipe, batch, None, params)
    p = get_pattern(PATTERN)
    with np.load(windows / "train.npz") as z:
        acc, gyro, beams = (torch.from_numpy(z[k]) for k in ("acc", "gyro", "beams_meas"))
    x_beams, y = beams[:, p.available_idx].contiguous(), beams[:, p.missing_idx].contiguous()
    net = make_net(model_cfg, p, 0, read_norm(windows) if model_cfg.normalize else None, False)
    if train_cfg.optimizer == "adamw":
        opt = torch.optim.AdamW(net.parameters(), lr=train_cfg.lr, weight_decay=train_cfg.weight_decay)
    else:
        opt = torch.optim.RMSprop(net.parameters(), lr=train_cfg.lr)
    n, times = acc.shape[0], []
    for _ in range(epochs):
        t = time.perf_counter()
        perm = torch.randperm(n)
        for i in range(0, n, batch):
            idx = perm[i : i + batch]
            loss = torch.nn.functional.mse_loss(net(acc[idx], gyro[idx], x_beams[idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            if train_cfg.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(net.parameters(), train_cfg.grad_clip)
            opt.step()
        times.append(time.perf_counter() - t)
    return {"n_train": n, "train_s": times, "threads": torch.get_num_threads()}


def worker_stack(windows: Path, recipe: str, batch: int, epochs: int, params: Path = PARAMS) -> dict:
    import yaml

    from libeamsnet.models.training import TrainOutputs, train_patterns

    patterns = yaml.safe_load(params.read_text())["patterns"]
    model_cfg, train_cfg = configs(recipe, batch, epochs, params)
    with tempfile.TemporaryDirectory() as out:
        train_patterns(patterns, model_cfg, train_cfg, windows, TrainOutputs.in_root(out, patterns))
        import torch

        hist = torch.load(Path(out) / patterns[0] / "model.ckpt", weights_only=False)["libeamsnet_history"]
    with __import__("numpy").load(windows / "train.npz") as z:
        n = len(z["v"])
    return {"n_train": n, "patterns": len(patterns), "train_s": [h["train_time_s"] for h in hist if h["epoch"] > 0]}


def project_copy(dest: Path, recipe: str, params_file: Path = PARAMS) -> Path:
    """A throwaway copy of the project (dvc.yaml, pipelines/, src/; configs/ and results/ when present)
    running ``params_file`` with ``train.recipe`` set, MLflow into the copy."""
    import yaml

    dest.mkdir(parents=True)
    shutil.copy(ROOT / "dvc.yaml", dest / "dvc.yaml")
    for d in ("pipelines", "src", "configs", "results"):
        if (ROOT / d).is_dir():
            shutil.copytree(ROOT / d, dest / d, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    params = yaml.safe_load(params_file.read_text())
    params["train"]["recipe"] = recipe
    params["download"]["progress"] = False
    params["train"]["progress_bar"] = False
    params["tracking"]["uri"] = f"sqlite:///{dest / 'mlruns' / 'mlflow.db'}"
    (dest / "mlruns").mkdir()
    (dest / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    for args in (["init", "--no-scm", "-q"], ["config", "core.analytics", "false"]):
        subprocess.run([sys.executable, "-m", "dvc", *args], cwd=dest, check=True)
    shutil.copytree(ROOT / ".dvc/plots", dest / ".dvc/plots", dirs_exist_ok=True)
    return dest


def dvc_env() -> dict:
    """dvc.yaml's ``python`` must be this interpreter; the copy's MLflow store, not an inherited one."""
    env = {k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "MLFLOW_REGISTRY_URI")}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["MPLBACKEND"] = "Agg"
    return env


def repro(recipe: str, params_file: Path) -> dict:
    env = dvc_env()
    with tempfile.TemporaryDirectory() as tmp:
        repo = project_copy(Path(tmp) / "repo", recipe, params_file)
        env["LIBEAMSNET_MLFLOW_DIR"] = str(repo)
        t = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "dvc", "repro"], cwd=repo, env=env, capture_output=True, text=True)
        seconds = time.perf_counter() - t
        if r.returncode != 0:
            sys.exit(f"dvc repro ({recipe}) failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
        train = json.loads((repo / "metrics/train.json").read_text())
        stages = [ln.split("'")[1] for ln in r.stdout.splitlines() if ln.startswith("Running stage")]
    first = next(iter(train.values()))
    return {
        "repro_seconds": round(seconds, 1),
        "stages": stages,
        "n_train": first["n_train"],
        "train_wall_s": first["wall_time_s"],
        "train_samples_per_s_per_model_pipeline": first["samples_per_s"],
        "epochs_run": {p: m["epochs_run"] for p, m in train.items()},
    }


def run_worker(kind: str, windows: Path, recipe: str, batch: int, epochs: int, params: Path) -> dict:
    cmd = [sys.executable, __file__, "--worker", kind, "--windows", str(windows), "--recipe", recipe]
    cmd += ["--batch", str(batch), "--epochs", str(epochs), "--params", str(params)]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if res.returncode != 0:
        sys.exit(f"{kind} worker failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def throughput(windows: Path, recipe: str, batch: int, epochs: int, rounds: int, params: Path) -> dict:
    runs = {"plain": [], "stack": []}
    for r in range(rounds):
        for kind in runs:
            runs[kind].append(run_worker(kind, windows, recipe, batch, epochs, params))
            print(
                f"{recipe} batch {batch} round {r + 1} {kind}: s/epoch "
                f"{[round(x, 2) for x in runs[kind][-1]['train_s']]}",
                flush=True,
            )
    n = runs["plain"][0]["n_train"]
    plain = n / statistics.median(x for res in runs["plain"] for x in res["train_s"][1:])
    stack = n / statistics.median(x for res in runs["stack"] for x in res["train_s"][1:])
    return {
        "batch_size": batch,
        "plain_loop_samples_per_s": round(plain, 1),
        "train_samples_per_s_per_model": round(stack, 1),
        "ratio": round(stack / plain, 3),
        "patterns": runs["stack"][0]["patterns"],
    }


def measure(recipe: str, windows: Path, a) -> dict:
    import yaml

    params = Path(a.params).resolve()
    _, train_cfg = configs(recipe, None, None, params)
    patterns = yaml.safe_load(params.read_text())["patterns"]
    out = {"recipe_batch_size": train_cfg.batch_size, "recipe_epochs": train_cfg.epochs}
    out.update(repro(recipe, params))
    print(f"{recipe}: dvc repro {out['repro_seconds']} s", flush=True)
    batches = [32] if a.tiny else sorted({train_cfg.batch_size, 32})  # tiny: one batch size stands for both
    out["throughput"] = {str(b): throughput(windows, recipe, b, a.epochs, a.rounds, params) for b in batches}
    b32 = out["throughput"]["32"]
    own = out["throughput"].get(str(train_cfg.batch_size), b32)
    out.update(
        plain_loop_samples_per_s=b32["plain_loop_samples_per_s"],
        train_samples_per_s_per_model=b32["train_samples_per_s_per_model"],
        ratio=b32["ratio"],
    )
    work = len(patterns) * train_cfg.epochs * out["n_train"]
    plain_s = work / own["plain_loop_samples_per_s"]
    out.update(plain_loop_seconds_for_the_work=round(plain_s, 1), repro_ratio=round(out["repro_seconds"] / plain_s, 3))
    return out


def main(argv=None) -> None:
    ap = harness.parser("pipeline_time", __doc__)
    ap.add_argument("--recipe", action="append", default=None, help="default | paper (repeatable; default: both)")
    ap.add_argument("--epochs", type=int, default=4, help="epochs per throughput run (the first is warm-up)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--windows", default="data/windows", help="the pipeline's windows (for the throughput runs)")
    ap.add_argument("--params", default=str(PARAMS), help="the params file the project copy runs")
    ap.add_argument("--worker", choices=["plain", "stack"], help=argparse.SUPPRESS)
    ap.add_argument("--batch", type=int, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        fn = worker_plain if a.worker == "plain" else worker_stack
        print(json.dumps(fn(Path(a.windows).resolve(), a.recipe[0], a.batch, a.epochs, Path(a.params).resolve())))
        return
    if a.tiny:
        a.recipe, a.epochs, a.rounds = a.recipe or ["default"], 2, 1
    windows = Path(a.windows).resolve()
    if not (windows / "train.npz").is_file():
        sys.exit(f"{windows}/train.npz: not found (run `dvc repro window` first, or pass --windows)")
    mach = harness.machine()
    recipes = {r: measure(r, windows, a) for r in (a.recipe or ["default", "paper"])}
    first = next(iter(recipes.values()))
    values = {
        **{k: first[k] for k in ("repro_ratio", "ratio", "train_samples_per_s_per_model", "plain_loop_samples_per_s")},
        "recipes": recipes,
        "loadavg_end_1min": os.getloadavg()[0],
    }
    res = harness.record(
        "pipeline_time", "s", [first["repro_seconds"]], target=None, values=values, mach=mach, argv=argv
    )
    harness.write(a.out, res)
    for r, m in recipes.items():
        print(
            f"{r}: repro {m['repro_seconds']} s, repro_ratio {m['repro_ratio']}; batch 32: stack "
            f"{m['train_samples_per_s_per_model']} samples/s per model vs plain {m['plain_loop_samples_per_s']}"
            f" -> {m['ratio']}x"
        )


if __name__ == "__main__":
    main()
