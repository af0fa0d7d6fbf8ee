"""The space the flow lives in: frozen codebook embeddings, normalised per group and dim.

The reference normalises each group's embeddings per dimension by the mean and std of that
group's codebook entries, so every group enters the flow at unit scale; sampling undoes it
before projection or decoding. Axis legend: B batch, T latent frames, P groups, D code dim,
K codebook entries.

The tokenizer is the frozen `FrozenTokenizer` (or anything with the same methods):
`embed(codes (B, T, P)) -> (B, T, P, D)`, `project(states (B, T, P, D)) -> codes`,
`codebook(p) -> (K, D)`, `num_groups`, `fingerprint`.
"""

from __future__ import annotations

import torch
from torch import nn


class CodeSpace(nn.Module):
    """Per-group, per-dim codebook statistics and the maps in and out of the flow's space.

    Buffers: mean, std (P, D), computed from the codebooks at construction.
    """

    def __init__(self, codebooks: list[torch.Tensor]) -> None:
        super().__init__()
        if not codebooks or len({c.shape[1] for c in codebooks}) != 1:
            raise ValueError("need one (K_p, D) codebook per group, all with the same D")
        self.register_buffer("mean", torch.stack([c.float().mean(0) for c in codebooks]))
        self.register_buffer("std", torch.stack([c.float().std(0).clamp_min(1e-6)
                                                 for c in codebooks]))

    @classmethod
    def from_tokenizer(cls, tokenizer) -> CodeSpace:
        return cls([tokenizer.codebook(p).detach().cpu() for p in range(tokenizer.num_groups)])

    @property
    def num_groups(self) -> int:
        return self.mean.shape[0]

    @property
    def group_dim(self) -> int:
        return self.mean.shape[1]

    def normalize(self, embeddings: torch.Tensor) -> torch.Tensor:
        """(..., P, D) raw code embeddings -> the flow's unit-scale space."""
        return (embeddings - self.mean) / self.std

    def denormalize(self, states: torch.Tensor) -> torch.Tensor:
        """(..., P, D) flow states -> raw code-embedding space (what the decoder reads)."""
        return states * self.std + self.mean

    def flow_codebooks(self, tokenizer) -> torch.Tensor:
        """(P, K, D) every group's codebook entries in the flow's normalised space."""
        with torch.no_grad():
            books = torch.stack([tokenizer.codebook(p).detach().float().to(self.mean.device)
                                 for p in range(self.num_groups)])
            return self.normalize(books.transpose(0, 1)).transpose(0, 1)

    def endpoints(self, tokenizer, codes: torch.Tensor) -> torch.Tensor:
        """x_1 (B, T, P, D): normalised frozen embeddings of codes (B, T, P)."""
        with torch.no_grad():
            return self.normalize(tokenizer.embed(codes).float().to(self.mean.device))

    def nearest_codes(self, tokenizer, states: torch.Tensor) -> torch.Tensor:
        """(B, T, P) codes: each group component to its nearest entry of its own codebook.

        The distance is taken in the raw codebook space (the paper's projection), not in the
        normalised one, so states are denormalised first.
        """
        with torch.no_grad():
            return tokenizer.project(self.denormalize(states)).to(states.device)
