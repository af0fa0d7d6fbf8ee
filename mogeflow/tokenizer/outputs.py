"""The one output type every quantiser and every tokenizer returns."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch


@dataclass
class QuantizerOutput:
    """Result of quantising a set of latent vectors.

    One `EMACodebook` returns it without the G axis: quantized (N, d), codes (N,), scalar
    perplexity and usage; `stack` joins G of those.

    Attributes:
        quantized: (..., G, d) straight-through quantised vectors (values of the codebook
            entries, gradients of the inputs); G = groups (PartVQ) or layers (residual).
        codes: (..., G) long code indices.
        commit_loss: scalar, mean over G of the commitment loss ||z - sg(q)||^2.
        perplexity: (G,) exp(entropy) of each codebook's code histogram in this batch.
        usage: (G,) fraction of each codebook's entries used in this batch.
    """

    quantized: torch.Tensor
    codes: torch.Tensor
    commit_loss: torch.Tensor
    perplexity: torch.Tensor
    usage: torch.Tensor

    @classmethod
    def stack(cls, outputs: Sequence[QuantizerOutput]) -> QuantizerOutput:
        """G single-codebook outputs over the same N vectors -> one output with quantized
        (N, G, d), codes (N, G), the mean commit loss and (G,) perplexity and usage."""
        return cls(quantized=torch.stack([o.quantized for o in outputs], dim=1),
                   codes=torch.stack([o.codes for o in outputs], dim=1),
                   commit_loss=torch.stack([o.commit_loss for o in outputs]).mean(),
                   perplexity=torch.stack([o.perplexity for o in outputs]),
                   usage=torch.stack([o.usage for o in outputs]))


@dataclass
class TokenizerOutput:
    """Result of a tokenizer's forward pass on (B, T, D) normalised features.

    Attributes:
        reconstruction: (B, T, D) decoded features (normalised space).
        quantizer: the `QuantizerOutput` of the latent (B, T/4, G, d).
    """

    reconstruction: torch.Tensor
    quantizer: QuantizerOutput
