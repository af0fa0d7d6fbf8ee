"""Classifier-free guidance as a wrapper around the vector field.

Convention (the paper's): v = v_uncond + s * (v_cond - v_uncond). s = 1 is the conditional
field, s = 0 the unconditional one, s > 1 extrapolates away from the unconditional field.
(Not the `(1 + w) v_cond - w v_uncond` form; that one's w equals s - 1.)
The conditional and unconditional passes run as ONE batched forward of size 2B.
"""

from __future__ import annotations

import torch
from torch import nn

from mogeflow.text.encoders import TextEmbedding


def broadcast_unconditional(cond: TextEmbedding, uncond: TextEmbedding, scale: float
                            ) -> TextEmbedding:
    """Check a guidance call's inputs; return `uncond` with one row per `cond` row."""
    if scale < 0:
        raise ValueError(f"guidance scale must be >= 0, got {scale}")
    b = len(cond)
    if len(uncond) == 1:
        uncond = uncond.select(torch.zeros(b, dtype=torch.long, device=uncond.mask.device))
    if len(uncond) != b:
        raise ValueError(f"uncond has {len(uncond)} rows; need 1 or {b}")
    return uncond


class GuidedVelocity:
    """`velocity(x, t)` for the solvers: the guided field for fixed text and frame mask.

    Args:
        model: the vector field, called as `model(x, t, **conditions)`.
        cond: text embedding of the prompts (B rows).
        uncond: text embedding of "" (one row, broadcast to B, or B rows).
        scale: guidance scale s >= 0.
        frame_mask: (B, T) bool valid latent frames.
    """

    def __init__(self, model: nn.Module, cond: TextEmbedding, uncond: TextEmbedding,
                 scale: float, frame_mask: torch.Tensor) -> None:
        uncond = broadcast_unconditional(cond, uncond, scale)
        self.model = model
        self.scale = float(scale)
        self.conditions = TextEmbedding.cat([cond, uncond]).as_conditions()
        self.conditions["frame_mask"] = torch.cat([frame_mask, frame_mask])

    def __call__(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        v_cond, v_uncond = self.model(torch.cat([x, x]), torch.cat([t, t]),
                                      **self.conditions).chunk(2)
        return v_uncond + self.scale * (v_cond - v_uncond)
