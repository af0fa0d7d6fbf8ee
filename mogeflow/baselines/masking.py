"""Masking for the categorical prior: the cosine schedule, training masks, guided logits and
iterative confidence-based decoding.

Axis legend: B batch, T latent frames, P joint groups, K codebook entries.
Every (frame, group) pair is one token: it is masked, ranked by confidence and decoded on its
own, so the groups of a frame decode independently of each other.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from mogeflow.flow.guidance import broadcast_unconditional
from mogeflow.flow.sample import frame_mask
from mogeflow.text.encoders import TextEmbedding


def cosine_mask_ratio(progress: torch.Tensor | float) -> torch.Tensor:
    """Fraction of tokens masked at progress u in [0, 1]: cos(u * pi / 2) (1 at 0, 0 at 1)."""
    u = torch.as_tensor(progress, dtype=torch.float64)
    if bool(((u < 0) | (u > 1)).any()):
        raise ValueError(f"progress must lie in [0, 1], got {u.tolist()}")
    return torch.cos(u * math.pi / 2)


def masked_counts(steps: int, totals: torch.Tensor) -> torch.Tensor:
    """(steps, B) tokens still masked AFTER each decoding step: floor(cos(pi/2 (s+1)/S) * N_b).

    Non-increasing in s and exactly 0 after the last step, so S steps fill every token.
    """
    if steps < 1:
        raise ValueError(f"decoding needs steps >= 1, got {steps}")
    ratios = cosine_mask_ratio(torch.arange(1, steps + 1) / steps)
    ratios[-1] = 0.0  # cos(pi/2) is 6e-17, not 0
    return torch.floor(ratios[:, None] * totals.double()[None]).long()


# confidences (log-probabilities) closer than this are ties: a batched forward moves a logit by
# ~1e-5 with the batch's padding and size, and the all-[MASK] first step gives every frame of a
# group the same logits (attention over identical keys ignores position), so ties broken by that
# float noise made a prompt's codes depend on the other prompts of its batch
CONFIDENCE_RESOLUTION = 1e-2


def confidence_ranks(confidence: torch.Tensor, tiebreak: torch.Tensor) -> torch.Tensor:
    """(B, T, P) float64 ranking key: confidence on a `CONFIDENCE_RESOLUTION` grid, ties broken
    by `tiebreak` (B, T, P) in [0, 1) (the sample's own noise); +inf stays +inf."""
    return torch.floor(confidence.double() / CONFIDENCE_RESOLUTION) + tiebreak.double()


def lowest_ranked(scores: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
    """(B, T, P) bool: per sample, the `counts[b]` tokens with the LOWEST scores (ties by
    position)."""
    b = scores.shape[0]
    flat = scores.reshape(b, -1)
    rank = flat.argsort(dim=1, stable=True).argsort(dim=1, stable=True)
    return (rank < counts[:, None].to(rank.device)).reshape(scores.shape)


def training_mask(latent_lengths: torch.Tensor, num_frames: int, num_groups: int,
                  g: torch.Generator) -> torch.Tensor:
    """(B, T, P) bool tokens to mask for one training batch.

    Per sample a ratio cos(u pi / 2), u ~ U(0, 1), of its n_b * P valid tokens (at least one)
    is chosen uniformly at random; padded frames are never masked.
    """
    b = len(latent_lengths)
    totals = latent_lengths.cpu() * num_groups
    ratio = cosine_mask_ratio(torch.rand(b, generator=g).double())
    counts = torch.clamp(torch.ceil(ratio * totals).long(), min=1)
    scores = torch.rand(b, num_frames, num_groups, generator=g)
    valid = frame_mask(latent_lengths.cpu(), num_frames)[..., None].expand_as(scores)
    return lowest_ranked(scores.masked_fill(~valid, 2.0), counts)


class GuidedLogits:
    """`logits(codes)` with classifier-free guidance for fixed text and frame mask.

    Convention (the paper's, as for the flow): logits = uncond + s * (cond - uncond); s = 1 is
    the conditional model alone (no unconditional pass). The two passes run as ONE batched
    forward of size 2B.

    Args:
        model: called as `model(codes, **conditions) -> (B, T, P, K)`.
        cond: text embedding of the prompts (B rows); uncond: of "" (1 or B rows).
        scale: guidance scale s >= 0; frame_mask: (B, T) bool valid latent frames.
    """

    def __init__(self, model: nn.Module, cond: TextEmbedding, uncond: TextEmbedding,
                 scale: float, frame_mask: torch.Tensor) -> None:
        uncond = broadcast_unconditional(cond, uncond, scale)
        self.model, self.scale = model, float(scale)
        pair = TextEmbedding.cat([cond, uncond]) if self.scale != 1.0 else cond
        self.conditions = {**pair.as_conditions(),
                           "frame_mask": frame_mask if self.scale == 1.0
                           else torch.cat([frame_mask, frame_mask])}

    def __call__(self, codes: torch.Tensor) -> torch.Tensor:
        if self.scale == 1.0:
            return self.model(codes, **self.conditions)
        cond, uncond = self.model(torch.cat([codes, codes]), **self.conditions).chunk(2)
        return uncond + self.scale * (cond - uncond)


def sample_seed(seed: int, index: int) -> int:
    """Seed of prompt `index`'s decoding noise: depends only on (seed, index)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1, np.uint64)[0] >> 1)


def per_sample_uniform(generators: list[torch.Generator], max_frames: int, frames: int,
                       shape: tuple[int, ...], device) -> torch.Tensor:
    """(B, frames, *shape) U(0, 1) noise, sample b's from generators[b]; drawn at `max_frames`
    and cut, so a sample's noise does not depend on the longest sample of its batch."""
    return torch.stack([torch.rand(max_frames, *shape, generator=g)
                        for g in generators])[:, :frames].to(device)


@torch.no_grad()
def decode_iteratively(logits_fn: Callable[[torch.Tensor], torch.Tensor],
                       latent_lengths: torch.Tensor, *, num_groups: int, num_codes: int,
                       steps: int, generators: list[torch.Generator], max_frames: int,
                       temperature: float = 1.0) -> torch.Tensor:
    """Confidence-based iterative decoding from an all-[MASK] canvas.

    Each step predicts every token, samples a code for each still-masked token (Gumbel-max at
    `temperature`; 0 = argmax), and keeps the sampled codes except for the lowest-confidence
    ones (probability of the sampled code), of which `masked_counts` stay masked. Decoded
    tokens are never masked again. Confidences within `CONFIDENCE_RESOLUTION` are ties, broken
    by the sample's own generator, so a sample's codes do not depend on its batch.

    Args:
        logits_fn: codes (B, T, P) with [MASK] = num_codes -> logits (B, T, P, K).
        latent_lengths: (B,) valid latent frames per sample.
        generators: one CPU generator per sample (its noise is independent of the batch).
        max_frames: frames of noise drawn per sample and step (>= T), fixed so that a
            sample's noise does not depend on the longest sample of its batch.

    Returns:
        (B, T, P) codes in 0..K-1 (padded frames hold 0).
    """
    if temperature < 0:
        raise ValueError(f"temperature must be >= 0, got {temperature}")
    if len(generators) != len(latent_lengths):
        raise ValueError(f"need one generator per sample: {len(generators)} for "
                         f"{len(latent_lengths)}")
    dev = latent_lengths.device
    n = int(latent_lengths.max())
    if n > max_frames:
        raise ValueError(f"latent length {n} exceeds max_frames={max_frames}")
    valid = frame_mask(latent_lengths, n)[..., None].expand(-1, -1, num_groups)
    masked = valid.clone()
    codes = torch.where(valid, num_codes, 0)
    schedule = masked_counts(steps, latent_lengths.cpu() * num_groups)
    for s in range(steps):
        logits = logits_fn(codes).float()
        logp = torch.log_softmax(logits, dim=-1)
        u = per_sample_uniform(generators, max_frames, n, (num_groups, num_codes + 1), dev)
        if temperature > 0:
            gumbel = -torch.log(-torch.log(u[..., :num_codes].clamp(1e-20, 1 - 1e-7)))
            sampled = (logits / temperature + gumbel).argmax(-1)
        else:
            sampled = logits.argmax(-1)
        confidence = logp.gather(-1, sampled[..., None])[..., 0]
        confidence = confidence.masked_fill(~masked, math.inf)
        still = lowest_ranked(confidence_ranks(confidence, u[..., num_codes]), schedule[s]) & masked
        codes = torch.where(masked & ~still, sampled, codes)
        masked = still
    return codes
