"""The generic RVQ + flow baseline: the MoGeFlow prior over a ResidualVQ's layer embeddings.

`mogeflow.flow` trains on a residual tokenizer unchanged (its frame state is the L layer
embeddings (B, T, L, d), normalised per layer by the layer codebook's statistics); only the
terminal projection differs: `nearest` goes layer by layer on the residual
(`mogeflow.flow.residual.residual_project`), `continuous` decodes the summed layer states.
"""

from __future__ import annotations

from pathlib import Path

import torch

from mogeflow.flow.residual import ResidualProjection
from mogeflow.pipeline import MoGeFlowPipeline


def rvq_flow_pipeline(prior_dir: str | Path, tokenizer, *,
                      device: torch.device | str = "cpu") -> MoGeFlowPipeline:
    """A `MoGeFlowPipeline` for a prior trained on the ResidualVQ `tokenizer`, whose
    `nearest` terminal projects on the residual. Its `generate_fn` is the baseline's."""
    return MoGeFlowPipeline.from_pretrained(prior_dir, tokenizer=ResidualProjection(tokenizer),
                                            device=device)
