"""Optimizers with the paper's mathematics and a faster step (docs/training.md).

``FastRMSprop`` is ``torch.optim.RMSprop`` (same update rule, same state_dict layout, so a checkpoint
restores into either) whose update runs as one ``torch.compile``d kernel over all parameters: one read
of grad/param/square_avg, one write, no temporaries. Eager fallback: the same in-place ops in
cache-sized blocks with a reused scratch buffer. Adam/AdamW/SGD use torch's fused CPU kernels.
"""

from __future__ import annotations

import logging

import torch

from ..config import OPTIMIZERS

log = logging.getLogger(__name__)

_TINY = 1.1754944e-38  # smallest normal float32
_BLOCK = 1 << 16  # eager fallback: 64 Ki floats per block, so grad/param/square_avg/scratch fit in L2


def _rmsprop_update(params, grads, square_avgs, lr: float, alpha: float, eps: float, weight_decay: float):
    """torch.optim.RMSprop's single-tensor update (momentum 0, not centered), written with foreach
    ops so that the compiled version fuses it into one loop per tensor."""
    if weight_decay != 0:
        grads = torch._foreach_add(grads, params, alpha=weight_decay)
    # Flush-to-zero of the running average, done here instead of by the CPU's FTZ/DAZ flags (those are
    # per thread and miss the OpenMP workers): a weight whose gradient stays 0 (a dead ReLU unit) sees
    # its square_avg decay by alpha per step into the subnormal range (< 1.2e-38) within ~30 epochs,
    # and subnormal arithmetic is ~100x slower on x86 (epochs 2.5x longer). The update of such a
    # weight is g / (sqrt(s) + eps) = 0 either way; once g != 0 again, s < 1.2e-38 next to
    # (1 - alpha) g^2 and eps = 1e-8 changes nothing representable.
    torch._foreach_mul_(square_avgs, [torch.where(s >= _TINY, alpha, 0.0) for s in square_avgs])
    torch._foreach_addcmul_(square_avgs, grads, grads, value=1 - alpha)
    avg = torch._foreach_add(torch._foreach_sqrt(square_avgs), eps)
    torch._foreach_addcdiv_(params, grads, avg, value=-lr)


_compiled_update = None


def _get_compiled_update():
    global _compiled_update
    if _compiled_update is None:
        import torch._inductor.config as inductor_config

        # Trust /proc/cpuinfo for the SIMD level instead of probing it: the probe builds a test
        # library and dlopens it in a fresh Python per ISA, ~1.5 s of every process's start. A
        # wrong guess would fail the compile, and step() then falls back to the eager update.
        if inductor_config.cpp.vec_isa_ok is None:
            inductor_config.cpp.vec_isa_ok = True
        # Default dynamic-shape policy: the first model compiles with static shapes; a process that
        # trains models of other sizes (an Optuna study) recompiles once with symbolic sizes instead
        # of once per size. The hyper-parameters are Python floats, baked in as constants.
        _compiled_update = torch.compile(_rmsprop_update, fullgraph=True)
    return _compiled_update


def _rmsprop_update_blocked(params, grads, square_avgs, lr, alpha, eps, weight_decay, scratch):
    """Eager fallback: the same ops in place, block by block (cache-resident), no temporaries."""
    for p, g, s in zip(params, grads, square_avgs):
        if weight_decay != 0:
            g = g.add(p, alpha=weight_decay)
        s.masked_fill_(s < _TINY, 0.0)  # flush subnormals, as in _rmsprop_update
        if not (p.is_contiguous() and g.is_contiguous() and s.is_contiguous()):
            s.mul_(alpha).addcmul_(g, g, value=1 - alpha)
            p.addcdiv_(g, s.sqrt().add_(eps), value=-lr)
            continue
        if scratch.dtype != s.dtype or scratch.device != s.device:  # e.g. precision 64-true
            scratch = torch.empty(_BLOCK, dtype=s.dtype, device=s.device)
        pf, gf, sf = p.view(-1), g.view(-1), s.view(-1)
        for i in range(0, pf.numel(), _BLOCK):
            pb, gb, sb = pf[i : i + _BLOCK], gf[i : i + _BLOCK], sf[i : i + _BLOCK]
            sb.mul_(alpha).addcmul_(gb, gb, value=1 - alpha)
            t = torch.sqrt(sb, out=scratch[: sb.numel()])
            pb.addcdiv_(gb, t.add_(eps), value=-lr)


class FastRMSprop(torch.optim.RMSprop):
    """``torch.optim.RMSprop(lr, alpha, eps, weight_decay)`` with a fused update step.

    Only the plain variant is supported (momentum=0, centered=False), which is what the paper uses.
    ``compile=False`` (or a compile failure, e.g. no C++ compiler) selects the eager blocked update.
    """

    def __init__(
        self,
        params,
        lr: float = 0.01,
        alpha: float = 0.99,
        eps: float = 1e-8,
        weight_decay: float = 0.0,
        compile: bool = True,
    ):
        super().__init__(params, lr=lr, alpha=alpha, eps=eps, weight_decay=weight_decay, foreach=False)
        self.use_compile = compile
        self._scratch = torch.empty(_BLOCK)

    @torch.no_grad()
    def step(self, closure=None):
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            if group["momentum"] != 0 or group["centered"] or group["maximize"]:
                raise ValueError("FastRMSprop supports momentum=0, centered=False, maximize=False only")
            params, grads, square_avgs, steps = [], [], [], []
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = self.state[p]
                if not state:  # the same state entries as torch.optim.RMSprop
                    state["step"] = torch.tensor(0.0)
                    state["square_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                params.append(p)
                grads.append(p.grad)
                square_avgs.append(state["square_avg"])
                steps.append(state["step"])
            if not params:
                continue
            torch._foreach_add_(steps, 1.0)
            hp = (float(group["lr"]), float(group["alpha"]), float(group["eps"]), float(group["weight_decay"]))
            if self.use_compile:
                try:
                    _get_compiled_update()(params, grads, square_avgs, *hp)
                    continue
                except Exception as e:  # compilation failed: nothing was updated yet
                    log.warning(
                        "compiled RMSprop step unavailable (%s: %s); using the eager update",
                        type(e).__name__,
                        str(e).splitlines()[0] if str(e) else "",
                    )
                    self.use_compile = False
            _rmsprop_update_blocked(params, grads, square_avgs, *hp, self._scratch)
        return loss


def _fused_supported(cls) -> dict:
    """``fused=True`` where torch has a fused CPU kernel for the optimizer (Adam/AdamW/SGD, 2.4+)."""
    import inspect

    return {"fused": True} if "fused" in inspect.signature(cls).parameters else {}


def build_optimizer(name: str, params, lr: float, weight_decay: float = 0.0, compile: bool = True):
    params = list(params)
    if name == "rmsprop":
        return FastRMSprop(params, lr=lr, weight_decay=weight_decay, compile=compile)
    if name in ("adam", "adamw", "sgd"):
        cls = {"adam": torch.optim.Adam, "adamw": torch.optim.AdamW, "sgd": torch.optim.SGD}[name]
        try:
            return cls(params, lr=lr, weight_decay=weight_decay, **_fused_supported(cls))
        except (RuntimeError, ValueError):  # fused not available for this device/dtype
            return cls(params, lr=lr, weight_decay=weight_decay)
    raise ValueError(f"unknown optimizer {name!r} (known: {list(OPTIMIZERS)})")
