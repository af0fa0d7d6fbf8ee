"""The learning-rate schedule as a pure function of the step."""

from __future__ import annotations

import math

import torch


def lr_at(step: int, *, base_lr: float, warmup_steps: int = 0, total_steps: int | None = None,
          schedule: str = "cosine", min_lr_ratio: float = 0.0) -> float:
    """Learning rate at optimiser step `step` (0-based): linear warm-up, then cosine or constant.

    Cosine decays from `base_lr` to `min_lr_ratio * base_lr` over steps warmup..total_steps.
    """
    if schedule not in ("cosine", "constant"):
        raise ValueError(f"unknown lr schedule {schedule!r}; use 'cosine' or 'constant'")
    if warmup_steps > 0 and step < warmup_steps:
        return base_lr * (step + 1) / warmup_steps
    if schedule == "constant" or total_steps is None or total_steps <= warmup_steps:
        return base_lr
    progress = min(1.0, (step - warmup_steps) / (total_steps - warmup_steps))
    return base_lr * (min_lr_ratio + (1 - min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress)))


def set_lr(optimizer: torch.optim.Optimizer, lr: float) -> None:
    """Set every parameter group's learning rate (the schedule lives in `lr_at`, not here)."""
    for group in optimizer.param_groups:
        group["lr"] = lr
