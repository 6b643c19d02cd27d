"""Optimiser pieces: a lean fused Adam and Polyak averaging of target networks."""

from __future__ import annotations

import torch
from torch import nn


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging target <- (1 - tau) target + tau source, in one fused call."""
    tp = list(target.parameters())
    sp = list(source.parameters())
    torch._foreach_lerp_(tp, sp, tau)


class FusedAdam(torch.optim.Adam):
    """``torch.optim.Adam(fused=True)`` with a lean ``step`` and ``zero_grad``.

    ``step`` makes the same ``torch._fused_adam_`` call per parameter group on the same state
    (so results, ``state_dict`` and checkpoints are identical) but skips torch's per-call
    bookkeeping -- re-collecting the state, grouping tensors by device, profiler hooks --
    which costs about as much as the kernel itself for networks this small. Steps that need the
    general path (first step: lazy state; amsgrad, closures, ...) take torch's.
    """

    def step(self, closure=None):
        if closure is not None:
            return super().step(closure)
        work = []
        for g in self.param_groups:
            if not g["fused"] or g["amsgrad"] or g["capturable"] or g["differentiable"] or \
                    g.get("decoupled_weight_decay", False) or torch.is_tensor(g["lr"]):
                return super().step()
            ps = [p for p in g["params"] if p.grad is not None]
            if not ps:
                continue
            sts = [self.state.get(p) for p in ps]
            if any(not st for st in sts):
                return super().step()
            work.append((g, ps, sts))
        with torch.no_grad():
            for g, ps, sts in work:
                steps = [st["step"] for st in sts]
                torch._foreach_add_(steps, 1)
                beta1, beta2 = g["betas"]
                torch._fused_adam_(ps, [p.grad for p in ps], [st["exp_avg"] for st in sts],
                                   [st["exp_avg_sq"] for st in sts], [], steps, amsgrad=False,
                                   lr=g["lr"], beta1=float(beta1), beta2=float(beta2),
                                   weight_decay=g["weight_decay"], eps=g["eps"],
                                   maximize=g["maximize"], grad_scale=None, found_inf=None)
        return None

    def zero_grad(self, set_to_none: bool = True) -> None:
        if not set_to_none:
            return super().zero_grad(False)
        for g in self.param_groups:
            for p in g["params"]:
                p.grad = None


def adam(params, lr: float) -> torch.optim.Optimizer:
    """Adam with the fused CPU kernel where available (much less per-step overhead)."""
    params = list(params)
    try:
        return FusedAdam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr, foreach=True)
