"""Time one variant's evaluation (both splits, all references, outputs written) at full size.

Synthetic windows of the real sizes (train 14,000, val 3,500, test 2,000; 3 x 100 IMU windows), the
default ModelConfig (the paper's network), the default EvaluateConfig. Main figure (bench/harness.py
schema): seconds per evaluate() call over ``--repeats`` calls after a warm-up; target < 5 s.
Usage: python bench/eval_speed.py [--repeats 3] [--threads N] [--tiny] [--out bench/results/eval_speed.json]
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import harness
import numpy as np
import torch

from libeamsnet.evaluation.evaluate import EvaluateConfig, evaluate
from libeamsnet.io import save_npz
from libeamsnet.models.config import ModelConfig
from libeamsnet.models.net import LiBeamsNet
from libeamsnet.patterns import get_pattern
from libeamsnet.physics.beams import SynthesizeConfig, synthesize_beams

SIZES = {"train": 14_000, "val": 3_500, "test": 2_000}
TINY_SIZES = {"train": 300, "val": 100, "test": 100}
LIMIT_S = 5.0


def write_windows(d: Path, cfg: SynthesizeConfig, window: int, sizes: dict) -> None:
    rng = np.random.default_rng(0)
    for k, (split, n) in enumerate(sizes.items()):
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
    p = harness.parser("eval_speed", __doc__)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--pattern", default="missing-2-4")
    a = p.parse_args(argv)
    sizes = TINY_SIZES if a.tiny else SIZES
    a.repeats = 2 if a.tiny else a.repeats
    if a.threads:
        torch.set_num_threads(a.threads)
    mach = harness.machine()
    cfg, ecfg, mcfg = SynthesizeConfig(), EvaluateConfig(), ModelConfig()
    pattern = get_pattern(a.pattern)
    torch.manual_seed(0)
    model = LiBeamsNet(mcfg, pattern).eval()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        write_windows(tmp / "windows", cfg, mcfg.window, sizes)
        evaluate(pattern, model, tmp / "windows", cfg, tmp / "warmup", ecfg)  # warm-up (imports, allocator)
        times = []
        for i in range(a.repeats):
            t0 = time.perf_counter()
            res = evaluate(pattern, model, tmp / "windows", cfg, tmp / f"out{i}", ecfg)
            times.append(time.perf_counter() - t0)
    values = {
        "sizes": sizes,
        "batch_size": ecfg.batch_size,
        "torch_threads": torch.get_num_threads(),
        "n_test": res["test"]["model"]["n"],
    }
    result = harness.record("eval_speed", "s", times, target=LIMIT_S, values=values, mach=mach, argv=argv)
    harness.write(a.out, result)
    return 0 if result["median"] < LIMIT_S else 1


if __name__ == "__main__":
    sys.exit(main())
