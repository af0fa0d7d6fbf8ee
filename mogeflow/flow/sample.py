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

import functools
from dataclasses import dataclass

import torch

from mogeflow.checks import check_choice
from mogeflow.flow.codespace import CodeSpace
from mogeflow.flow.guidance import GuidedVelocity
from mogeflow.flow.model import FlowField
from mogeflow.flow.path import RectifiedPath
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


class SelfConditionedVelocity:
    """`velocity(x, t)` for the solvers that hands a self-conditioning field the endpoint
    estimate of its previous evaluation (zeros before the first), as in training.

    Args:
        velocity: `velocity(x, t, self_cond=...)` (the guided or plain field).
        min_remaining_time: the field's floor on 1 - t, used to turn v into an endpoint.
    """

    def __init__(self, velocity, min_remaining_time: float) -> None:
        self.velocity, self.min_remaining_time = velocity, min_remaining_time
        self.estimate: torch.Tensor | None = None

    def __call__(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        v = self.velocity(x, t, self_cond=self.estimate)
        self.estimate = RectifiedPath.endpoint_from(v, x, t, self.min_remaining_time)
        return v


@torch.no_grad()
def sample_states(field: FlowField, x_0: torch.Tensor, cond: TextEmbedding,
                  uncond: TextEmbedding, latent_lengths: torch.Tensor, *, steps: int,
                  guidance: float, solver: str = "euler",
                  guidance_interval: tuple[float, float] = (0.0, 1.0),
                  head_temperature: float = 1.0) -> torch.Tensor:
    """Integrate the (guided) field from noise x_0 (B, T, P, D) at t=0 to t=1.

    Guidance convention: v = v_uncond + s (v_cond - v_uncond); s = 1 runs the conditional
    field alone (no unconditional pass is needed for it). `guidance_interval` (lo, hi) limits
    guidance to lo <= t <= hi (`GuidedVelocity`). A self-conditioning field reads its own
    previous (guided) endpoint estimate (`SelfConditionedVelocity`). `head_temperature` is
    the codebook head's softmax temperature in both passes (`FlowField.velocity_and_logits`).

    Returns:
        (B, T, P, D) terminal states in the normalised code space; padded frames are zero.
    """
    mask = frame_mask(latent_lengths, x_0.shape[1])
    model = (field if head_temperature == 1.0 else
             functools.partial(field, head_temperature=head_temperature))
    if guidance == 1.0:
        conditions = {**cond.as_conditions(), "frame_mask": mask}

        def velocity(x, t, **extra):
            return model(x, t, **conditions, **extra)
    else:
        velocity = GuidedVelocity(model, cond, uncond, guidance, mask, guidance_interval)
    config = getattr(field, "config", None)
    if config is not None and config.self_condition:
        velocity = SelfConditionedVelocity(velocity, config.min_remaining_time)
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
