"""Time one variant's evaluation (both splits, all references, outputs written) at full size.

Synthetic windows of the real sizes (train 14,000, val 3,500, test 2,000; 3 x 100 IMU windows), the
default ModelConfig (the paper's network), the default EvaluateConfig. The requirement is < 5 s.
Usage: python bench/eval_speed.py [--repeats 3] [--threads N] [--out bench/results/eval_speed.json]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from libeamsnet.evaluation.evaluate import EvaluateConfig, evaluate
from libeamsnet.io import save_npz, write_json
from libeamsnet.models.config import ModelConfig
from libeamsnet.models.net import LiBeamsNet
from libeamsnet.patterns import get_pattern
from libeamsnet.physics.beams import SynthesizeConfig, synthesize_beams

SIZES = {"train": 14_000, "val": 3_500, "test": 2_000}
LIMIT_S = 5.0


def write_windows(d: Path, cfg: SynthesizeConfig, window: int) -> None:
    rng = np.random.default_rng(0)
    for k, (split, n) in enumerate(SIZES.items()):
        v = rng.normal([1.2, 0.3, 0.1], [0.3, 0.2, 0.05], (n, 3))
        beams_ref, beams_meas = synthesize_beams(v, cfg, rng)
        save_npz(
            d / f"{split}.npz",
            acc=rng.normal(0, 1, (n, 3, window)).astype(np.float32),
            gyro=rng.normal(0, 0.2, (n, 3, window)).astype(np.float32),
            v=v.astype(np.float32),
            beams_ref=beams_ref.astype(np.float32),
            beams_meas=beams_meas.astype(np.float32),
            time=np.arange(n, dtype=np.float64),
            mission=np.full(n, k, dtype=np.int64),
        )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--pattern", default="missing-2-4")
    p.add_argument("--out", default="bench/results/eval_speed.json")
    a = p.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    cfg, ecfg, mcfg = SynthesizeConfig(), EvaluateConfig(), ModelConfig()
    pattern = get_pattern(a.pattern)
    torch.manual_seed(0)
    model = LiBeamsNet(mcfg, pattern).eval()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        write_windows(tmp / "windows", cfg, mcfg.window)
        evaluate(pattern, model, tmp / "windows", cfg, tmp / "warmup", ecfg)  # warm-up (imports, allocator)
        times = []
        for i in range(a.repeats):
            t0 = time.perf_counter()
            res = evaluate(pattern, model, tmp / "windows", cfg, tmp / f"out{i}", ecfg)
            times.append(time.perf_counter() - t0)
    result = {
        "what": "evaluation.evaluate() of one variant: load train/val/test windows, LiBeamsNet + IMU ablation "
        "inference, LS-4, MMSE, metrics, write metrics.json / speed.csv / estimates.npz",
        "pattern": pattern.name,
        "sizes": SIZES,
        "batch_size": ecfg.batch_size,
        "median_s": statistics.median(times),
        "min_s": min(times),
        "max_s": max(times),
        "runs_s": times,
        "limit_s": LIMIT_S,
        "ok": statistics.median(times) < LIMIT_S,
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "device": "cpu",
        "cpu": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "n_test": res["test"]["model"]["n"],
    }
    write_json(a.out, result)
    print(
        f"evaluate {pattern.name}: median {result['median_s']:.2f} s over {a.repeats} runs "
        f"(min {result['min_s']:.2f}, max {result['max_s']:.2f}; limit {LIMIT_S} s; "
        f"{result['torch_threads']} torch threads) -> {a.out}"
    )
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
