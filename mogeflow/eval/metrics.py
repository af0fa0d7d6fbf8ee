"""The standard text-to-motion metrics, computed on evaluator embeddings.

Every function takes plain arrays of embeddings (numpy or torch, moved to float64 numpy) and,
where it samples, an explicit seed; none of them knows about models or datasets.

Shapes: `N` motions (or texts), `E` embedding width, `P` prompts, `S` samples per prompt.

- `r_precision`: rank the 32 motions of a batch by Euclidean distance to each text; top-k
  accuracy of the true motion, over full batches of 32 (an incomplete last batch is dropped, as
  the standard loader does).
- `mm_dist`: mean Euclidean distance of matched (text, motion) pairs over the same batches.
- `fid`: Frechet distance between Gaussian fits of two embedding sets.
- `diversity`: mean distance over 300 random pairs of motions.
- `multimodality`: for each prompt, mean distance over 10 random pairs of its S generations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mogeflow.distances import euclidean_distances

R_PRECISION_BATCH = 32
DIVERSITY_PAIRS = 300
MULTIMODALITY_PAIRS = 10


def _as_matrix(x, name: str) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"{name} must be a (N, E) matrix of embeddings, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{name} contains NaN or inf")
    return x


@dataclass(frozen=True)
class RetrievalScores:
    """R-Precision top-1..k and MM-Dist over `num_batches` full batches of `batch_size` pairs."""

    top_k: tuple[float, ...]
    mm_dist: float
    num_batches: int
    batch_size: int


def retrieval_scores(text_emb, motion_emb, *, batch_size: int = R_PRECISION_BATCH,
                     top_k: int = 3) -> RetrievalScores:
    """R-Precision and MM-Dist of matched pairs `text_emb[i] <-> motion_emb[i]`.

    Args:
        text_emb, motion_emb: (N, E), row i of each is one matched pair, in the order the
            batches are formed (shuffle before calling; the protocol does).
        batch_size: pairs per ranking pool (32 in the standard protocol).
        top_k: largest k reported.

    Ties in distance count against the true motion only when another motion is strictly
    closer, so constructed embeddings give exact answers.
    """
    t = _as_matrix(text_emb, "text_emb")
    m = _as_matrix(motion_emb, "motion_emb")
    if t.shape != m.shape:
        raise ValueError(f"text_emb {t.shape} and motion_emb {m.shape} must match")
    num_batches = t.shape[0] // batch_size
    if num_batches == 0:
        raise ValueError(f"R-Precision needs at least one full batch of {batch_size} pairs, "
                         f"got {t.shape[0]}")
    hits = np.zeros(top_k)
    matched = 0.0
    for b in range(num_batches):
        sl = slice(b * batch_size, (b + 1) * batch_size)
        d = euclidean_distances(t[sl], m[sl])
        true = np.diag(d)
        rank = (d < true[:, None]).sum(1)  # number of motions strictly closer than the true one
        hits += (rank[:, None] < np.arange(1, top_k + 1)[None, :]).sum(0)
        matched += true.sum()
    n = num_batches * batch_size
    return RetrievalScores(tuple(float(h / n) for h in hits), float(matched / n), num_batches,
                           batch_size)


def r_precision(text_emb, motion_emb, *, batch_size: int = R_PRECISION_BATCH,
                top_k: int = 3) -> tuple[float, ...]:
    """(top-1, ..., top-k) retrieval accuracy in batches (see `retrieval_scores`)."""
    return retrieval_scores(text_emb, motion_emb, batch_size=batch_size, top_k=top_k).top_k


def mm_dist(text_emb, motion_emb, *, batch_size: int = R_PRECISION_BATCH) -> float:
    """Mean distance of matched pairs over the full batches (see `retrieval_scores`)."""
    return retrieval_scores(text_emb, motion_emb, batch_size=batch_size).mm_dist


def sqrtm_psd(a: np.ndarray) -> np.ndarray:
    """Square root of a symmetric positive semi-definite matrix via its eigendecomposition.

    Negative eigenvalues from round-off are clipped to 0, so the result is real and symmetric.
    """
    a = np.asarray(a, dtype=np.float64)
    w, v = np.linalg.eigh(0.5 * (a + a.T))
    return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def trace_sqrt_product(cov1: np.ndarray, cov2: np.ndarray) -> float:
    """Tr(sqrt(cov1 @ cov2)) for PSD covariances, stably.

    sqrt(cov1) cov2 sqrt(cov1) is symmetric PSD and similar to cov1 cov2, so both have the same
    eigenvalues; summing the square roots of its clipped eigenvalues avoids the complex round-off
    a general `sqrtm` of the non-symmetric product produces.
    """
    s1 = sqrtm_psd(cov1)
    m = s1 @ np.asarray(cov2, dtype=np.float64) @ s1
    w = np.linalg.eigvalsh(0.5 * (m + m.T))
    return float(np.sqrt(np.clip(w, 0.0, None)).sum())


def gaussian_stats(emb) -> tuple[np.ndarray, np.ndarray]:
    """(N, E) -> mean (E,) and unbiased covariance (E, E)."""
    x = _as_matrix(emb, "emb")
    if x.shape[0] < 2:
        raise ValueError(f"a covariance needs at least 2 embeddings, got {x.shape[0]}")
    return x.mean(0), np.cov(x, rowvar=False)


def frechet_distance(mu1, cov1, mu2, cov2) -> float:
    """||mu1 - mu2||^2 + Tr(cov1 + cov2 - 2 sqrt(cov1 cov2))."""
    mu1, mu2 = np.asarray(mu1, np.float64), np.asarray(mu2, np.float64)
    cov1, cov2 = np.asarray(cov1, np.float64), np.asarray(cov2, np.float64)
    if mu1.shape != mu2.shape or cov1.shape != cov2.shape or cov1.shape != mu1.shape * 2:
        raise ValueError(f"mismatched Gaussian stats: means {mu1.shape}, {mu2.shape}; "
                         f"covariances {cov1.shape}, {cov2.shape}")
    diff = mu1 - mu2
    value = diff @ diff + np.trace(cov1) + np.trace(cov2) - 2.0 * trace_sqrt_product(cov1, cov2)
    return float(max(value, 0.0))


def fid(real_emb, generated_emb) -> float:
    """Frechet distance between Gaussian fits of two (N, E) embedding sets."""
    return frechet_distance(*gaussian_stats(real_emb), *gaussian_stats(generated_emb))


def diversity(motion_emb, *, seed: int, pairs: int = DIVERSITY_PAIRS) -> float:
    """Mean distance between `pairs` random pairs of motions (two draws without replacement)."""
    x = _as_matrix(motion_emb, "motion_emb")
    if x.shape[0] < pairs:
        raise ValueError(f"Diversity with {pairs} pairs needs at least {pairs} motions, "
                         f"got {x.shape[0]}; pass fewer pairs for a small set")
    rng = np.random.default_rng(seed)
    first = rng.choice(x.shape[0], pairs, replace=False)
    second = rng.choice(x.shape[0], pairs, replace=False)
    return float(np.linalg.norm(x[first] - x[second], axis=1).mean())


def multimodality(motion_emb, *, seed: int, pairs: int = MULTIMODALITY_PAIRS) -> float:
    """(P, S, E) generations per prompt -> mean distance over `pairs` random pairs per prompt.

    The same pair indices are used for every prompt, as in the standard protocol.
    """
    if hasattr(motion_emb, "detach"):
        motion_emb = motion_emb.detach().cpu().numpy()
    x = np.asarray(motion_emb, dtype=np.float64)
    if x.ndim != 3:
        raise ValueError(f"multimodality expects (prompts, samples, E), got shape {x.shape}")
    if x.shape[1] < pairs:
        raise ValueError(f"MultiModality with {pairs} pairs needs at least {pairs} samples per "
                         f"prompt, got {x.shape[1]}")
    rng = np.random.default_rng(seed)
    first = rng.choice(x.shape[1], pairs, replace=False)
    second = rng.choice(x.shape[1], pairs, replace=False)
    return float(np.linalg.norm(x[:, first] - x[:, second], axis=2).mean())
