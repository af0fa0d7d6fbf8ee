"""A small text-conditioned motion-length predictor, trained beside the prior.

Lengths are frames at the dataset's fps, a multiple of 4 (one latent frame = 4 frames), from
the dataset's shortest kept clip to 196: 40..196 on HumanML3D (a 40-way classifier over
{40, 44, ..., 196}), 24..196 on KIT-ML, whose standard loaders keep clips from 24 frames.
"""

from __future__ import annotations

import torch
from torch import nn

from mogeflow.data.lengths import LengthPolicy

MIN_FRAMES, MAX_FRAMES, UNIT_FRAMES = 40, 196, 4
"""The HumanML3D range; `min_frames_for` gives another skeleton's shortest length."""


def min_frames_for(skeleton) -> int:
    """The shortest length a prior on `skeleton` (a name or `Skeleton`) generates: the
    standard loaders' minimum rounded up to whole units (HumanML3D 40, KIT-ML 24)."""
    shortest = LengthPolicy.for_skeleton(skeleton).min_frames
    return -(-shortest // UNIT_FRAMES) * UNIT_FRAMES


def num_length_classes(min_frames: int = MIN_FRAMES) -> int:
    return (MAX_FRAMES - min_frames) // UNIT_FRAMES + 1


def length_to_class(frames: torch.Tensor, min_frames: int = MIN_FRAMES) -> torch.Tensor:
    """(B,) frames -> class index, rounding down to a multiple of 4 and clamping to the
    range min_frames..196."""
    return ((frames.clamp(min_frames, MAX_FRAMES) - min_frames) // UNIT_FRAMES).long()


def class_to_length(index: torch.Tensor, min_frames: int = MIN_FRAMES) -> torch.Tensor:
    """(B,) class index -> frames."""
    return index.long() * UNIT_FRAMES + min_frames


class LengthPredictor(nn.Module):
    """MLP on the pooled text vector (B, C) -> logits over the allowed lengths
    min_frames, min_frames + 4, ..., 196."""

    def __init__(self, pooled_dim: int, hidden: int = 256, min_frames: int = MIN_FRAMES
                 ) -> None:
        super().__init__()
        if min_frames % UNIT_FRAMES or not UNIT_FRAMES <= min_frames <= MAX_FRAMES:
            raise ValueError(f"min_frames must be a multiple of {UNIT_FRAMES} in "
                             f"{UNIT_FRAMES}..{MAX_FRAMES}, got {min_frames}")
        self.min_frames = min_frames
        self.net = nn.Sequential(nn.Linear(pooled_dim, hidden), nn.GELU(),
                                 nn.Linear(hidden, hidden), nn.GELU(),
                                 nn.Linear(hidden, num_length_classes(min_frames)))

    def forward(self, pooled: torch.Tensor) -> torch.Tensor:
        return self.net(pooled)

    def classes(self, frames: torch.Tensor) -> torch.Tensor:
        """(B,) frames -> this predictor's class indices."""
        return length_to_class(frames, self.min_frames)

    @torch.no_grad()
    def predict(self, pooled: torch.Tensor) -> torch.Tensor:
        """(B,) most likely length in frames."""
        return class_to_length(self(pooled).argmax(-1), self.min_frames)
