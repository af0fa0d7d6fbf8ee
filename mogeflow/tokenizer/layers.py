"""1D convolutional encoder and decoder with x2 temporal resampling stages.

Axis letters: B batch, C channels, T frames.
"""

from __future__ import annotations

import torch
from torch import nn


class DilatedResidualStack(nn.Sequential):
    """`depth` residual blocks [ReLU, conv k3 dilation r, ReLU, conv k1] with r = growth^i."""

    def __init__(self, width: int, depth: int, dilation_growth: int):
        super().__init__(*(_ResidualBlock(width, dilation_growth ** i) for i in range(depth)))


class _ResidualBlock(nn.Module):
    def __init__(self, width: int, dilation: int):
        super().__init__()
        self.body = nn.Sequential(
            nn.ReLU(), nn.Conv1d(width, width, 3, padding=dilation, dilation=dilation),
            nn.ReLU(), nn.Conv1d(width, width, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


class ConvEncoder(nn.Sequential):
    """(B, C_in, T) -> (B, C_out, T / 2^stages): conv k3 + ReLU, `stages` x [conv k4 stride 2
    + dilated residual stack], conv k3 to the code dimension."""

    def __init__(self, in_channels: int, out_channels: int, *, width: int, stages: int = 2,
                 depth: int = 3, dilation_growth: int = 3):
        layers: list[nn.Module] = [nn.Conv1d(in_channels, width, 3, padding=1), nn.ReLU()]
        for _ in range(stages):
            layers += [nn.Conv1d(width, width, 4, stride=2, padding=1),
                       DilatedResidualStack(width, depth, dilation_growth)]
        layers.append(nn.Conv1d(width, out_channels, 3, padding=1))
        super().__init__(*layers)


class ConvDecoder(nn.Sequential):
    """(B, C_in, T') -> (B, C_out, T' * 2^stages), the encoder mirrored with nearest x2
    upsampling."""

    def __init__(self, in_channels: int, out_channels: int, *, width: int, stages: int = 2,
                 depth: int = 3, dilation_growth: int = 3):
        layers: list[nn.Module] = [nn.Conv1d(in_channels, width, 3, padding=1), nn.ReLU()]
        for _ in range(stages):
            layers += [DilatedResidualStack(width, depth, dilation_growth),
                       nn.Upsample(scale_factor=2, mode="nearest"),
                       nn.Conv1d(width, width, 3, padding=1)]
        layers += [nn.Conv1d(width, width, 3, padding=1), nn.ReLU(),
                   nn.Conv1d(width, out_channels, 3, padding=1)]
        super().__init__(*layers)
