"""The one output type every quantiser and every tokenizer returns."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class QuantizerOutput:
    """Result of quantising a set of latent vectors.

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


@dataclass
class TokenizerOutput:
    """Result of a tokenizer's forward pass on (B, T, D) normalised features.

    Attributes:
        reconstruction: (B, T, D) decoded features (normalised space).
        quantizer: the `QuantizerOutput` of the latent (B, T/4, G, d).
    """

    reconstruction: torch.Tensor
    quantizer: QuantizerOutput
