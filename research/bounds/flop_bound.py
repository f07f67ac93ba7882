"""Can a stack of ten networks each train at 4x the plain loop's samples/s on this CPU? (issue #14)

    python research/bounds/flop_bound.py [--recipe default] [--recipe paper] [--windows data/windows] [--epochs 4]
                               [--out research/bounds/results/flop_bound.json]

Per recipe, in one process: the floating-point work of one training sample of the plain loop's network
(missing-2-4, the recipe's architecture), forward + backward, counted by ``torch.utils.flop_counter`` at
batch 32 (matrix products and convolutions only, so a lower bound: the optimizer, activations and copies
are not counted); the plain PyTorch loop's samples/s at batch 32 (bench/pipeline_time.py's
``worker_plain``, the first epoch dropped, the median of the others). Once: this CPU's single-precision
GEMM rate (2048 x 2048 ``torch.mm``, median of 7, torch's default threads), the most arithmetic per second
the stack's kernels could reach.

``needed_gflop_s`` = patterns x 4 x the plain loop's samples/s x FLOP per sample: what ten networks at 4x
the plain loop each would compute per second. ``needed_over_gemm`` > 1 means the #14 throughput target
asks for more arithmetic than this CPU's matrix-product peak, whatever the code.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

from libeamsnet.io import write_json

# the plain loop is the pipeline benchmark's own (bench/pipeline_time.py), so both measure the same loop
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from pipeline_time import PATTERN, ROOT, configs, worker_plain  # noqa: E402

PATTERNS = 10
TARGET = 4.0
BATCH = 32


def flop_per_sample(recipe: str, windows: Path) -> tuple[float, int]:
    """(forward + backward FLOP of one sample, parameters) of the plain loop's network."""
    from libeamsnet.models.checkpoint import read_norm
    from libeamsnet.models.lit_stack import make_net
    from libeamsnet.patterns import get_pattern

    model_cfg, _ = configs(recipe, BATCH, None)
    p = get_pattern(PATTERN)
    net = make_net(model_cfg, p, 0, read_norm(windows) if model_cfg.normalize else None, False)
    acc, gyro = torch.randn(BATCH, 3, model_cfg.window), torch.randn(BATCH, 3, model_cfg.window)
    counter = FlopCounterMode(display=False)
    with counter:
        net(acc, gyro, torch.randn(BATCH, len(p.available))).square().mean().backward()
    return counter.get_total_flops() / BATCH, sum(x.numel() for x in net.parameters())


def gemm_gflop_s(n: int = 2048, reps: int = 7) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(3):
        a @ b
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t)
    return 2 * n**3 / statistics.median(times) / 1e9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--recipe", action="append")
    ap.add_argument("--windows", default=str(ROOT / "data/windows"))
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "flop_bound.json"))
    a = ap.parse_args()
    windows = Path(a.windows)
    peak = gemm_gflop_s()
    result = {
        "command": " ".join(["python", "research/bounds/flop_bound.py", *sys.argv[1:]]),
        "threads": torch.get_num_threads(),
        "gemm_gflop_s": round(peak, 1),
        "patterns": PATTERNS,
        "target_per_model": TARGET,
        "recipes": {},
    }
    for recipe in a.recipe or ["default", "paper"]:
        flop, params = flop_per_sample(recipe, windows)
        run = worker_plain(windows, recipe, BATCH, a.epochs)
        plain = run["n_train"] / statistics.median(run["train_s"][1:])
        needed = PATTERNS * TARGET * plain * flop / 1e9
        result["recipes"][recipe] = {
            "parameters": params,
            "mflop_per_sample": round(flop / 1e6, 3),
            "plain_loop_samples_per_s": round(plain, 1),
            "plain_loop_gflop_s": round(plain * flop / 1e9, 1),
            "needed_gflop_s": round(needed, 1),
            "needed_over_gemm": round(needed / peak, 2),
        }
        print(recipe, result["recipes"][recipe], flush=True)
    write_json(a.out, result)
    print(f"GEMM {peak:.1f} GFLOP/s -> {a.out}")


if __name__ == "__main__":
    main()
