"""Adam (Kingma & Ba), the full-batch training step, written out instead of `torch.optim.Adam`.

`torch.optim`'s optimizers import `torch._dynamo` on their first use (~4 s here, more than a whole
GSSP fine-tune's pours): every optimizer method is wrapped to disable the compiler, and that
wrapper imports it. Training needs none of it. This is torch's own single-tensor Adam (the path it
takes on the CPU: no amsgrad, no weight decay), the same operations in the same order, so a model
trains to the bit the same weights as under `torch.optim.Adam` (tested).
"""

from __future__ import annotations

from collections.abc import Iterable

import torch


class Adam:
    """Adam over `params` with torch's defaults (betas 0.9, 0.999; eps 1e-8); every step needs every
    parameter's gradient (one step counter for all, as a full batch gives)."""

    def __init__(self, params: Iterable[torch.nn.Parameter], lr: float,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> None:
        self.params = list(params)
        self.lr, (self.beta1, self.beta2), self.eps = lr, betas, eps
        self.steps = 0
        self._avg = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in self.params]
        self._avg_sq = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in self.params]

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        self.steps += 1
        beta1, beta2 = self.beta1, self.beta2
        step_size = self.lr / (1 - beta1**self.steps)
        bias_correction2_sqrt = (1 - beta2**self.steps) ** 0.5
        for p, avg, avg_sq in zip(self.params, self._avg, self._avg_sq, strict=True):
            avg.lerp_(p.grad, 1 - beta1)
            avg_sq.mul_(beta2).addcmul_(p.grad, p.grad, value=1 - beta2)
            p.addcdiv_(avg, (avg_sq.sqrt() / bias_correction2_sqrt).add_(self.eps), value=-step_size)
