"""PartVQ: one conv encoder and one EMA codebook per joint group, one shared decoder.

Axis letters: B batch, T frames, T' = T / 4 latent steps, P groups, d code dimension,
D feature dims. The decoder reads the concatenation of the P quantised group embeddings.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from mogeflow.tokenizer.base import CodebookTokenizer, ConvDecoder, ConvEncoder, make_codebooks
from mogeflow.tokenizer.config import TokenizerConfig
from mogeflow.tokenizer.outputs import QuantizerOutput


class PartVQ(CodebookTokenizer):
    """Part-wise VQ tokenizer over `group_dims` (P lists of feature dims, e.g. a Partition's)."""

    def __init__(self, config: TokenizerConfig, group_dims: Sequence[Sequence[int]]):
        super().__init__()
        if config.kind != "partvq":
            raise ValueError(f"PartVQ needs a config of kind 'partvq', got {config.kind!r}")
        self.config = config
        arch = dict(width=config.width, stages=config.stages, depth=config.depth,
                    dilation_growth=config.dilation_growth)
        for g, dims in enumerate(group_dims):
            if not dims or min(dims) < 0 or max(dims) >= config.feature_dim:
                raise ValueError(f"group {g} dims must be non-empty and inside "
                                 f"0..{config.feature_dim - 1}")
            self.register_buffer(f"dims_{g}", torch.tensor(sorted(dims)), persistent=False)
        self.group_dims = [sorted(int(d) for d in dims) for dims in group_dims]
        self.encoders = nn.ModuleList(ConvEncoder(len(dims), config.code_dim, **arch)
                                      for dims in self.group_dims)
        self.codebooks = make_codebooks(config, len(self.group_dims))
        self.decoder = ConvDecoder(len(self.group_dims) * config.code_dim, config.feature_dim,
                                   **arch)

    def quantize(self, x: torch.Tensor) -> QuantizerOutput:
        latents = []
        for g, encoder in enumerate(self.encoders):
            part = x.index_select(-1, getattr(self, f"dims_{g}")).transpose(1, 2)
            latents.append(encoder(part).transpose(1, 2))
        return self._stack_groups(latents)

    def decode(self, embeddings: torch.Tensor) -> torch.Tensor:
        b, t, p, d = embeddings.shape
        h = embeddings.reshape(b, t, p * d).transpose(1, 2)
        return self.decoder(h).transpose(1, 2)
