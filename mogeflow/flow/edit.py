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

from mogeflow.checks import check_seed
from mogeflow.flow.length import MAX_FRAMES, MIN_FRAMES, UNIT_FRAMES
from mogeflow.flow.sample import check_terminal, sample_states, seeded_noise, terminal_codes
from mogeflow.flow.solvers import check_solver
from mogeflow.motion.features import features_from_joints
from mogeflow.motion.motion import Motion
from mogeflow.text.encoders import UNCONDITIONAL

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
        tb = t.view(-1, 1, 1, 1).to(x.dtype)
        x = torch.where(keep, (1 - tb) * x_0 + tb * x_1, x)
        v = self.field(x, t, **conditions)
        return (1.0 - self.t_start) * torch.where(keep, x_1 - x_0, v)


@torch.no_grad()
def replacement_states(field, x_0: torch.Tensor, x_1: torch.Tensor, keep: torch.Tensor,
                       cond, uncond, latent_lengths: torch.Tensor, *, steps: int,
                       guidance: float, solver: str = "euler", strength: float = 1.0
                       ) -> torch.Tensor:
    """Integrate with the kept region replaced; (B, T', P, D) terminal states, kept = x_1.

    `steps` is the step count of a full run; strength < 1 runs ceil(steps * strength) of them
    from t = 1 - strength, starting at the source's interpolant there.
    """
    t_start = 1.0 - strength
    replaced = ReplacementField(field, x_0, x_1, keep, t_start)
    start = (1 - t_start) * x_0 + t_start * x_1
    states = sample_states(replaced, start, cond, uncond, latent_lengths,
                           steps=max(1, math.ceil(steps * strength - 1e-9)),
                           guidance=guidance, solver=solver)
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


# ---------------------------------------------------------------------------- the source
def source_features(motion: Motion, tokenizer) -> np.ndarray:
    """(T, D) raw features of `motion` (computed from its joints when it has none), checked
    against the tokenizer's skeleton and cropped to a multiple of 4 frames."""
    if not isinstance(motion, Motion):
        raise ValueError(f"the source must be a mogeflow Motion, got {type(motion).__name__}; "
                         "build one with Motion.from_features or Motion.from_joints")
    skel = tokenizer.skeleton
    if motion.skeleton != skel.name:
        raise ValueError(f"the source motion is on the {motion.skeleton!r} skeleton; this "
                         f"pipeline's tokenizer reads {skel.name!r}")
    if abs(motion.fps - skel.fps) > 1e-6:
        raise ValueError(f"the source motion runs at {motion.fps:g} fps; this pipeline works "
                         f"at {skel.fps:g} fps: resample it first")
    features = (motion.features if motion.features is not None
                else features_from_joints(motion.joints, skel.name))
    frames = len(features) // UNIT_FRAMES * UNIT_FRAMES
    if not MIN_FRAMES <= frames <= MAX_FRAMES:
        raise ValueError(f"the source motion has {len(features)} frames; editing needs "
                         f"{MIN_FRAMES}..{MAX_FRAMES} (the prior's lengths)")
    return np.asarray(features[:frames], dtype=np.float32)


def source_codes(pipeline, motion: Motion) -> np.ndarray:
    """(T', P) int64 codes of `motion` under the pipeline's frozen tokenizer."""
    features = source_features(motion, pipeline.tokenizer)
    return pipeline.tokenizer.encode(features[None])[0].cpu().numpy().astype(np.int64)


# ---------------------------------------------------------------------------- settings
def _settings(pipeline, steps, guidance, solver, terminal) -> dict:
    d = pipeline.defaults
    s = {"steps": d.steps if steps is None else steps,
         "guidance": d.guidance if guidance is None else guidance,
         "solver": d.solver if solver is None else solver,
         "terminal": d.terminal if terminal is None else terminal}
    check_solver(s["solver"], s["steps"])
    check_terminal(s["terminal"])
    g = s["guidance"]
    if isinstance(g, bool) or not isinstance(g, Real) or not math.isfinite(g) or g < 0:
        raise ValueError(f"guidance must be a finite number >= 0, got {g!r}")
    return s


def _check_common(prompt, seed, splice) -> None:
    if not isinstance(splice, bool):
        raise ValueError(f"splice must be True or False, got {splice!r}")
    if not isinstance(prompt, str):
        raise ValueError(f"prompt must be a string ('' = unconditional), got "
                         f"{type(prompt).__name__}")
    check_seed(seed)


def _check_strength(strength) -> float:
    if isinstance(strength, bool) or not isinstance(strength, Real) or \
            not 0 < strength <= 1:
        raise ValueError(f"strength must be a number in (0, 1] (1 = regenerate from noise), "
                         f"got {strength!r}")
    return float(strength)


# ---------------------------------------------------------------------------- editing
@torch.no_grad()
def _regenerate(pipeline, codes: torch.Tensor, keep: torch.Tensor, prompt: str, settings: dict,
                seed: int, strength: float) -> tuple[np.ndarray, np.ndarray]:
    """codes (T', P) (any value where not kept), keep (T', P) -> (features (4T', D), codes)."""
    dev = pipeline.device
    tok, space, field = pipeline.tokenizer, pipeline.space, pipeline.prior.field
    n, p = codes.shape
    codes, keep = codes[None].to(dev), keep[None].to(dev)
    held = codes.clamp_min(0)
    x_1 = space.endpoints(tok, held)
    cfg = field.config
    x_0 = seeded_noise(1, MAX_FRAMES // UNIT_FRAMES, cfg.num_groups, cfg.group_dim,
                       int(seed))[:, :n].to(dev)
    cond = pipeline.text_encoder.encode([prompt]).to(dev)
    uncond = pipeline.text_encoder.encode([UNCONDITIONAL]).to(dev)
    states = replacement_states(field, x_0, x_1, keep, cond, uncond,
                                torch.tensor([n], device=dev), steps=settings["steps"],
                                guidance=settings["guidance"], solver=settings["solver"],
                                strength=strength)
    end = terminal_codes(states, space, tok, settings["terminal"])
    # kept codes are the source's by construction; setting them guards against projection ties
    out = torch.where(keep, held, end.codes.to(dev))
    if settings["terminal"] == "nearest":
        decoder_input = out
    else:
        exact = tok.embed(held).to(end.decoder_input.dtype)
        decoder_input = torch.where(keep[..., None], exact, end.decoder_input)
    features = tok.decode(decoder_input)[0, :n * UNIT_FRAMES].float().cpu().numpy()
    return features, out[0].cpu().numpy().astype(np.int64)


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

def _motion(pipeline, features: np.ndarray, codes: np.ndarray, prompt: str, settings: dict,
            seed: int, edit: dict) -> Motion:
    skel = pipeline.tokenizer.skeleton
    return Motion.from_features(features, skeleton=skel.name, fps=float(skel.fps), text=prompt,
                                codes=codes, meta={"seed": int(seed), **settings, "edit": edit})


def edit(pipeline, motion: Motion, prompt: str, *, frames=None, seconds=None, groups=None,
         strength: float = 1.0, steps: int | None = None, guidance: float | None = None,
         solver: str | None = None, terminal: str | None = None, seed: int = 0,
         splice: bool = False) -> Motion:
    """Regenerate a time span and/or body-part groups of `motion`; keep the rest.

    Args:
        pipeline: a `MoGeFlowPipeline` (its frozen tokenizer, prior, text encoder, defaults).
        motion: the source `Motion` (features, or joints), at the pipeline's skeleton and fps.
        prompt: text for the whole edited motion ("" = unconditional), e.g. the source's
            caption with the new part ("a person walks forward while waving both hands").
        frames: (start, end) feature frames to regenerate, half-open; or seconds=(start, end).
            Neither: every frame. Widened to whole latent frames (4 frames).
        groups: group names to regenerate (`pipeline.tokenizer.group_names`), None = all.
        strength: in (0, 1]; 1 regenerates from noise, less starts from the source's path at
            t = 1 - strength (SDEdit).
        steps, guidance, solver, terminal: as in the pipeline call (defaults: its defaults).
        seed: the noise (the same as `pipeline(...)` draws for prompt 0 with this seed).
        splice: False decodes the edited codes as they are (kept body parts may move a little,
            since the decoder is shared); True takes every kept group's feature dims in kept
            frames from the source's own features (`splice_kept`): kept parts are exactly the
            source's, at the cost of a possible seam where kept and edited parts meet.

    Returns:
        The edited `Motion` (frames: the source's, cropped to a multiple of 4); its codes are
        the source's codes wherever kept, and `meta["edit"]` holds the region (frames, latent
        frames, groups, seam boundaries), strength and the source's text.
    """
    _check_common(prompt, seed, splice)
    strength = _check_strength(strength)
    settings = _settings(pipeline, steps, guidance, solver, terminal)
    features = source_features(motion, pipeline.tokenizer)
    total = len(motion.features) if motion.features is not None else motion.num_frames - 1
    span = span_in_frames(total, float(pipeline.tokenizer.skeleton.fps), frames, seconds)
    names = pipeline.tokenizer.group_names
    region = edit_region(len(features) // UNIT_FRAMES, names, span, groups)
    codes = pipeline.tokenizer.encode(features[None])[0].cpu()
    keep = ~region.mask()
    out_features, out_codes = _regenerate(pipeline, codes, keep, prompt, settings, int(seed),
                                          strength)
    if splice:
        out_features = splice_kept(out_features, features, keep, pipeline.tokenizer.groups)
    info = {**region.to_dict(), "kind": "regenerate", "strength": strength,
            "splice": bool(splice), "source_text": motion.text}
    return _motion(pipeline, out_features, out_codes, prompt, settings, seed, info)


def continue_motion(pipeline, motion: Motion, prompt: str, extra_seconds: float, *,
                    at: str = "end", steps: int | None = None, guidance: float | None = None,
                    solver: str | None = None, terminal: str | None = None,
                    seed: int = 0, splice: bool = False) -> Motion:
    """Extend `motion` by about `extra_seconds` (whole latent frames, rounded up) before
    (`at="start"`, a prefix) or after it (`at="end"`, a continuation), generating only the
    new frames; the source's frames are kept (all groups). The total must stay within the
    prior's 196 frames. `splice=True` keeps the source's own features in its frames (see
    `edit`). `meta["edit"]` records the new span and the seam."""
    _check_common(prompt, seed, splice)
    if at not in SIDES:
        raise ValueError(f"at must be one of {list(SIDES)}, got {at!r}")
    if isinstance(extra_seconds, bool) or not isinstance(extra_seconds, Real) or \
            not math.isfinite(extra_seconds) or extra_seconds <= 0:
        raise ValueError(f"extra_seconds must be a positive number of seconds, got "
                         f"{extra_seconds!r}")
    settings = _settings(pipeline, steps, guidance, solver, terminal)
    features = source_features(motion, pipeline.tokenizer)
    fps = float(pipeline.tokenizer.skeleton.fps)
    n = len(features) // UNIT_FRAMES
    extra = math.ceil(round(extra_seconds * fps, 6) / UNIT_FRAMES)
    room = MAX_FRAMES // UNIT_FRAMES - n
    if extra > room:
        raise ValueError(f"extending {len(features)} frames by {extra_seconds:g} s "
                         f"({extra * UNIT_FRAMES} frames) exceeds the prior's {MAX_FRAMES} "
                         f"frames; at most {room * UNIT_FRAMES / fps:g} s can be added")
    offset = extra if at == "start" else 0
    codes = torch.full((n + extra, pipeline.tokenizer.num_groups), -1, dtype=torch.long)
    codes[offset:offset + n] = pipeline.tokenizer.encode(features[None])[0].cpu()
    region = EditRegion(n + extra, (0, extra) if at == "start" else (n, n + extra),
                        tuple(pipeline.tokenizer.group_names),
                        tuple(range(pipeline.tokenizer.num_groups)),
                        pipeline.tokenizer.num_groups)
    keep = ~region.mask()
    out_features, out_codes = _regenerate(pipeline, codes, keep, prompt, settings, int(seed),
                                          1.0)
    if splice:
        # the new frames fade in from the source's edge frame, held
        lo, hi = offset * UNIT_FRAMES, (offset + n) * UNIT_FRAMES
        placed = np.pad(features, ((lo, len(out_features) - hi), (0, 0)), mode="edge")
        out_features = splice_kept(out_features, placed, keep, pipeline.tokenizer.groups)
    info = {**region.to_dict(), "kind": f"continue_{at}", "strength": 1.0,
            "splice": bool(splice),
            "source_frames": [offset * UNIT_FRAMES, (offset + n) * UNIT_FRAMES],
            "source_text": motion.text}
    return _motion(pipeline, out_features, out_codes, prompt, settings, seed, info)


# ---------------------------------------------------------------------------- seam quality
def _joints(m) -> np.ndarray:
    j = m.joints if isinstance(m, Motion) else np.asarray(m)
    if j.ndim != 3 or j.shape[-1] != 3:
        raise ValueError(f"expected a Motion or (T, J, 3) joints, got shape {j.shape}")
    return j.astype(np.float64)


def seam_spike(source, edited, boundary_frames, window: int = 1) -> np.ndarray:
    """Joint speed across each seam relative to the source's own frame-to-frame speed.

    The speed of a frame step is its largest joint displacement (m/frame). At a boundary b
    (the first frame after a seam) the edited motion's largest step among steps b - window ..
    b + window (step k goes from frame k-1 to k) is divided by the median step of the
    source. About 1: the seam moves like the source does; much more: a visible jump.

    Args:
        source, edited: Motions or (T, J, 3) joints (they may differ in length).
        boundary_frames: frames of `edited` where kept and edited regions meet, e.g.
            `edited.meta["edit"]["boundaries"]`.

    Returns:
        (len(boundary_frames),) ratios.
    """
    src, out = _joints(source), _joints(edited)
    ref = float(np.median(np.linalg.norm(np.diff(src, axis=0), axis=-1).max(-1)))
    if ref <= 0:
        raise ValueError("the source motion does not move (median frame step 0): a seam "
                         "spike relative to it is undefined")
    steps = np.linalg.norm(np.diff(out, axis=0), axis=-1).max(-1)   # step k-1 -> k at k-1
    ratios = []
    for b in boundary_frames:
        if not 0 < int(b) < len(out):
            raise ValueError(f"boundary frame {b} is outside the edited motion's 1.."
                             f"{len(out) - 1}")
        lo, hi = max(1, int(b) - window), min(len(out) - 1, int(b) + window)
        ratios.append(float(steps[lo - 1:hi].max()) / ref)
    return np.array(ratios)
