"""Euclidean distance matrices between two sets of row vectors, for numpy and torch alike.

Axis letters: N rows of `a`, M rows of `b`, D dimensions. The matrix is expanded as
|a|^2 - 2 a.b + |b|^2, one matrix product instead of an (N, M, D) difference tensor; the
codebooks' nearest-entry quantisation, the projection of flow states, the geometry diagnostics
and the retrieval metrics all use this one expansion, so they agree on every nearest neighbour.
"""

from __future__ import annotations

import numpy as np
import torch


def squared_distances(a, b):
    """(N, D), (M, D) -> (N, M) squared distances, in the type and dtype of the inputs.

    Rounding can leave entries slightly below 0 for (nearly) equal rows; `euclidean_distances`
    clips them, an argmin does not need to.
    """
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"distances need (N, D) and (M, D) matrices, got shapes "
                         f"{tuple(a.shape)} and {tuple(b.shape)}")
    return (a ** 2).sum(1)[:, None] - 2 * a @ b.T + (b ** 2).sum(1)[None]


def euclidean_distances(a, b):
    """(N, D), (M, D) -> (N, M) Euclidean distances (squared distances clipped at 0)."""
    squared = squared_distances(a, b)
    if isinstance(squared, torch.Tensor):
        return squared.clamp_min(0.0).sqrt()
    return np.sqrt(np.maximum(squared, 0.0))
