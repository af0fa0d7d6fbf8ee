"""Motion editing in code space: regenerate a time span and/or some body-part groups of a motion.

A frame of the flow's state is a set of P group embeddings, so temporal inpainting, prefix /
suffix continuation and body-part regeneration are one mechanism: integrate the flow only where
the user wants change and hold the rest on the path of the source motion.

Replacement guidance (RePaint-style, for a rectified flow). The source is encoded with the
frozen tokenizer into codes, whose normalised embeddings are the source's endpoint x_1^src
(T', P, D). The noise x_0 is the pipeline's seeded noise. Every time the solver evaluates the
velocity at time t, the KEPT entries of its input are overwritten by the source's interpolant
x_t^src = (1 - t) x_0 + t x_1^src (the same x_0), and their velocity is the path's own,
x_1^src - x_0; the edited entries get the guided field's velocity, which therefore always
sees the kept region exactly where the source's path puts it. Kept entries thus ride the
straight line to x_1^src (Euler, Heun and midpoint alike) and are set to it at t = 1, and their
terminal codes are the source's codes exactly. This is a wrapper around the vector field,
handed to the existing `sample_states` / `integrate`; there is no second ODE loop.

This module works on tensors and frozen parts (the field, the code space, the tokenizer);
`MoGeFlowPipeline.edit` / `.continue_motion` check the user's input, encode the source and the
prompt with the pipeline's shared steps and call `regenerate` here.

Strength (SDEdit-style). With strength s in (0, 1], integration starts at t_0 = 1 - s from the
source's interpolant x_{t_0}^src everywhere (the edited region included) and runs to t = 1 in
ceil(steps * s) uniform steps (the same step size as a full run). s = 1 starts from pure
noise and ignores the source inside the edited region; small s changes it little.

Decoding. The decoder is shared by all groups, so a kept group's decoded joints move a little
when another group's codes change. `splice=True` takes every kept group's feature dims in kept
frames from the source's own features after decoding, so kept body parts (and the root, when
its group is kept) are exactly the source's; edited spans fade in from the source over their
first and last 4 frames, so the switch between the source's features and decoded ones does not
jump. The default decodes the codes as they are.

Units and resolution. Spans are in the source's FEATURE frames (`frames=(start, end)`,
half-open, at the dataset's fps) or in seconds (`seconds=(start, end)`); give one of them.
One latent frame covers 4 frames, so a span is widened to whole latent frames (floor of the
start, ceiling of the end, 0.2 s at 20 fps). The source is cropped to a multiple of 4 frames
(what the tokenizer encodes), so the edited motion has that many frames (continuation: more).

Axis legend: T' latent frames, P groups, D code dim; masks are (T', P) bool, True = edited.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real

import numpy as np
import torch
from scipy.ndimage import distance_transform_edt

from mogeflow.flow.codespace import CodeSpace
from mogeflow.flow.guidance import GuidedVelocity
from mogeflow.flow.length import MAX_FRAMES, UNIT_FRAMES
from mogeflow.flow.path import RectifiedPath
from mogeflow.flow.sample import Terminal, frame_mask, sample_states, terminal_codes
from mogeflow.flow.solvers import integrate
from mogeflow.text.encoders import TextEmbedding

SIDES = ("end", "start")
SPLICE_BLEND = 4  # frames over which a spliced edit fades from the source into the new part


class ReplacementField:
    """The vector field with the kept region held on the source's path (module docstring).

    Called like the field, `(x, s, **conditions) -> velocity`, with solver time s in [0, 1]
    mapped to flow time t = t_start + (1 - t_start) s (the velocity scaled by dt/ds), so the
    solvers integrate [t_start, 1] on their usual grid. A batch of k * B rows (the guided
    field's conditional and unconditional halves) reuses the B rows of x_0, x_1 and keep.

    Args:
        field: the vector field, `field(x, t, **conditions)`.
        x_0: (B, T', P, D) the noise; x_1: (B, T', P, D) the source's normalised endpoints.
        keep: (B, T', P) bool, True where the source is kept.
        t_start: flow time the integration starts at (1 - strength).
    """

    def __init__(self, field, x_0: torch.Tensor, x_1: torch.Tensor, keep: torch.Tensor,
                 t_start: float = 0.0) -> None:
        if x_0.shape != x_1.shape or keep.shape != x_0.shape[:-1]:
            raise ValueError(f"x_0 {tuple(x_0.shape)}, x_1 {tuple(x_1.shape)} and keep "
                             f"{tuple(keep.shape)} must be (B, T', P, D), (B, T', P, D), "
                             "(B, T', P)")
        self.field, self.x_0, self.x_1 = field, x_0, x_1
        self.keep = keep[..., None]
        self.t_start = float(t_start)

    def __call__(self, x: torch.Tensor, s: torch.Tensor, **conditions) -> torch.Tensor:
        reps = x.shape[0] // self.x_0.shape[0]
        x_0, x_1, keep = (v.repeat(reps, *[1] * (v.dim() - 1))
                          for v in (self.x_0, self.x_1, self.keep))
        t = self.t_start + (1.0 - self.t_start) * s
        source = RectifiedPath().sample(x_0, x_1, t)
        x = torch.where(keep, source.x_t, x)
        v = self.field(x, t, **conditions)
        return (1.0 - self.t_start) * torch.where(keep, source.dx_t, v)


@dataclass(frozen=True)
class PromptBlend:
    """A second prompt mixed into the velocity frame by frame: (1 - w) v + w v_to, where v
    and v_to are the guided fields of the edit's prompt and of `cond` (a transition from one
    prompt into the next). `weight` is (B, T') in [0, 1]; kept entries ride the source's path
    whatever the weight."""

    cond: TextEmbedding
    weight: torch.Tensor


@torch.no_grad()
def replacement_states(field, x_0: torch.Tensor, x_1: torch.Tensor, keep: torch.Tensor,
                       cond, uncond, latent_lengths: torch.Tensor, *, steps: int,
                       guidance: float, solver: str = "euler", strength: float = 1.0,
                       blend: PromptBlend | None = None) -> torch.Tensor:
    """Integrate with the kept region replaced; (B, T', P, D) terminal states, kept = x_1.

    `steps` is the step count of a full run; strength < 1 runs ceil(steps * strength) of them
    from t = 1 - strength, starting at the source's interpolant there. `blend` mixes a second
    prompt's guided field in per frame (two guided passes per evaluation).
    """
    t_start = 1.0 - strength
    replaced = ReplacementField(field, x_0, x_1, keep, t_start)
    start = RectifiedPath.interpolate(x_0, x_1, t_start)
    count = max(1, math.ceil(steps * strength - 1e-9))
    if blend is None:
        states = sample_states(replaced, start, cond, uncond, latent_lengths, steps=count,
                               guidance=guidance, solver=solver)
    else:
        mask = frame_mask(latent_lengths, x_0.shape[1])
        v_from = GuidedVelocity(replaced, cond, uncond, guidance, mask)
        v_to = GuidedVelocity(replaced, blend.cond, uncond, guidance, mask)
        w = blend.weight.to(x_0.dtype)[..., None, None]

        def velocity(x, t):
            return (1 - w) * v_from(x, t) + w * v_to(x, t)

        states = integrate(velocity, start * mask[..., None, None], steps=count, solver=solver)
    return torch.where(keep[..., None], x_1, states)


# ---------------------------------------------------------------------------- edit regions
@dataclass(frozen=True)
class EditRegion:
    """Where an edit regenerates: latent frames [start, end) of the listed groups.

    Attributes:
        num_latent: T' latent frames of the edited motion.
        latent: (start, end) latent frames edited (the requested span widened outward).
        groups: names of the edited groups; group_index: their indices in the partition.
        num_groups: P.
    """

    num_latent: int
    latent: tuple[int, int]
    groups: tuple[str, ...]
    group_index: tuple[int, ...]
    num_groups: int

    def mask(self) -> torch.Tensor:
        """(T', P) bool, True = edited."""
        m = torch.zeros(self.num_latent, self.num_groups, dtype=torch.bool)
        m[self.latent[0]:self.latent[1], list(self.group_index)] = True
        return m

    @property
    def frames(self) -> tuple[int, int]:
        """(start, end) frames covered by the edited latent frames."""
        return self.latent[0] * UNIT_FRAMES, self.latent[1] * UNIT_FRAMES

    @property
    def boundaries(self) -> list[int]:
        """Frames where an edited span meets a kept one in time (the first frame after the
        seam); empty when the whole clip is edited."""
        a, b = self.frames
        return [f for f in (a, b) if 0 < f < self.num_latent * UNIT_FRAMES]

    def to_dict(self) -> dict:
        return {"frames": list(self.frames), "latent": list(self.latent),
                "groups": list(self.groups), "boundaries": self.boundaries}


def resolve_groups(groups, names: list[str]) -> tuple[tuple[str, ...], tuple[int, ...]]:
    """Group names (None = all, one name or a list) -> (names, indices), checked."""
    if groups is None:
        return tuple(names), tuple(range(len(names)))
    if isinstance(groups, str):
        groups = [groups]
    if not isinstance(groups, (list, tuple)) or not all(isinstance(g, str) for g in groups):
        raise ValueError(f"groups must be None (all) or a list of group names from {names}, "
                         f"got {groups!r}")
    if not groups:
        raise ValueError(f"groups is empty: the edit region would be empty; name at least one "
                         f"of {names} (or pass None to edit every group)")
    unknown = [g for g in groups if g not in names]
    if unknown:
        raise ValueError(f"unknown group name(s) {unknown}; this tokenizer's groups are "
                         f"{names}")
    index = sorted({names.index(g) for g in groups})
    return tuple(names[i] for i in index), tuple(index)


def _check_pair(span, what: str) -> tuple[float, float]:
    if not isinstance(span, (list, tuple)) or len(span) != 2 or not all(
            isinstance(v, Real) and not isinstance(v, bool) and math.isfinite(v) for v in span):
        raise ValueError(f"{what} must be a (start, end) pair of finite numbers, got {span!r}")
    return float(span[0]), float(span[1])


def span_in_frames(num_frames: int, fps: float, frames=None, seconds=None
                   ) -> tuple[int, int] | None:
    """The half-open frame span [start, end) asked for by `frames` or `seconds` (or None for
    the whole clip), checked against the clip's `num_frames` (before cropping)."""
    if frames is not None and seconds is not None:
        raise ValueError("give the span either in frames= or in seconds=, not both")
    if frames is None and seconds is None:
        return None
    if frames is not None:
        a, b = _check_pair(frames, "frames")
        if a != int(a) or b != int(b):
            raise ValueError(f"frames={frames!r} must be whole frame indices; use seconds= for "
                             "times")
        if not (0 <= a <= num_frames and 0 <= b <= num_frames):
            raise ValueError(f"frames={frames!r} lies outside the clip's 0..{num_frames} "
                             "frames")
        a, b = int(a), int(b)
    else:
        sa, sb = _check_pair(seconds, "seconds")
        duration = num_frames / fps
        if not (0 <= sa <= duration + 0.5 / fps and 0 <= sb <= duration + 0.5 / fps):
            raise ValueError(f"seconds={seconds!r} lies outside the clip, which lasts "
                             f"{duration:.2f} s ({num_frames} frames at {fps:g} fps)")
        a, b = min(round(sa * fps), num_frames), min(round(sb * fps), num_frames)
    if b <= a:
        given = f"frames={frames!r}" if frames is not None else f"seconds={seconds!r}"
        raise ValueError(f"the edit span {given} is empty: its end must come after its start "
                         "(at least one frame)")
    return a, b


def edit_region(num_latent: int, group_names: list[str], span: tuple[int, int] | None,
                groups=None) -> EditRegion:
    """The `EditRegion` of a frame span (None = all frames) and group names (None = all)."""
    names, index = resolve_groups(groups, group_names)
    if span is None:
        latent = (0, num_latent)
    else:
        latent = (span[0] // UNIT_FRAMES, min(num_latent, -(-span[1] // UNIT_FRAMES)))
        if latent[0] >= latent[1]:
            raise ValueError(f"the edit span {span} lies within the clip's last frames past "
                             f"{num_latent * UNIT_FRAMES}, which are not encoded (the clip is "
                             f"cropped to a multiple of {UNIT_FRAMES} frames)")
    return EditRegion(num_latent, latent, names, index, len(group_names))


def check_strength(strength) -> float:
    """An edit's strength, checked: a number in (0, 1]."""
    if isinstance(strength, bool) or not isinstance(strength, Real) or \
            not 0 < strength <= 1:
        raise ValueError(f"strength must be a number in (0, 1] (1 = regenerate from noise), "
                         f"got {strength!r}")
    return float(strength)


def continuation_region(num_latent: int, extra_seconds, fps: float, at: str,
                        group_names: list[str]) -> tuple[EditRegion, int]:
    """(region of the new latent frames, latent offset of the source) when `num_latent`
    latent frames are extended by `extra_seconds` (rounded up to whole latent frames) before
    (`at="start"`) or after (`at="end"`) them; every group of the new frames is edited."""
    if at not in SIDES:
        raise ValueError(f"at must be one of {list(SIDES)}, got {at!r}")
    if isinstance(extra_seconds, bool) or not isinstance(extra_seconds, Real) or \
            not math.isfinite(extra_seconds) or extra_seconds <= 0:
        raise ValueError(f"extra_seconds must be a positive number of seconds, got "
                         f"{extra_seconds!r}")
    extra = math.ceil(round(extra_seconds * fps, 6) / UNIT_FRAMES)
    room = MAX_FRAMES // UNIT_FRAMES - num_latent
    if extra > room:
        raise ValueError(f"extending {num_latent * UNIT_FRAMES} frames by {extra_seconds:g} s "
                         f"({extra * UNIT_FRAMES} frames) exceeds the prior's {MAX_FRAMES} "
                         f"frames; at most {room * UNIT_FRAMES / fps:g} s can be added")
    total = num_latent + extra
    latent = (0, extra) if at == "start" else (num_latent, total)
    region = EditRegion(total, latent, tuple(group_names), tuple(range(len(group_names))),
                        len(group_names))
    return region, extra if at == "start" else 0


# ---------------------------------------------------------------------------- regeneration
@torch.no_grad()
def regenerate(field, space: CodeSpace, tokenizer, x_0: torch.Tensor, codes: torch.Tensor,
               keep: torch.Tensor, cond: TextEmbedding, uncond: TextEmbedding, *, steps: int,
               guidance: float, solver: str, terminal: str, strength: float = 1.0,
               blend: PromptBlend | None = None) -> Terminal:
    """Regenerate the entries of `codes` that are not kept; the rest stay the source's.

    Args:
        field: the vector field; space: its `CodeSpace`; tokenizer: the frozen tokenizer.
        x_0: (B, T', P, D) noise; codes: (B, T', P) source codes (any value where not kept,
            e.g. -1 in new frames); keep: (B, T', P) bool, True where the source is kept.
        cond, uncond: text embeddings of the prompts (B rows) and of "".
        blend: a second prompt mixed in per frame (`PromptBlend`), or None.

    Returns:
        `Terminal` whose codes equal `codes` wherever kept and whose decoder input holds the
        source's exact code embeddings there (continuous terminal) or the codes (nearest).
    """
    n = codes.shape[1]
    held = codes.clamp_min(0)
    x_1 = space.endpoints(tokenizer, held)
    states = replacement_states(field, x_0, x_1, keep, cond, uncond,
                                torch.full((len(codes),), n, device=codes.device), steps=steps,
                                guidance=guidance, solver=solver, strength=strength,
                                blend=blend)
    end = terminal_codes(states, space, tokenizer, terminal)
    # kept codes are the source's by construction; setting them guards against projection ties
    out = torch.where(keep, held, end.codes.to(held.device))
    if terminal == "nearest":
        return Terminal(out, out)
    exact = tokenizer.embed(held).to(end.decoder_input.dtype)
    return Terminal(out, torch.where(keep[..., None], exact, end.decoder_input))


def splice_kept(decoded: np.ndarray, source: np.ndarray, keep: torch.Tensor, groups,
                blend: int = SPLICE_BLEND) -> np.ndarray:
    """Decoded (T, D) features with every dim no edited group reads, in every frame no edit
    touches, taken from the source's features (T, D) instead.

    A shared decoder reads all groups, so a kept group's decoded joints move a little when
    another group's codes change; splicing makes the kept body parts (and the root, when its
    group is kept) exactly the source's. Inside an edited span, the first and last `blend`
    frames next to kept frames fade from the source to the decoded features (weights
    1/(blend+1) .. blend/(blend+1)), so the switch does not jump; kept frames stay exact.
    `keep` is (T', P); `groups` the feature dims of each group (`tokenizer.groups`).
    """
    weight = np.zeros(decoded.shape, dtype=np.float64)
    for g, dims in enumerate(groups):
        edited = (~keep[:, g].cpu()).repeat_interleave(UNIT_FRAMES).numpy()
        if not edited.any():
            continue
        # frames from the nearest kept frame of this group (all edited: no fade)
        depth = distance_transform_edt(edited) if not edited.all() else \
            np.full(len(edited), np.inf)
        w = np.where(edited, np.minimum(depth / (blend + 1), 1.0), 0.0)
        weight[:, dims] = np.maximum(weight[:, dims], w[:, None])
    return (weight * decoded + (1 - weight) * source).astype(np.float32)
