"""Training throughput: a plain PyTorch loop vs. the Lightning path of ``libeamsnet.models.training.train``.

    python bench/train_throughput.py [--n-train 10400] [--n-val 3500] [--epochs 4] [--rounds 3]
                                     [--threads 0] [--data data/windows] [--set train.<field>=<value> ...]
                                     [--out bench/results/train_throughput.json]

Both run the paper's settings (batch 32, RMSprop lr 0.01, the paper model, pattern missing-2-4) on the
same synthetic windows, each in a fresh process (so process-wide settings of one -- thread count,
malloc tuning, compiled kernels -- cannot leak into the other), alternating plain/lightning for
``--rounds`` rounds so that load from other processes hits both alike. The first epoch of every run is
warm-up (torch.compile, caches) and excluded from samples/s; it is reported separately.

plain loop = the reference: tensors preloaded, per step ``x[idx]`` from a fresh ``randperm`` each
epoch, forward, MSE, ``zero_grad``/``backward``/default ``torch.optim.RMSprop`` step, torch defaults.
lightning  = ``train()`` exactly as the pipeline calls it (progress bar off), incl. validation and
checkpointing per epoch; samples/s counts the training steps only (the same work as the plain loop),
``epoch_s`` is the full epoch (training + validation + both checkpoints).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PATTERN = "missing-2-4"
ROOT = Path(__file__).resolve().parents[1]


def make_windows(path: Path, n_train: int, n_val: int, window: int = 100, seed: int = 0) -> None:
    """Random windows with the data contract's shapes/dtypes; beams depend on the IMU so the loss moves."""
    import numpy as np

    from libeamsnet.io import save_npz

    rng = np.random.default_rng(seed)
    h = np.array([[0.5, 0.5, 0.7], [-0.5, 0.5, 0.7], [0.5, -0.5, 0.7], [-0.5, -0.5, 0.7]], np.float32)
    for split, n in (("train", n_train), ("val", n_val), ("test", n_val)):
        acc = rng.normal(0, 1, (n, 3, window)).astype(np.float32)
        gyro = rng.normal(0, 0.1, (n, 3, window)).astype(np.float32)
        v = (0.5 * acc.mean(2) + rng.normal(0, 0.1, (n, 3))).astype(np.float32)
        ref = v @ h.T
        meas = (1.01 * ref + 0.01 + rng.normal(0, 0.01, ref.shape)).astype(np.float32)
        save_npz(
            path / f"{split}.npz",
            acc=acc,
            gyro=gyro,
            v=v,
            beams_ref=ref,
            beams_meas=meas,
            time=np.arange(n, dtype=np.float64),
            mission=np.zeros(n, np.int64),
        )


def worker_plain(windows: Path, epochs: int, threads: int = 0) -> dict:
    import torch

    if threads > 0:
        torch.set_num_threads(threads)

    from libeamsnet.models.config import ModelConfig
    from libeamsnet.models.net import LiBeamsNet
    from libeamsnet.patterns import get_pattern

    p = get_pattern(PATTERN)
    with __import__("numpy").load(windows / "train.npz") as z:
        acc, gyro = torch.from_numpy(z["acc"]), torch.from_numpy(z["gyro"])
        beams = torch.from_numpy(z["beams_meas"])
    x_beams, y = beams[:, p.available_idx].contiguous(), beams[:, p.missing_idx].contiguous()
    n = acc.shape[0]
    torch.manual_seed(0)
    model = LiBeamsNet(ModelConfig(), p)
    opt = torch.optim.RMSprop(model.parameters(), lr=0.01)
    times, cpu = [], []
    for _ in range(epochs):
        t, c = time.perf_counter(), time.process_time()
        perm = torch.randperm(n)
        for i in range(0, n, 32):
            idx = perm[i : i + 32]
            loss = torch.nn.functional.mse_loss(model(acc[idx], gyro[idx], x_beams[idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return {"n_train": n, "train_s": times, "train_cpu_s": cpu, "threads": torch.get_num_threads()}


def worker_lightning(windows: Path, epochs: int, overrides: list[str]) -> dict:
    t_import = time.perf_counter()
    import lightning.pytorch as pl
    import torch

    from libeamsnet.config import build
    from libeamsnet.models.config import ModelConfig, TrainConfig
    from libeamsnet.models.training import train

    t_imported = time.perf_counter()
    import yaml

    kv = {k: yaml.safe_load(v) for k, v in (o.removeprefix("train.").split("=", 1) for o in overrides)}
    cfg = build(TrainConfig, {"epochs": epochs, "progress_bar": False, **kv}, "bench")

    class EpochClock(pl.Callback):  # full epoch wall time (training + validation + checkpoints), CPU time
        def __init__(self):
            self.ends, self.cpu = [], []

        def on_train_epoch_start(self, trainer, pl_module):
            self.c0 = time.process_time()

        def on_validation_epoch_start(self, trainer, pl_module):  # = end of the epoch's training steps
            self.cpu.append(time.process_time() - self.c0)

        def on_train_epoch_end(self, trainer, pl_module):
            self.ends.append(time.perf_counter())

    clock = EpochClock()
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        metrics = train(PATTERN, ModelConfig(), cfg, windows, out, callbacks=[clock])
        hist = torch.load(Path(out) / "model.ckpt", weights_only=True)["libeamsnet_history"]
    epoch_s = [b - a for a, b in zip([t0] + clock.ends[:-1], clock.ends)]
    return {
        "n_train": metrics["n_train"],
        "train_s": [h["train_time_s"] for h in hist],
        "epoch_s": epoch_s,
        "train_cpu_s": clock.cpu,
        "import_s": t_imported - t_import,
        "train_call_s": metrics["wall_time_s"],
        "threads": torch.get_num_threads(),
        "config": {k: getattr(cfg, k) for k in kv},
    }


def run_worker(kind: str, windows: Path, epochs: int, overrides: list[str], threads: int) -> dict:
    cmd = [
        sys.executable,
        __file__,
        "--worker",
        kind,
        "--windows",
        str(windows),
        "--epochs",
        str(epochs),
        "--threads",
        str(threads),
    ]
    for o in overrides:
        cmd += ["--set", o]
    t = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if res.returncode != 0:
        sys.exit(f"{kind} worker failed:\n{res.stderr[-3000:]}")
    out = json.loads(res.stdout.strip().splitlines()[-1])
    out["process_s"] = time.perf_counter() - t
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n-train", type=int, default=10400)
    ap.add_argument("--n-val", type=int, default=3500)
    ap.add_argument("--epochs", type=int, default=4, help="per run, the first one is warm-up")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--set", action="append", default=[], help="train.<field>=<value> for the lightning run")
    ap.add_argument(
        "--threads",
        type=int,
        default=0,
        help="torch threads for both runs (0: torch's default; 1 is steadier on a busy machine)",
    )
    ap.add_argument(
        "--data",
        help="train on an existing windows folder (e.g. data/windows, the pipeline's"
        " data) instead of synthetic windows; with --epochs 50 this is a whole paper-settings run",
    )
    ap.add_argument("--out", default=str(ROOT / "bench/results/train_throughput.json"))
    ap.add_argument("--worker", choices=["plain", "lightning"], help=argparse.SUPPRESS)
    ap.add_argument("--windows", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        overrides = a.set + ([f"train.num_threads={a.threads}"] if a.threads > 0 else [])
        fn = (
            (lambda w, e: worker_plain(w, e, a.threads))
            if a.worker == "plain"
            else (lambda w, e: worker_lightning(w, e, overrides))
        )
        print(json.dumps(fn(Path(a.windows), a.epochs)))
        return

    load0 = os.getloadavg()
    if load0[0] > 0.5 * (os.cpu_count() or 1):
        print(
            f"note: load average {load0[0]:.1f} on {os.cpu_count()} CPUs: other processes share the CPU;"
            " compare the ratios, not the absolute figures",
            flush=True,
        )
    runs = {"plain": [], "lightning": []}
    with tempfile.TemporaryDirectory() as tmp:
        windows = Path(a.data).resolve() if a.data else Path(tmp)
        if not a.data:
            make_windows(windows, a.n_train, a.n_val)
        for r in range(a.rounds):
            for kind in ("plain", "lightning"):
                res = run_worker(kind, windows, a.epochs, a.set, a.threads)
                runs[kind].append(res)
                print(f"round {r + 1} {kind:9s} train s/epoch {[round(x, 3) for x in res['train_s']]}", flush=True)

    def steady(kind, key="train_s"):
        return [x for res in runs[kind] for x in res[key][1:]]  # drop each run's warm-up epoch

    n = runs["plain"][0]["n_train"]
    plain, lit = steady("plain"), steady("lightning")
    # Whole runs, warm-up epoch included: what a stage of this many epochs spends in training steps.
    whole = {k: n * a.epochs / statistics.median(sum(res["train_s"]) for res in runs[k]) for k in runs}
    sps = {k: n / statistics.median(v) for k, v in (("plain", plain), ("lightning", lit))}
    sps_best = {k: n / min(v) for k, v in (("plain", plain), ("lightning", lit))}
    # CPU time (both threads) per training epoch: barely affected by other processes' time slices.
    sps_cpu = {k: n / statistics.median(steady(k, "train_cpu_s")) for k in ("plain", "lightning")}
    epoch_s = statistics.median(steady("lightning", "epoch_s"))
    first_epoch_s = statistics.median(res["epoch_s"][0] for res in runs["lightning"])
    process_s = statistics.median(res["process_s"] for res in runs["lightning"])
    # One pipeline stage = a fresh process: startup + imports + data + compile + epochs. process_s of a
    # run with E epochs = overhead + first epoch + (E-1) * epoch_s; extrapolate to 50 epochs.
    overhead_s = process_s - first_epoch_s - (a.epochs - 1) * epoch_s
    stage_50_s = overhead_s + first_epoch_s + 49 * epoch_s
    result = {
        "command": " ".join([Path(sys.executable).name, "bench/train_throughput.py", *sys.argv[1:]]),
        "n_train": n,
        "n_val": None if a.data else a.n_val,
        "epochs_per_run": a.epochs,
        "rounds": a.rounds,
        "overrides": a.set,
        "threads": a.threads,
        "plain_samples_per_s": round(sps["plain"], 1),
        "lightning_samples_per_s": round(sps["lightning"], 1),
        "ratio": round(sps["lightning"] / sps["plain"], 3),
        "plain_samples_per_s_best_epoch": round(sps_best["plain"], 1),
        "lightning_samples_per_s_best_epoch": round(sps_best["lightning"], 1),
        "ratio_best_epoch": round(sps_best["lightning"] / sps_best["plain"], 3),
        "plain_samples_per_cpu_s": round(sps_cpu["plain"], 1),
        "lightning_samples_per_cpu_s": round(sps_cpu["lightning"], 1),
        "ratio_cpu_time": round(sps_cpu["lightning"] / sps_cpu["plain"], 3),
        "data": str(a.data) if a.data else "synthetic",
        "plain_samples_per_s_whole_run": round(whole["plain"], 1),
        "lightning_samples_per_s_whole_run": round(whole["lightning"], 1),
        "ratio_whole_run": round(whole["lightning"] / whole["plain"], 3),
        "lightning_epoch_s_full": round(epoch_s, 3),
        "lightning_first_epoch_s": round(first_epoch_s, 3),
        "lightning_process_overhead_s": round(overhead_s, 2),
        "estimate_stage_50_epochs_s": round(stage_50_s, 1),
        "estimate_10_patterns_x_50_epochs_min": round(10 * stage_50_s / 60, 2),
        "runs": runs,
        "host": {
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "loadavg_start": load0,
            "loadavg_end": os.getloadavg(),
            "torch": __import__("torch").__version__,
        },
    }
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(
        f"plain loop  {result['plain_samples_per_s']:8.0f} samples/s (median epoch; best {result['plain_samples_per_s_best_epoch']:.0f})"
    )
    print(
        f"lightning   {result['lightning_samples_per_s']:8.0f} samples/s (median epoch; best {result['lightning_samples_per_s_best_epoch']:.0f})"
    )
    print(
        f"ratio       {result['ratio']:8.2f}x (best-epoch ratio {result['ratio_best_epoch']:.2f}x,"
        f" CPU-time ratio {result['ratio_cpu_time']:.2f}x: {sps_cpu['plain']:.0f} vs {sps_cpu['lightning']:.0f}"
        " samples per CPU-second)"
    )
    print(
        f"whole runs  {result['ratio_whole_run']:8.2f}x ({whole['plain']:.0f} vs {whole['lightning']:.0f} samples/s over"
        f" all {a.epochs} epochs, warm-up included)"
    )
    print(
        f"full epoch ({n} windows, incl. validation + checkpoints): {epoch_s:.2f} s; first epoch {first_epoch_s:.2f} s;"
        f" per-process overhead {overhead_s:.1f} s"
    )
    print(f"estimate: one 50-epoch stage {stage_50_s:.0f} s; 10 patterns {10 * stage_50_s / 60:.1f} min  -> {out}")


if __name__ == "__main__":
    main()
