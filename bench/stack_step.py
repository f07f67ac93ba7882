"""One training step of the six pair networks as a stack: batched kernels vs vmap vs one plain network.

    python bench/stack_step.py [--windows data/windows] [--batch 32] [--rounds 7] [--tiny]
                               [--out bench/results/stack_step.json]

Per recipe (default, paper): the step = forward, MSE, backward, per-network clipping, one optimizer
step (AdamW / RMSprop as the recipe), on random inputs of the windows' shape, timed as the median of
``--rounds`` alternating rounds of 100 steps after 10 warm-up steps:
``plain`` one network (missing-2-4) with torch's clip_grad_norm_, ``vmap`` the six pair networks through
``StackedNets.forward_vmap``, ``fused`` through ``StackedNets.forward`` (``models/stack_forward.py``).
Then the optimizer on subnormal moments: one fused AdamW step over (6, 256, 128) parameters whose first
moment is 1e-3 (normal), 1e-39 (subnormal), and 1e-39 under flush-to-zero (``train.flush_denormal``).
Main figure (bench/harness.py schema): the default recipe's fused stack step [ms] per round; the rest
under ``values``.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import harness
import torch

from libeamsnet.models.checkpoint import read_norm
from libeamsnet.models.components.numerics import flush_to_zero
from libeamsnet.models.config import load_model_config
from libeamsnet.models.lit_stack import make_net
from libeamsnet.models.stack import StackedNets, clip_per_network
from libeamsnet.patterns import get_pattern

ROOT = harness.REPO
PAIRS = ["missing-1-2", "missing-1-3", "missing-1-4", "missing-2-3", "missing-2-4", "missing-3-4"]


def optimizer(recipe: str, params):
    if recipe == "paper":
        return torch.optim.RMSprop(params, lr=0.01)
    return torch.optim.AdamW(params, lr=1e-3, weight_decay=1e-4, fused=True)


def steps(recipe: str, windows: Path, batch: int, rounds: int, n: int = 100) -> dict:
    cfg = load_model_config(ROOT / "params.yaml", [f"train.recipe={recipe}"])
    norm = read_norm(windows) if cfg.normalize else None
    acc, gyro = torch.randn(batch, 3, cfg.window), 0.1 * torch.randn(batch, 3, cfg.window)
    net = make_net(cfg, get_pattern("missing-2-4"), 0, norm, True)
    x1, y1 = torch.randn(batch, 2), torch.randn(batch, 2)
    opt1 = optimizer(recipe, net.parameters())
    stack = StackedNets([make_net(cfg, get_pattern(p), 0, norm, True) for p in PAIRS])
    stack.set_train_mode(True)
    xs, ys = torch.randn(len(PAIRS), batch, 2), torch.randn(len(PAIRS), batch, 2)
    opt = optimizer(recipe, stack.parameters())

    def plain():
        loss = torch.nn.functional.mse_loss(net(acc, gyro, x1), y1)
        opt1.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt1.step()

    def stacked(forward):
        def step():
            loss = (forward(acc, gyro, xs) - ys).square().mean(dim=(1, 2)).sum()
            opt.zero_grad()
            loss.backward()
            clip_per_network(list(stack.parameters()), 1.0)
            opt.step()

        return step

    fns = {"plain": plain, "vmap": stacked(stack.forward_vmap), "fused": stacked(stack.forward)}
    times = {k: [] for k in fns}
    for _ in range(rounds):
        for k, f in fns.items():
            for _ in range(max(1, n // 10)):
                f()
            t = time.perf_counter()
            for _ in range(n):
                f()
            times[k].append((time.perf_counter() - t) * 1e3 / n)  # ms per step
    ms = {k: round(statistics.median(v), 3) for k, v in times.items()}
    return {
        "ms_per_step": ms,
        "rounds_ms": times,
        "networks": len(PAIRS),
        "batch": batch,
        "fused_vs_vmap": round(ms["vmap"] / ms["fused"], 2),
        "stack_work_per_s_vs_plain": round(len(PAIRS) * ms["plain"] / ms["fused"], 2),
    }


def subnormal_adamw() -> dict:
    p = torch.nn.Parameter(torch.randn(6, 256, 128))
    p.grad = torch.zeros_like(p)
    opt = torch.optim.AdamW([p], lr=1e-3, weight_decay=1e-4, fused=True)
    opt.step()
    state = opt.state[p]

    def us(first_moment: float, n: int = 50) -> float:
        state["exp_avg"].fill_(first_moment)
        state["exp_avg_sq"].fill_(1e-6)
        t = time.perf_counter()
        for _ in range(n):
            opt.step()
        return round((time.perf_counter() - t) / n * 1e6, 1)

    out = {"normal_us": us(1e-3), "subnormal_us": us(1e-39)}
    with flush_to_zero():
        out["subnormal_flush_to_zero_us"] = us(1e-39)
    return out


def main(argv=None) -> None:
    ap = harness.parser("stack_step", __doc__)
    ap.add_argument("--windows", default=str(ROOT / "data/windows"), help="for norm.json")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--steps", type=int, default=100, help="timed steps per round")
    a = ap.parse_args(argv)
    if a.tiny:
        a.rounds, a.steps = 2, 3
    mach = harness.machine()
    res = {r: steps(r, Path(a.windows), a.batch, a.rounds, a.steps) for r in ("default", "paper")}
    for r in ("default", "paper"):
        print(
            r,
            res[r]["ms_per_step"],
            "fused/vmap",
            res[r]["fused_vs_vmap"],
            "vs plain",
            res[r]["stack_work_per_s_vs_plain"],
        )
    fused = res["default"]["rounds_ms"]["fused"]
    values = {**res, "adamw": subnormal_adamw()}
    harness.write(a.out, harness.record("stack_step", "ms", fused, target=None, values=values, mach=mach, argv=argv))


if __name__ == "__main__":
    main()
    sys.exit(0)
