"""The exponential moving average of the weights that the export reads. Needs torch."""

from __future__ import annotations

import math

import torch
from torch import nn


class ModelEMA:
    """Exponential moving average of the weights (with YOLOX's ramp-up of the decay)."""

    def __init__(self, model: nn.Module, decay: float):
        import copy

        self.ema = copy.deepcopy(model).eval()
        for p in self.ema.parameters():
            p.requires_grad_(False)
        self.decay = decay
        self.updates = 0

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / 2000))
        msd = model.state_dict()
        for k, v in self.ema.state_dict().items():
            if v.dtype.is_floating_point:
                v.mul_(d).add_(msd[k].detach(), alpha=1 - d)
            else:
                v.copy_(msd[k])
