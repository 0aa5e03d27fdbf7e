"""Exponential moving average of a model's weights and BatchNorm statistics (evaluated and saved instead of the
raw weights: smoother, usually a few mAP points better early in training).

    >>> ema = ModelEMA(model, total_iters=3000); ...; ema.update(model)   # after every optimiser step

decay(n) = d · (1 − exp(−n / ramp)): small at first (the average follows the fast-changing early weights), d later.
YOLOX uses d = 0.9998, ramp 2000 for runs of ~10⁵ iterations; for a short run both are scaled so the average spans
about 5 % of the run: d = min(0.9998, 1 − 20 / total_iters), ramp = total_iters / 20.
"""

from __future__ import annotations

import copy
import math

import torch


class ModelEMA:
    def __init__(self, model: torch.nn.Module, total_iters: int):
        self.module = copy.deepcopy(model).eval()
        for p in self.module.parameters():
            p.requires_grad_(False)
        self.decay = min(0.9998, 1.0 - 20.0 / max(total_iters, 21))
        self.ramp = max(total_iters / 20.0, 1.0)
        self.updates = 0

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        d = self.decay * (1.0 - math.exp(-self.updates / self.ramp))
        src = model.state_dict()
        for k, v in self.module.state_dict().items():
            if v.dtype.is_floating_point:
                v.mul_(d).add_(src[k].detach(), alpha=1.0 - d)
            else:
                v.copy_(src[k])

    def state_dict(self) -> dict:
        return {"module": self.module.state_dict(), "updates": self.updates}

    def load_state_dict(self, state: dict) -> None:
        self.module.load_state_dict(state["module"])
        self.updates = state["updates"]
