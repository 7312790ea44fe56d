"""Elastic weight consolidation (Kirkpatrick et al. 2017), in its online form.

After each task, the diagonal empirical Fisher information of the task's loss is estimated from a few
batches (squared gradients), added to a running sum, and the parameters are anchored at their values at
the end of the task. Later training pays ``lambda / 2 * sum_i F_i (theta_i - anchor_i)^2``.
"""
from __future__ import annotations

from typing import Callable

import torch


class EWC:
    def __init__(self, model: torch.nn.Module, strength: float):
        self.model, self.strength = model, strength
        self.fisher: dict[str, torch.Tensor] = {}
        self.anchor: dict[str, torch.Tensor] = {}

    def consolidate(self, batch_loss: Callable[[], torch.Tensor], batches: int) -> None:
        """Adds this task's Fisher estimate (``batches`` batches of ``batch_loss``) and re-anchors."""
        params = {n: p for n, p in self.model.named_parameters() if p.requires_grad}
        fisher = {n: torch.zeros_like(p) for n, p in params.items()}
        was_training = self.model.training
        self.model.eval()  # no dropout noise in the curvature estimate
        for _ in range(batches):
            self.model.zero_grad(set_to_none=True)
            batch_loss().backward()
            for n, p in params.items():
                if p.grad is not None:
                    fisher[n] += p.grad.detach().square() / batches
        self.model.zero_grad(set_to_none=True)
        self.model.train(was_training)
        for n, f in fisher.items():
            self.fisher[n] = self.fisher[n] + f if n in self.fisher else f
            self.anchor[n] = params[n].detach().clone()

    def penalty(self) -> torch.Tensor:
        if not self.fisher:
            return torch.zeros(())
        total = sum((self.fisher[n] * (p - self.anchor[n]).square()).sum()
                    for n, p in self.model.named_parameters() if n in self.fisher)
        return 0.5 * self.strength * total

    def state_dict(self) -> dict:
        return {"fisher": self.fisher, "anchor": self.anchor, "strength": self.strength}

    def load_state_dict(self, state: dict) -> None:
        self.fisher, self.anchor, self.strength = state["fisher"], state["anchor"], state["strength"]
