"""Adam for the training run, written out (Kingma & Ba 2015, as ``torch.optim.Adam`` computes it).

``torch.optim``'s first step imports ``torch._dynamo`` (its steps are wrapped to keep the
compiler out): 1.3 s of every PINN run, a twentieth of the planar main job. This is the
same update, without weight decay or AMSGrad, on ``torch._foreach`` operations:

    m ← β₁m + (1 − β₁)g,   v ← β₂v + (1 − β₂)g²,   t ← t + 1,
    p ← p − (lr / (1 − β₁ᵗ)) · m / (√v / √(1 − β₂ᵗ) + ε).

It keeps the small part of the optimiser interface the trainer uses: ``param_groups`` (one,
whose ``lr`` the schedule sets), ``zero_grad``, ``step``, ``state_dict`` and
``load_state_dict`` (plain tensors and numbers, for checkpoints).
"""

from __future__ import annotations

import math

import torch

__all__ = ["Adam"]


class Adam:
    """Adam on a list of tensors (their ``.grad`` set by the caller)."""

    def __init__(self, params, lr: float, betas=(0.9, 0.999), eps: float = 1e-8):
        self.params = [p for p in params]
        self.param_groups = [{"lr": float(lr), "betas": (float(betas[0]), float(betas[1])), "eps": float(eps)}]
        self.step_count = 0
        self.m = [torch.zeros_like(p) for p in self.params]
        self.v = [torch.zeros_like(p) for p in self.params]

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        group = self.param_groups[0]
        lr, (b1, b2), eps = group["lr"], group["betas"], group["eps"]
        grads = [p.grad for p in self.params]
        self.step_count += 1
        t = self.step_count
        torch._foreach_mul_(self.m, b1)
        torch._foreach_add_(self.m, grads, alpha=1 - b1)
        torch._foreach_mul_(self.v, b2)
        torch._foreach_addcmul_(self.v, grads, grads, value=1 - b2)
        denom = torch._foreach_sqrt(self.v)
        torch._foreach_div_(denom, math.sqrt(1 - b2 ** t))
        torch._foreach_add_(denom, eps)
        torch._foreach_addcdiv_(self.params, self.m, denom, value=-lr / (1 - b1 ** t))

    def state_dict(self) -> dict:
        return {"step": self.step_count, "m": [a.detach().clone() for a in self.m],
                "v": [a.detach().clone() for a in self.v], "lr": self.param_groups[0]["lr"]}

    def load_state_dict(self, state: dict) -> None:
        if len(state["m"]) != len(self.params):
            raise ValueError(f"Adam state for {len(state['m'])} tensors, this optimiser has {len(self.params)}")
        self.step_count = int(state["step"])
        for mine, theirs in zip(self.m + self.v, list(state["m"]) + list(state["v"])):
            mine.copy_(theirs)
        self.param_groups[0]["lr"] = float(state["lr"])
