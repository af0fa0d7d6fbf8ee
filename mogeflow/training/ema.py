"""Exponential moving average of a model's weights."""

from __future__ import annotations

from collections.abc import Mapping

import torch

from mogeflow.training.distributed import unwrap


class EMA:
    """Exponential moving average of a model's floating-point parameters and buffers.

    `update(model)` after each optimiser step: shadow = decay * shadow + (1 - decay) * value.
    Integer buffers (counters) are copied. `copy_to(model)` writes the averages into a model
    (e.g. a copy used for sampling or validation).
    """

    def __init__(self, model: torch.nn.Module, decay: float = 0.999):
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"EMA decay must be in [0, 1), got {decay}")
        self.decay = decay
        self.shadow = {k: v.detach().clone() for k, v in unwrap(model).state_dict().items()}

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        for k, v in unwrap(model).state_dict().items():
            s = self.shadow[k]
            if s.is_floating_point():
                s.lerp_(v.detach(), 1.0 - self.decay)
            else:
                s.copy_(v)

    @torch.no_grad()
    def copy_to(self, model: torch.nn.Module) -> None:
        unwrap(model).load_state_dict(self.shadow)

    def state_dict(self) -> dict:
        return {"decay": self.decay, "shadow": self.shadow}

    def load_state_dict(self, state: Mapping) -> None:
        self.decay = float(state["decay"])
        self.shadow = {k: v.clone() for k, v in state["shadow"].items()}
