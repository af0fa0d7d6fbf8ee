"""ResidualVQ: a generic whole-body tokenizer (one encoder, L residual codebooks).

The paper's "generic RVQ + flow" ablation. Same interface as PartVQ, with the G axis being the
L residual layers instead of joint groups; the decoder reads the sum of the layers' vectors.
Axis letters: B batch, T frames, T' latent steps, L layers, d code dimension.
"""

from __future__ import annotations

import torch
from torch import nn

from mogeflow.tokenizer.base import CodebookTokenizer, ConvDecoder, ConvEncoder
from mogeflow.tokenizer.config import TokenizerConfig
from mogeflow.tokenizer.outputs import QuantizerOutput
from mogeflow.tokenizer.residual_quantizer import ResidualQuantizer


class ResidualVQ(CodebookTokenizer):
    def __init__(self, config: TokenizerConfig):
        super().__init__()
        if config.kind != "rvq":
            raise ValueError(f"ResidualVQ needs a config of kind 'rvq', got {config.kind!r}")
        self.config = config
        arch = dict(width=config.width, stages=config.stages, depth=config.depth,
                    dilation_growth=config.dilation_growth)
        self.encoder = ConvEncoder(config.feature_dim, config.code_dim, **arch)
        self.quantizer = ResidualQuantizer(num_layers=config.num_layers,
                                           num_codes=config.num_codes, dim=config.code_dim,
                                           decay=config.ema_decay,
                                           dead_threshold=config.dead_threshold)
        self.decoder = ConvDecoder(config.code_dim, config.feature_dim, **arch)

    @property
    def codebooks(self) -> nn.ModuleList:
        return self.quantizer.layers

    def quantize(self, x: torch.Tensor) -> QuantizerOutput:
        z = self.encoder(x.transpose(1, 2)).transpose(1, 2)
        b, t, d = z.shape
        out = self.quantizer(z.reshape(b * t, d))
        out.quantized = out.quantized.reshape(b, t, -1, d)
        out.codes = out.codes.reshape(b, t, -1)
        return out

    def decode(self, embeddings: torch.Tensor) -> torch.Tensor:
        return self.decoder(embeddings.sum(dim=2).transpose(1, 2)).transpose(1, 2)
