"""The generation-level shuffled control: a frozen tokenizer whose codes keep their meaning to
the decoder but trade embeddings with each other.

The metric-alignment diagnostic (`mogeflow.diagnostics.geometry`) shows that the codebook's
distances track motion distances and that a shuffled association removes that alignment. This
asks the question one step further: does the flow prior *use* the geometry? `ShuffledCodebook`
wraps a `FrozenTokenizer` so that code k of group p is embedded as the entry perm_p[k] of that
group's codebook (a seeded permutation per group). Every code index still decodes to what it
did, code usage is unchanged, and the codebook's entries (hence the flow space's per-dim
statistics) are the same set; only which motion sits next to which in the flow's space is
scrambled. A flow trained on it against one trained on the real tokenizer measures what the
geometry is worth to the prior. A categorical prior reads code indices only, so it is unchanged
by construction.

The wrapper carries its own fingerprint (the tokenizer's and the seed), so a prior trained on
it refuses to load against the real tokenizer and the reverse. Axis legend: B batch, T latent
frames, P groups, D code dim, K codebook entries.
"""

from __future__ import annotations

import torch

from mogeflow.fingerprint import fingerprint_json
from mogeflow.tokenizer.frozen import PAD_CODE


class ShuffledCodebook:
    """`tokenizer` with each group's code embeddings permuted among its codes (`seed`).

    Implements what the flow prior and its pipeline call (`codebook`, `embed`, `project`,
    `decode`, `fingerprint`); everything else (encode, skeleton, sizes, ...) is the wrapped
    tokenizer's. Decoding takes codes only: a continuous state has no meaning to the real
    decoder here, so the continuous terminal is refused.
    """

    def __init__(self, tokenizer, seed: int = 0) -> None:
        if tokenizer.kind != "partvq":
            raise ValueError(f"ShuffledCodebook shuffles PartVQ group codebooks; got a "
                             f"{tokenizer.kind} tokenizer")
        self.tokenizer, self.seed = tokenizer, int(seed)
        g = torch.Generator().manual_seed(self.seed)
        k = tokenizer.num_codes
        # perm[p, k]: the entry that embeds code k; inverse[p, j]: the code entry j embeds
        self.perm = torch.stack([torch.randperm(k, generator=g)
                                 for _ in range(tokenizer.num_groups)])
        self.inverse = torch.argsort(self.perm, dim=1)
        self._fingerprint = fingerprint_json({"tokenizer": tokenizer.fingerprint,
                                              "shuffled_codebook_seed": self.seed})

    def __getattr__(self, name: str):
        if name == "tokenizer":  # not set yet (e.g. copy before __init__): no recursion
            raise AttributeError(name)
        return getattr(self.tokenizer, name)

    def __repr__(self) -> str:
        return f"ShuffledCodebook({self.tokenizer!r}, seed={self.seed})"

    @property
    def fingerprint(self) -> str:
        return self._fingerprint

    def codebook(self, g: int) -> torch.Tensor:
        """(K, D): row k is the embedding of code k (entry perm[g, k] of the real codebook)."""
        book = self.tokenizer.codebook(g)
        return book[self.perm[g].to(book.device)]

    def _through(self, table: torch.Tensor, codes: torch.Tensor) -> torch.Tensor:
        """codes (..., P) mapped group by group through table (P, K); PAD_CODE stays."""
        codes = torch.as_tensor(codes, dtype=torch.long)
        table = table.to(codes.device)
        pad = codes == PAD_CODE
        groups = torch.arange(codes.shape[-1], device=codes.device).expand_as(codes)
        return table[groups, codes.masked_fill(pad, 0)].masked_fill(pad, PAD_CODE)

    def embed(self, codes) -> torch.Tensor:
        """(B, T, P) codes -> (B, T, P, D) their shuffled embeddings (`PAD_CODE` -> zeros)."""
        return self.tokenizer.embed(self._through(self.perm, codes))

    def project(self, states) -> torch.Tensor:
        """(..., P, D) states -> (..., P) the code whose shuffled embedding is nearest."""
        return self._through(self.inverse, self.tokenizer.project(states))

    def decode(self, x) -> torch.Tensor:
        """(B, T, P) codes -> (B, 4T, F) raw features, as the real tokenizer decodes them."""
        x = torch.as_tensor(x)
        if x.is_floating_point():
            raise ValueError("a ShuffledCodebook decodes codes only (the real decoder does not "
                             "read its shuffled embeddings); sample with terminal='nearest'")
        return self.tokenizer.decode(x)
