"""Which clip lengths a dataset keeps, and cropping to whole tokenizer units.

The standard loaders keep HumanML3D clips of 40 to 199 frames (KIT-ML: 24 to 199) and crop
each to a multiple of the unit length 4, so a kept sample has 40..196 frames after cropping
(196 = 49 latent steps, the padding length).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from mogeflow.motion.skeleton import Skeleton, get_skeleton

MAX_MOTION_FRAMES = 196


@dataclass(frozen=True)
class LengthPolicy:
    """Frame-count limits (inclusive) and the unit every sample is cropped to a multiple of."""

    min_frames: int = 40
    max_frames: int = 199
    unit_length: int = 4

    def __post_init__(self) -> None:
        if self.unit_length < 1:
            raise ValueError(f"unit_length must be >= 1, got {self.unit_length}")
        if not self.unit_length <= self.min_frames <= self.max_frames:
            raise ValueError(f"need unit_length <= min_frames <= max_frames, got "
                             f"{self.unit_length}, {self.min_frames}, {self.max_frames}")

    @classmethod
    def for_skeleton(cls, skeleton: str | Skeleton) -> LengthPolicy:
        """The standard limits: HumanML3D 40..199, KIT-ML 24..199."""
        return cls(min_frames=24) if get_skeleton(skeleton).name == "kit" else cls()

    def rejects(self, frames: int) -> str | None:
        """None when `frames` is kept, else the reason it is not."""
        if frames < self.min_frames:
            return f"shorter than {self.min_frames} frames"
        if frames > self.max_frames:
            return f"longer than {self.max_frames} frames"
        return None

    def to_dict(self) -> dict:
        return asdict(self)


def unit_crop(frames: int, unit_length: int, rng: np.random.Generator | None = None,
              drop_unit_prob: float = 0.0) -> tuple[int, int]:
    """(start, length) of the crop of a `frames`-long sample to a multiple of `unit_length`.

    Without `rng` the crop starts at frame 0. With it, the start is uniform over the valid
    offsets and, with probability `drop_unit_prob`, one more unit is cut (the length
    augmentation MoMask trains its prior with, at probability 1/3).
    """
    length = frames // unit_length * unit_length
    if rng is None:
        return 0, length
    if drop_unit_prob > 0 and length > unit_length and rng.random() < drop_unit_prob:
        length -= unit_length
    return int(rng.integers(0, frames - length + 1)), length
