"""Classifier-free guidance as a wrapper around the vector field.

Convention (the paper's): v = v_uncond + s * (v_cond - v_uncond). s = 1 is the conditional
field, s = 0 the unconditional one, s > 1 extrapolates away from the unconditional field.
(Not the `(1 + w) v_cond - w v_uncond` form; that one's w equals s - 1.)
The conditional and unconditional passes run as ONE batched forward of size 2B.

Guidance can be limited to an interval of flow time t (t = 0 noise, t = 1 data): outside it
the conditional field runs alone (s = 1, one forward of size B), as in image models where
guidance at high noise costs diversity and near the data changes little.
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
        interval: (lo, hi), 0 <= lo < hi <= 1: guidance where lo <= t <= hi, the conditional
            field alone elsewhere; (0, 1) guides everywhere.
    """

    def __init__(self, model: nn.Module, cond: TextEmbedding, uncond: TextEmbedding,
                 scale: float, frame_mask: torch.Tensor,
                 interval: tuple[float, float] = (0.0, 1.0)) -> None:
        uncond = broadcast_unconditional(cond, uncond, scale)
        lo, hi = (float(v) for v in interval)
        if not 0.0 <= lo < hi <= 1.0:
            raise ValueError(f"guidance interval must satisfy 0 <= lo < hi <= 1, got {interval}")
        self.model = model
        self.scale = float(scale)
        self.interval = (lo, hi)
        self.conditions = TextEmbedding.cat([cond, uncond]).as_conditions()
        self.conditions["frame_mask"] = torch.cat([frame_mask, frame_mask])
        self.cond_conditions = {**cond.as_conditions(), "frame_mask": frame_mask}

    def __call__(self, x: torch.Tensor, t: torch.Tensor,
                 self_cond: torch.Tensor | None = None) -> torch.Tensor:
        """Guided velocity (B, ...) at x (B, ...), t (B,); `self_cond` (B, ...), the endpoint
        estimate of a self-conditioning field, goes to both passes."""
        lo, hi = self.interval
        guided = (t >= lo) & (t <= hi)
        extra = {} if self_cond is None else {"self_cond": self_cond}
        if not guided.any():
            return self.model(x, t, **self.cond_conditions, **extra)
        if self_cond is not None:
            extra = {"self_cond": torch.cat([self_cond, self_cond])}
        v_cond, v_uncond = self.model(torch.cat([x, x]), torch.cat([t, t]),
                                      **self.conditions, **extra).chunk(2)
        scale = torch.where(guided, self.scale, 1.0).to(x.dtype).view(-1, *[1] * (x.ndim - 1))
        return v_uncond + scale * (v_cond - v_uncond)
