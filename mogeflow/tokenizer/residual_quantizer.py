"""Residual quantisation: L EMA codebooks, each quantising what the previous ones left.

Axis letters: N vectors, L layers, d code dimension.
"""

from __future__ import annotations

import torch
from torch import nn

from mogeflow.tokenizer.ema_codebook import EMACodebook
from mogeflow.tokenizer.outputs import QuantizerOutput


class ResidualQuantizer(nn.Module):
    """z ~ sum_l q_l with q_l = nearest entry of codebook l to z - sum_{k<l} q_k."""

    def __init__(self, *, num_layers: int = 6, num_codes: int = 128, dim: int = 128,
                 decay: float = 0.99, dead_threshold: float = 1.0):
        super().__init__()
        self.layers = nn.ModuleList(EMACodebook(num_codes=num_codes, dim=dim, decay=decay,
                                                dead_threshold=dead_threshold)
                                    for _ in range(num_layers))

    def forward(self, z: torch.Tensor) -> QuantizerOutput:
        """(N, d) -> quantized (N, L, d) per-layer vectors (their sum approximates z)."""
        residual, outs = z, []
        for layer in self.layers:
            outs.append(layer(residual))
            residual = residual - outs[-1].quantized.detach()
        return QuantizerOutput.stack(outs)
