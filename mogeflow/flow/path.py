"""The rectified probability path: x_t = (1 - t) x_0 + t x_1, target velocity x_1 - x_0.

Names follow the maths: x_0 is noise ~ N(0, I), x_1 is data (normalised code embeddings),
t in [0, 1] runs from noise to data.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class PathSample:
    """One draw from the path, all (B, ...) except t (B,).

    Attributes:
        x_0: noise; x_1: data; t: flow times (B,); x_t: the point on the path;
        dx_t: d x_t / dt, the regression target of the vector field.
    """

    x_0: torch.Tensor
    x_1: torch.Tensor
    t: torch.Tensor
    x_t: torch.Tensor
    dx_t: torch.Tensor


class RectifiedPath:
    """alpha_t = t, sigma_t = 1 - t: straight lines from noise to data at constant speed."""

    def sample(self, x_0: torch.Tensor, x_1: torch.Tensor, t: torch.Tensor) -> PathSample:
        """x_0, x_1 (B, ...) and t (B,) -> the `PathSample` at those times."""
        if x_0.shape != x_1.shape:
            raise ValueError(f"x_0 {tuple(x_0.shape)} and x_1 {tuple(x_1.shape)} differ in shape")
        if t.shape != x_0.shape[:1]:
            raise ValueError(f"t must be (B,) = ({x_0.shape[0]},), got {tuple(t.shape)}")
        return PathSample(x_0=x_0, x_1=x_1, t=t, x_t=self.interpolate(x_0, x_1, t),
                          dx_t=x_1 - x_0)

    @staticmethod
    def interpolate(x_0: torch.Tensor, x_1: torch.Tensor, t: torch.Tensor | float
                    ) -> torch.Tensor:
        """x_t = (1 - t) x_0 + t x_1 for x_0, x_1 (B, ...) and t (B,) or one time."""
        if isinstance(t, torch.Tensor):
            t = t.view(-1, *([1] * (x_0.dim() - 1))).to(x_0.dtype)
        return (1 - t) * x_0 + t * x_1

    @staticmethod
    def velocity_toward(x_1_hat: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor,
                        min_remaining: float) -> torch.Tensor:
        """(x_1_hat - x_t) / (1 - t): the path's velocity at x_t when its endpoint is
        x_1_hat; x (B, ...), t (B,), with 1 - t floored at `min_remaining` (no blow-up at 1)."""
        return (x_1_hat - x_t) / _remaining(t, min_remaining, x_t)

    @staticmethod
    def endpoint_from(velocity: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor,
                      min_remaining: float) -> torch.Tensor:
        """x_t + (1 - t) v: the endpoint a velocity points at (the inverse of
        `velocity_toward`, with the same floor on 1 - t); x, v (B, ...), t (B,)."""
        return x_t + _remaining(t, min_remaining, x_t) * velocity


def _remaining(t: torch.Tensor, min_remaining: float, like: torch.Tensor) -> torch.Tensor:
    """1 - t (B,) floored at `min_remaining`, shaped (B, 1, ...) to broadcast against `like`."""
    remaining = (1 - t).clamp_min(min_remaining).to(like.dtype)
    return remaining.view(-1, *([1] * (like.dim() - 1)))
