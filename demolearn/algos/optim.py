"""`Adam`: `torch.optim.Adam(fused=True)` with a lean `step` for the common case.

torch's `Adam.step` spends more CPU time in Python than in its one fused kernel on a BC step's
six tensors (it checks its options, groups the tensors by device and dtype and wraps the call
for the profiler and dynamo on every step). For the case the training loop runs (fused, no
closure, no amsgrad, maximize, capturable, differentiable or decoupled weight decay, float lr,
every parameter with a gradient already having its state), `step` makes the two calls torch
makes itself, `torch._foreach_add_` on the step counters and `torch._fused_adam_`, with the same
arguments, so the update is torch's to the bit (`tests/algos/test_optim.py` checks parameter and
state trajectories against `torch.optim.Adam`). Anything else, the first step included (which
creates the state), goes to `torch.optim.Adam.step` unchanged. State dicts and checkpoints are
`torch.optim.Adam`'s.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import torch
from torch import nn

_LEAN_OFF = ("amsgrad", "maximize", "capturable", "differentiable", "decoupled_weight_decay")


class Adam(torch.optim.Adam):
    def __init__(self, params: Iterable[nn.Parameter], lr: float, weight_decay: float = 0.0) -> None:
        super().__init__(params, lr=lr, weight_decay=weight_decay, fused=True)

    def _lean_groups(self) -> list[tuple[dict[str, Any], list[list[torch.Tensor]]]] | None:
        """Per group its options and (params, grads, exp_avgs, exp_avg_sqs, steps), or None where
        any group or parameter needs torch's own step."""
        groups = []
        for group in self.param_groups:
            if not group.get("fused") or any(group.get(k) for k in _LEAN_OFF) or not isinstance(group["lr"], float):
                return None
            lists: list[list[torch.Tensor]] = [[], [], [], [], []]
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = self.state.get(p)
                if (
                    not state
                    or p.is_complex()
                    or p.grad.is_sparse
                    or p.grad.dtype != p.dtype
                    or p.grad.device != p.device
                ):
                    return None
                for lst, t in zip(
                    lists, (p, p.grad, state["exp_avg"], state["exp_avg_sq"], state["step"]), strict=True
                ):
                    lst.append(t)
            if lists[0] and len({(t.device, t.dtype) for t in lists[0]}) != 1:
                return None  # torch would group these by device and dtype
            groups.append((group, lists))
        return groups

    @torch.no_grad()
    def step(self, closure: Callable[[], float] | None = None) -> float | None:  # type: ignore[override]
        scaled = getattr(self, "grad_scale", None) is not None or getattr(self, "found_inf", None) is not None
        groups = None if closure is not None or scaled else self._lean_groups()
        if groups is None:
            return super().step(closure)
        for group, (params, grads, exp_avgs, exp_avg_sqs, steps) in groups:
            if not params:
                continue
            beta1, beta2 = group["betas"]
            torch._foreach_add_(steps, 1)
            torch._fused_adam_(
                params,
                grads,
                exp_avgs,
                exp_avg_sqs,
                [],
                steps,
                amsgrad=False,
                lr=group["lr"],
                beta1=float(beta1),
                beta2=float(beta2),
                weight_decay=group["weight_decay"],
                eps=group["eps"],
                maximize=False,
                grad_scale=None,
                found_inf=None,
            )
        return None
