"""Terminal projection for a residual tokenizer (the generic RVQ + flow ablation).

With a ResidualVQ the flow's frame state holds L layer embeddings (B, T, L, d) whose SUM the
decoder reads. Projecting each layer on its own (`FrozenTokenizer.project`) ignores that the
layers quantise residuals: an error in layer 0 is never corrected. `residual_project` instead
projects layer by layer on the residual, as the encoder's quantiser does: layer l takes the
nearest entry of codebook l to (sum of the state's first l+1 layers) - (sum of the entries
chosen for layers 0..l-1). A state that is an exact sum of codebook entries (each layer's
component equal to its chosen entry) projects back to exactly those codes.
"""

from __future__ import annotations

import torch

from mogeflow.distances import squared_distances


@torch.no_grad()
def residual_project(tokenizer, states: torch.Tensor) -> torch.Tensor:
    """(..., L, d) layer states -> (..., L) codes, nearest layer by layer on the residual.

    Args:
        tokenizer: anything with `num_groups` (L), `codebook(l) -> (K, d)`.
        states: raw (denormalised) code-embedding space, on any device.
    """
    num_layers = tokenizer.num_groups
    if states.ndim < 2 or states.shape[-2] != num_layers:
        raise ValueError(f"states must end in ({num_layers}, d) layers, got "
                         f"{tuple(states.shape)}")
    lead, d = states.shape[:-2], states.shape[-1]
    flat = states.reshape(-1, num_layers, d).float()
    target = torch.zeros_like(flat[:, 0])
    chosen = torch.zeros_like(flat[:, 0])
    codes = []
    for layer in range(num_layers):
        book = tokenizer.codebook(layer).to(flat.device).float()
        target = target + flat[:, layer]
        code = squared_distances(target - chosen, book).argmin(-1)
        chosen = chosen + book[code]
        codes.append(code)
    return torch.stack(codes, dim=-1).reshape(*lead, num_layers)


class ResidualProjection:
    """A frozen residual tokenizer whose `project` is `residual_project`.

    Everything else (fingerprint, embed, decode, codebooks, ...) is the wrapped tokenizer's,
    so the flow pipeline's `nearest` terminal projects on the residual when given this view.
    """

    def __init__(self, tokenizer) -> None:
        if getattr(tokenizer, "kind", "rvq") != "rvq":
            raise ValueError(f"residual projection is for a ResidualVQ tokenizer, got kind "
                             f"{tokenizer.kind!r}")
        self.tokenizer = tokenizer

    def project(self, states: torch.Tensor) -> torch.Tensor:
        return residual_project(self.tokenizer, states)

    def to(self, device) -> ResidualProjection:
        self.tokenizer.to(device)
        return self

    def __getattr__(self, name):
        if name == "tokenizer":  # not yet set (copying): no recursion
            raise AttributeError(name)
        return getattr(self.tokenizer, name)
