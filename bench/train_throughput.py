"""Training throughput: a plain PyTorch loop vs. the Lightning path of ``libeamsnet.models.training.train``.

    python bench/train_throughput.py [--n-train 10400] [--n-val 3500] [--epochs 4] [--rounds 3]
                                     [--threads 0] [--data data/windows] [--set train.<field>=<value> ...]
                                     [--tiny] [--out bench/results/train_throughput.json]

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
Main figure (bench/harness.py schema): the Lightning path's training samples/s per round (median of the
round's steady epochs); the plain loop's, the ratios and the per-stage estimates under ``values``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import harness

PATTERN = "missing-2-4"
ROOT = harness.REPO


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


def summarize(runs: dict, epochs: int) -> tuple[list[float], dict]:
    """-> (Lightning samples/s per round, the other figures)."""

    def steady(kind, key="train_s"):
        return [x for res in runs[kind] for x in res[key][1:]]  # drop each run's warm-up epoch

    n = runs["plain"][0]["n_train"]
    per_round = [n / statistics.median(res["train_s"][1:]) for res in runs["lightning"]]
    # Whole runs, warm-up epoch included: what a stage of this many epochs spends in training steps.
    whole = {k: n * epochs / statistics.median(sum(res["train_s"]) for res in runs[k]) for k in runs}
    sps = {k: n / statistics.median(steady(k)) for k in runs}
    sps_best = {k: n / min(steady(k)) for k in runs}
    # CPU time (both threads) per training epoch: barely affected by other processes' time slices.
    sps_cpu = {k: n / statistics.median(steady(k, "train_cpu_s")) for k in runs}
    epoch_s = statistics.median(steady("lightning", "epoch_s"))
    first_epoch_s = statistics.median(res["epoch_s"][0] for res in runs["lightning"])
    process_s = statistics.median(res["process_s"] for res in runs["lightning"])
    # One pipeline stage = a fresh process: startup + imports + data + compile + epochs. process_s of a
    # run with E epochs = overhead + first epoch + (E-1) * epoch_s; extrapolate to 50 epochs.
    overhead_s = process_s - first_epoch_s - (epochs - 1) * epoch_s
    stage_50_s = overhead_s + first_epoch_s + 49 * epoch_s
    return per_round, {
        "n_train": n,
        "epochs_per_run": epochs,
        "plain_samples_per_s": sps["plain"],
        "lightning_samples_per_s": sps["lightning"],
        "ratio": sps["lightning"] / sps["plain"],
        "ratio_best_epoch": sps_best["lightning"] / sps_best["plain"],
        "plain_samples_per_cpu_s": sps_cpu["plain"],
        "lightning_samples_per_cpu_s": sps_cpu["lightning"],
        "ratio_cpu_time": sps_cpu["lightning"] / sps_cpu["plain"],
        "ratio_whole_run": whole["lightning"] / whole["plain"],
        "lightning_epoch_s_full": epoch_s,
        "lightning_first_epoch_s": first_epoch_s,
        "lightning_process_overhead_s": overhead_s,
        "estimate_stage_50_epochs_s": stage_50_s,
    }


def main(argv=None) -> None:
    ap = harness.parser("train_throughput", __doc__)
    ap.add_argument("--n-train", type=int, default=10400)
    ap.add_argument("--n-val", type=int, default=3500)
    ap.add_argument("--epochs", type=int, default=4, help="per run, the first one is warm-up")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--set", action="append", default=[], help="train.<field>=<value> for the lightning run")
    ap.add_argument("--threads", type=int, default=0, help="torch threads for both runs (0: torch's default)")
    ap.add_argument("--data", help="train on an existing windows folder (e.g. data/windows) instead of synthetic")
    ap.add_argument("--worker", choices=["plain", "lightning"], help=argparse.SUPPRESS)
    ap.add_argument("--windows", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        overrides = a.set + ([f"train.num_threads={a.threads}"] if a.threads > 0 else [])
        if a.worker == "plain":
            print(json.dumps(worker_plain(Path(a.windows), a.epochs, a.threads)))
        else:
            print(json.dumps(worker_lightning(Path(a.windows), a.epochs, overrides)))
        return
    if a.tiny:
        a.n_train, a.n_val, a.epochs, a.rounds = 256, 64, 2, 1
    mach = harness.machine()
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
    per_round, values = summarize(runs, a.epochs)
    values.update(threads=a.threads, loadavg_end_1min=os.getloadavg()[0])
    res = harness.record("train_throughput", "samples/s", per_round, target=None, values=values, mach=mach, argv=argv)
    harness.write(a.out, res)


if __name__ == "__main__":
    main()
