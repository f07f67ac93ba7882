"""Which networks each stack of ``lit_stack.StackModule`` computes (``train.restack``).

A network that early stopping has ended keeps its best weights (``StackModule.best``), but in a stack
it would still cost its share of every step until the last network stops: in the default pipeline
the ten networks stop after 8-33 epochs, so about half of the stacked work was spent on networks
that had already stopped. With ``restack`` such a network leaves its stack at the end of its last
epoch: the stack's tensors keep only the rows of the networks still training (``StackedNets.select``),
and the optimizer keeps only their rows of its state (``move_optimizer_state``). The networks that
stay compute exactly what they computed before (the optimizers are elementwise, clipping is per
network). A stack whose networks have all left keeps its tensors and is no longer computed. The
membership is saved in last.ckpt, so a resumed run rebuilds the same shapes before loading it.
Off under DDP (its reducer holds the parameters it was built with).

State the mixin expects on the module: ``in_stack`` (per stack, the keys whose rows its tensors hold,
in order), ``group_of`` (key -> stack), ``frozen`` (key -> weights when it left), ``stopped``,
``stacks``, ``groups``, ``pattern_of``, ``_hp_vec``, ``tc`` and the ``avail_<i>`` / ``missing_<i>`` buffers.
"""

from __future__ import annotations

import torch

from .stack import move_optimizer_state


class Membership:
    def slot(self, key: str) -> tuple[int, int]:
        """(stack, row) of a network that is in its stack."""
        i = self.group_of[key]
        return i, self.in_stack[i].index(key)

    def state(self, key: str) -> dict[str, torch.Tensor]:
        """The current weights of network ``key`` (as its solo state_dict), in its stack or frozen."""
        if key in self.frozen:
            return {n: t.clone() for n, t in self.frozen[key].items()}
        i, k = self.slot(key)
        return self.stacks[i].state_of(k)

    def live(self) -> list[int]:
        """The stacks that compute: those holding a network that is still training (all without restack)."""
        return [i for i, keys in enumerate(self.in_stack) if any(k not in self.frozen for k in keys)]

    def computed(self) -> list[str]:
        """The networks the live stacks compute, in the order of their per-network losses."""
        return [k for i in self.live() for k in self.in_stack[i]]

    def _set_members(self, i: int, keys: list[str]) -> tuple[list[tuple], list[int]]:
        """Stack ``i`` keeps only ``keys`` (a subsequence of its members); returns (the (old, new)
        parameter pairs, the kept rows)."""
        keep = [self.in_stack[i].index(k) for k in keys]
        pairs = self.stacks[i].select(keep)
        for name in ("avail", "missing"):
            buf = getattr(self, f"{name}_{i}")
            setattr(self, f"{name}_{i}", buf.index_select(0, torch.as_tensor(keep, device=buf.device)))
        self._hp_vec[i] = self._hp_vec[i][keep]
        self.groups[i] = [self.pattern_of[k] for k in keys]
        self.in_stack[i] = list(keys)
        return pairs, keep

    def _leave_stopped(self) -> None:
        """``train.restack``: networks that early stopping ended leave their stacks (their best weights are
        already kept), so the remaining epochs compute only the networks still training. Their optimizer
        rows go with them; what stays is unchanged (elementwise optimizers, per-network clipping)."""
        if not self.tc.get("restack", True) or self.trainer.world_size > 1:  # DDP's reducer holds the parameters
            return
        opt = self.optimizers().optimizer
        for i in self.live():
            done = [k for k in self.in_stack[i] if k in self.stopped]
            if not done:
                continue
            for k in done:
                self.frozen[k] = self.state(k)
            rest = [k for k in self.in_stack[i] if k not in self.stopped]
            if rest:  # an emptied stack keeps its tensors and is no longer computed
                move_optimizer_state(opt, *self._set_members(i, rest))

    def restore_members(self, in_stack: list[list[str]]) -> None:
        """The stacks' membership of a checkpoint, before its state_dict is loaded (the values come from it)."""
        for i, keys in enumerate(in_stack):
            if keys != self.in_stack[i]:
                self._set_members(i, keys)
