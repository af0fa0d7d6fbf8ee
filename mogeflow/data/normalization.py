"""Feature normalisation with a dataset's Mean/Std, plain or in the tokenizer variant.

The tokenizer variant ("feat_bias") divides the std of the root dims (0:4) and of the four
foot-contact dims by 5, which scales those dims up by 5 after normalisation so the tokenizer's
reconstruction loss weighs the root trajectory and contacts more.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mogeflow.fingerprint import fingerprint_arrays
from mogeflow.motion.features import FeatureSlices
from mogeflow.motion.skeleton import Skeleton, get_skeleton

TOKENIZER_FEAT_BIAS = 5.0


def tokenizer_std(std: np.ndarray, skeleton: str | Skeleton = "humanml3d",
                  feat_bias: float = TOKENIZER_FEAT_BIAS) -> np.ndarray:
    """(D,) std -> the tokenizer variant: root dims 0:4 and contact dims divided by feat_bias."""
    s = FeatureSlices.for_skeleton(skeleton)
    out = np.array(std, dtype=np.float32, copy=True)
    out[s.root] /= feat_bias
    out[s.contacts] /= feat_bias
    return out


@dataclass(frozen=True)
class Normalizer:
    """x_norm = (x - mean) / std over the last axis; numpy or torch in, same type out.

    Attributes:
        mean, std: (D,) float32.
        variant: "plain" or "tokenizer".
    """

    mean: np.ndarray
    std: np.ndarray
    variant: str = "plain"

    @classmethod
    def from_statistics(cls, mean: np.ndarray, std: np.ndarray, variant: str = "plain",
                        skeleton: str | Skeleton = "humanml3d") -> Normalizer:
        if variant not in ("plain", "tokenizer"):
            raise ValueError(f"normalisation variant must be 'plain' or 'tokenizer', "
                             f"got {variant!r}")
        skeleton = get_skeleton(skeleton)
        mean = np.asarray(mean, dtype=np.float32)
        std = np.asarray(std, dtype=np.float32)
        if mean.shape != (skeleton.feature_dim,) or std.shape != mean.shape:
            raise ValueError(f"mean/std must have shape ({skeleton.feature_dim},) for skeleton "
                             f"{skeleton.name!r}, got {mean.shape} and {std.shape}")
        if variant == "tokenizer":
            std = tokenizer_std(std, skeleton)
        return cls(mean=mean, std=std, variant=variant)

    @property
    def fingerprint(self) -> str:
        return fingerprint_arrays({"mean": self.mean, "std": self.std})

    def _stats_like(self, x):
        if isinstance(x, torch.Tensor):
            return (torch.as_tensor(self.mean, dtype=x.dtype, device=x.device),
                    torch.as_tensor(self.std, dtype=x.dtype, device=x.device))
        return self.mean.astype(x.dtype, copy=False), self.std.astype(x.dtype, copy=False)

    def normalize(self, features: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """(..., D) raw features -> normalised."""
        mean, std = self._stats_like(features)
        return (features - mean) / std

    def denormalize(self, features: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """(..., D) normalised features -> raw."""
        mean, std = self._stats_like(features)
        return features * std + mean
