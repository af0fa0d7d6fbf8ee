"""What every codebook tokenizer shares: embed / project / forward over G codebooks, and the
1D convolutional encoder and decoder with x2 temporal resampling stages.

Axis letters: B batch, C channels, T frames, T' = T / downsample latent steps, G codebooks
(joint groups for PartVQ, residual layers for ResidualVQ), d code dimension, K entries,
D feature dims.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import replace

import torch
from torch import nn

from mogeflow.tokenizer.config import TokenizerConfig
from mogeflow.tokenizer.ema_codebook import EMACodebook
from mogeflow.tokenizer.outputs import QuantizerOutput, TokenizerOutput


class CodebookTokenizer(nn.Module, ABC):
    """Base class: subclasses define `codebooks` (G `EMACodebook`s), `quantize` and `decode`."""

    config: TokenizerConfig
    codebooks: nn.ModuleList  # G EMACodebooks

    @property
    def num_codebooks(self) -> int:
        return len(self.codebooks)

    @property
    def downsample(self) -> int:
        return self.config.downsample

    @abstractmethod
    def quantize(self, x: torch.Tensor) -> QuantizerOutput:
        """(B, T, D) normalised features -> quantised latent (B, T', G, d) and codes."""

    @abstractmethod
    def decode(self, embeddings: torch.Tensor) -> torch.Tensor:
        """(B, T', G, d) codebook vectors -> (B, T, D) normalised features."""

    def codebook(self, g: int) -> torch.Tensor:
        """(K, d) entries of codebook g."""
        return self.codebooks[g].embedding

    def embed(self, codes: torch.Tensor) -> torch.Tensor:
        """(B, T', G) long -> (B, T', G, d): each column looked up in its own codebook."""
        if codes.shape[-1] != self.num_codebooks:
            raise ValueError(f"codes must end in {self.num_codebooks} codebooks, got shape "
                             f"{tuple(codes.shape)}")
        if codes.numel() and (codes.min() < 0 or codes.max() >= self.config.num_codes):
            raise ValueError(f"codes must lie in 0..{self.config.num_codes - 1}, got "
                             f"{int(codes.min())}..{int(codes.max())}")
        return torch.stack([cb.lookup(codes[..., g]) for g, cb in enumerate(self.codebooks)],
                           dim=-2)

    def project(self, states: torch.Tensor) -> torch.Tensor:
        """(..., G, d) states -> (..., G) codes: nearest entry of each codebook's own entries."""
        if states.shape[-2:] != (self.num_codebooks, self.config.code_dim):
            raise ValueError(f"states must end in ({self.num_codebooks}, {self.config.code_dim})"
                             f", got shape {tuple(states.shape)}")
        lead = states.shape[:-2]
        codes = [cb.nearest(states[..., g, :].reshape(-1, self.config.code_dim)).reshape(lead)
                 for g, cb in enumerate(self.codebooks)]
        return torch.stack(codes, dim=-1)

    def forward(self, x: torch.Tensor) -> TokenizerOutput:
        """(B, T, D) normalised features, T a multiple of `downsample` -> reconstruction."""
        if x.ndim != 3 or x.shape[-1] != self.config.feature_dim:
            raise ValueError(f"features must be (B, T, {self.config.feature_dim}), got "
                             f"{tuple(x.shape)}")
        if x.shape[1] % self.downsample:
            raise ValueError(f"T={x.shape[1]} frames is not a multiple of {self.downsample}; "
                             f"crop or pad the sequence")
        q = self.quantize(x)
        return TokenizerOutput(reconstruction=self.decode(q.quantized), quantizer=q)

    def _stack_groups(self, latents: list[torch.Tensor]) -> QuantizerOutput:
        """G latents (B, T', d) -> each through its own codebook -> one QuantizerOutput."""
        b, t, d = latents[0].shape
        out = QuantizerOutput.stack([cb(z.reshape(b * t, d)) for cb, z in
                                     zip(self.codebooks, latents, strict=True)])
        return replace(out, quantized=out.quantized.reshape(b, t, -1, d),
                       codes=out.codes.reshape(b, t, -1))


def make_codebooks(config: TokenizerConfig, count: int) -> nn.ModuleList:
    return nn.ModuleList(EMACodebook(num_codes=config.num_codes, dim=config.code_dim,
                                     decay=config.ema_decay,
                                     dead_threshold=config.dead_threshold)
                         for _ in range(count))


# ------------------------------------------------------------ encoder and decoder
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
