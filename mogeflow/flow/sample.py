"""Sampling the prior: seeded noise -> guided ODE in code space -> terminal codes / states.

Axis legend: B batch, T latent frames (= frames / 4), P groups, D code dim.
The model knows nothing about sampling and the solvers know nothing about text; this module
joins them: it wraps the field with its conditions (and guidance), integrates, and hands back
the terminal state for one of two terminal modes:

- `nearest` (the paper): each group component goes to the nearest entry of its own codebook;
  the decoder reads those codes.
- `continuous` (the reference code): the decoder reads the terminal state itself
  (denormalised); the codes are still reported (nearest entries) for inspection.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from mogeflow.checks import check_choice
from mogeflow.flow.codespace import CodeSpace
from mogeflow.flow.guidance import GuidedVelocity
from mogeflow.flow.model import FlowField
from mogeflow.flow.solvers import integrate
from mogeflow.text.encoders import TextEmbedding

TERMINALS = ("nearest", "continuous")


def check_terminal(terminal: str) -> None:
    check_choice(terminal, "terminal mode", TERMINALS)


def frame_mask(latent_lengths: torch.Tensor, num_frames: int | None = None) -> torch.Tensor:
    """(B, T) bool: True for the first latent_lengths[b] frames."""
    n = int(latent_lengths.max()) if num_frames is None else num_frames
    return torch.arange(n, device=latent_lengths.device)[None] < latent_lengths[:, None]


def seeded_noise(count: int, max_frames: int, num_groups: int, dim: int, seed: int
                 ) -> torch.Tensor:
    """x_0 (count, max_frames, P, D) on the CPU: sample i's noise depends only on (seed, i),
    not on the batch it is generated in or the device it runs on."""
    g = torch.Generator().manual_seed(seed)
    return torch.randn(count, max_frames, num_groups, dim, generator=g)


@torch.no_grad()
def sample_states(field: FlowField, x_0: torch.Tensor, cond: TextEmbedding,
                  uncond: TextEmbedding, latent_lengths: torch.Tensor, *, steps: int,
                  guidance: float, solver: str = "euler",
                  guidance_interval: tuple[float, float] = (0.0, 1.0)) -> torch.Tensor:
    """Integrate the (guided) field from noise x_0 (B, T, P, D) at t=0 to t=1.

    Guidance convention: v = v_uncond + s (v_cond - v_uncond); s = 1 runs the conditional
    field alone (no unconditional pass is needed for it). `guidance_interval` (lo, hi) limits
    guidance to lo <= t <= hi (`GuidedVelocity`).

    Returns:
        (B, T, P, D) terminal states in the normalised code space; padded frames are zero.
    """
    mask = frame_mask(latent_lengths, x_0.shape[1])
    if guidance == 1.0:
        conditions = {**cond.as_conditions(), "frame_mask": mask}

        def velocity(x, t):
            return field(x, t, **conditions)
    else:
        velocity = GuidedVelocity(field, cond, uncond, guidance, mask, guidance_interval)
    return integrate(velocity, x_0 * mask[..., None, None], steps=steps, solver=solver)


@dataclass
class Terminal:
    """Terminal codes (B, T, P) and what the decoder reads: codes, or (B, T, P, D) states."""

    codes: torch.Tensor
    decoder_input: torch.Tensor


def terminal_codes(states: torch.Tensor, space: CodeSpace, tokenizer, mode: str) -> Terminal:
    """Project (nearest) or keep (continuous) the terminal states for the decoder."""
    check_terminal(mode)
    codes = space.nearest_codes(tokenizer, states)
    return Terminal(codes, codes if mode == "nearest" else space.denormalize(states))
