"""A small text-conditioned motion-length predictor, trained beside the prior.

Lengths are frames at 20 fps in 40..196, a multiple of 4 (one latent frame = 4 frames), so the
predictor is a 40-way classifier over {40, 44, ..., 196} on the pooled text vector.
"""

from __future__ import annotations

import torch
from torch import nn

MIN_FRAMES, MAX_FRAMES, UNIT_FRAMES = 40, 196, 4
NUM_LENGTH_CLASSES = (MAX_FRAMES - MIN_FRAMES) // UNIT_FRAMES + 1


def length_to_class(frames: torch.Tensor) -> torch.Tensor:
    """(B,) frames -> class index, rounding down to a multiple of 4 and clamping to 40..196."""
    return ((frames.clamp(MIN_FRAMES, MAX_FRAMES) - MIN_FRAMES) // UNIT_FRAMES).long()


def class_to_length(index: torch.Tensor) -> torch.Tensor:
    """(B,) class index -> frames."""
    return index.long() * UNIT_FRAMES + MIN_FRAMES


class LengthPredictor(nn.Module):
    """MLP on the pooled text vector (B, C) -> logits over the 40 allowed lengths."""

    def __init__(self, pooled_dim: int, hidden: int = 256) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(pooled_dim, hidden), nn.GELU(),
                                 nn.Linear(hidden, hidden), nn.GELU(),
                                 nn.Linear(hidden, NUM_LENGTH_CLASSES))

    def forward(self, pooled: torch.Tensor) -> torch.Tensor:
        return self.net(pooled)

    @torch.no_grad()
    def predict(self, pooled: torch.Tensor) -> torch.Tensor:
        """(B,) most likely length in frames."""
        return class_to_length(self(pooled).argmax(-1))
