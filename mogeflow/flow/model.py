"""The vector field v_theta(x_t, t, text): a transformer over structured motion-code frames.

Axis legend: B batch, T latent frames (motion frames / 4), P joint groups, D group code dim,
H hidden size, L text tokens, C text state size.

One token per latent frame. Each group's D-dim embedding gets its own LayerNorm + linear
projection to H/P, and the P projections are concatenated to the hidden size. A sinusoidal
flow-time embedding through an MLP, plus a projection of the pooled text vector, is the
conditioning vector that drives AdaLN-Zero modulation in every block. Rotary position
embeddings on the frame index enter self-attention; with `clip_position` each frame token also
reads where in its clip it is (its index as a fraction of the clip's valid frames), and with
`clip_length` the conditioning vector also carries how many latent frames the clip has.
Per-group output heads map back to D.

Text tokens enter through CROSS-attention (frames query, text tokens are keys/values), not the
reference's joint attention. Why: the text states come from a frozen encoder that already
contextualised them, so giving them their own per-layer stream (joint attention's text MLP and
modulation) adds parameters and compute without new information; cross-attention costs
O(T*L) per layer instead of O((T+L)^2), projects the text once, and keeps the two padding masks
apart (frame mask on self-attention keys, text mask on cross-attention keys). On 2 CPU cores
with T <= 49 and L <= 64 that is most of the sampling budget.

Output heads, selectable (`velocity_head`):
- `linear` (the paper): per-group linear heads regress the velocity directly.
- `codebook`: per-group heads give logits over that group's K codebook entries; their softmax
  mixes the (normalised) frozen codebook into an estimate x1_hat of the endpoint, and the
  velocity is the rectified path's (x1_hat - x_t) / (1 - t). The loss is unchanged (velocity
  MSE, flow only, no categorical loss); what changes is that the field can only point at the
  convex hull of real codes, and the Bayes-optimal velocity of the path (the posterior mean of
  the code embedding) is exactly of this form. 1 - t is clamped at `min_remaining_time` so the
  division stays bounded near t = 1.

AdaLN-Zero: every block's gates, the final modulation and the output heads start at zero, so
at initialisation every block is the identity on its input and the linear head's velocity is
zero (the codebook head's starts as the pull towards the codebook mean).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import torch
import torch.nn.functional as F
from torch import nn

from mogeflow.flow.path import RectifiedPath

VELOCITY_HEADS = ("linear", "codebook")


@dataclass
class FlowFieldConfig:
    """Architecture of the vector field (saved as JSON beside the weights).

    Attributes:
        num_groups: P, joint groups of the tokenizer.
        group_dim: D, code dimension of each group.
        hidden: H, transformer width; must divide by num_groups and give an even head size.
        depth: number of transformer blocks.
        heads: attention heads.
        mlp_ratio: MLP width / H.
        text_dim: C, size of the text token states.
        pooled_dim: size of the pooled text vector.
        time_freq_dim: size of the sinusoidal flow-time features.
        velocity_head: "linear" (the paper's regression head) or "codebook" (velocity through
            a softmax mixture of the frozen codebook entries; see the module docstring).
        num_codes: K, entries per codebook (read by the codebook head only).
        min_remaining_time: the codebook head's floor on 1 - t.
        self_condition: the field also reads an earlier estimate of the endpoint x_1
            (`self_cond`, B, T, P, D; zeros = none), through per-group projections added to
            the input ones (self-conditioning, Chen et al. 2022, "Analog Bits"). Training
            feeds it half the time; the sampler feeds the previous evaluation's estimate.
        dropout: probability of zeroing each residual branch's output (self-attention,
            cross-attention, MLP) in training; 0 = none (the paper's field has none).
        clip_position: each frame token also reads its index as a fraction of the clip's
            valid frames, i / (n - 1) (`ClipPosition`, added to the frame tokens). Rotary
            embeddings give only the offsets between frames, so without it no frame knows how
            far into its clip it is, which a caption's counts and distances ("jumps three
            times", "walks forward a few steps") spread over. Not in the paper's field.
        clip_length: the conditioning vector also reads the clip's number of valid latent
            frames n (`ClipLength`, added to the flow-time and pooled-text conditioning).
            Neither rotary offsets nor the fraction i / (n - 1) say how long the clip is, so
            without it a frame cannot tell three punches in 2 s from three in 9 s. Not in the
            paper's field.
    """

    num_groups: int = 6
    group_dim: int = 128
    hidden: int = 768
    depth: int = 12
    heads: int = 12
    mlp_ratio: float = 4.0
    text_dim: int = 384
    pooled_dim: int = 384
    time_freq_dim: int = 256
    velocity_head: str = "linear"
    num_codes: int = 128
    min_remaining_time: float = 0.05
    self_condition: bool = False
    dropout: float = 0.0
    clip_position: bool = False
    clip_length: bool = False

    def __post_init__(self) -> None:
        for name in ("self_condition", "clip_position", "clip_length"):
            # a notebook parameter or JSON string such as "no" would otherwise read as True
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if self.velocity_head not in VELOCITY_HEADS:
            raise ValueError(f"unknown velocity_head {self.velocity_head!r}; choose one of "
                             f"{list(VELOCITY_HEADS)}")
        if not 0 < self.min_remaining_time <= 1:
            raise ValueError(f"min_remaining_time must be in (0, 1], got "
                             f"{self.min_remaining_time}")
        if self.hidden % self.num_groups:
            raise ValueError(f"hidden={self.hidden} must be divisible by num_groups="
                             f"{self.num_groups} (each group projects to hidden/num_groups)")
        if self.hidden % self.heads or (self.hidden // self.heads) % 2:
            raise ValueError(f"hidden={self.hidden} / heads={self.heads} must be an even "
                             "integer (rotary embeddings rotate pairs of dims)")


PRESETS: dict[str, dict] = {
    "tiny": dict(hidden=48, depth=2, heads=2, mlp_ratio=2.0, time_freq_dim=32,
                 velocity_head="codebook"),
    "cpu": dict(hidden=144, depth=4, heads=4, mlp_ratio=4.0, time_freq_dim=64,
                velocity_head="codebook", clip_position=True),
    "S": dict(hidden=756, depth=12, heads=14),
    "B": dict(hidden=1008, depth=12, heads=12),
    "M": dict(hidden=1152, depth=14, heads=16),
    "L": dict(hidden=1296, depth=16, heads=18),
}
"""Named sizes. S/B/M/L match the paper's 173M/308M/480M/690M parameters (within 5%, counted
with P=6, D=128 and the 384-d MiniLM text states) and keep its linear head; `cpu` trains on 2
cores; `tiny` is for tests. The small presets use the codebook head: on the small corpus with
the cpu PartVQ and the same 3000-step budget it reached R@3 0.93 against the linear head's 0.78
(bench/results/flow_quality*.md). At D = K = 128 both heads have the same parameter count.
`cpu` also gives each frame its position in the clip (`clip_position`, not in the paper's
field): at 3000 steps on the shipped PartVQ, guidance 2, FID 0.302 against 0.382 without it
(paired -0.081 +- 0.012 over 10 repeats, bench/results/flow_recipe_3000_clip_position.md); the
paper's S/B/M/L keep the paper's field."""


def preset_config(name: str, **overrides) -> FlowFieldConfig:
    """The `FlowFieldConfig` of preset `name` ("tiny", "cpu", "S", "B", "M", "L")."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return replace(FlowFieldConfig(**PRESETS[name]), **overrides)


def timestep_features(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """Sinusoidal features (B, dim) of flow times t (B,) in [0, 1] (scaled by 1000 first)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=t.device) / half)
    angles = 1000.0 * t.float()[:, None] * freqs[None]
    return torch.cat([torch.cos(angles), torch.sin(angles)], dim=-1)


def clip_position_features(frame_mask: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal features (B, T, dim) of each frame's index as a fraction of its clip's
    valid frames, i / (n - 1), from frame_mask (B, T) (True = valid; 0 for a one-frame clip,
    above 1 at padded frames, which the field masks)."""
    b, n = frame_mask.shape
    valid = frame_mask.sum(1, keepdim=True).clamp(min=2) - 1
    fraction = torch.arange(n, device=frame_mask.device)[None].float() / valid
    return timestep_features(fraction.flatten(), dim).view(b, n, dim)


class ClipFeatures(nn.Module):
    """A sinusoidal description of each clip (`describe`, from the frame mask) as an addition
    to the hidden states, through a linear that starts at zero, so a model starts as the one
    without it. The flow field and the categorical prior's transformer share the subclasses,
    so the two read the same features."""

    features = 64
    describe: Callable[[torch.Tensor, int], torch.Tensor]  # (frame_mask, dim), per subclass

    def __init__(self, hidden: int) -> None:
        super().__init__()
        self.project = nn.Linear(self.features, hidden, bias=False)
        nn.init.zeros_(self.project.weight)

    def forward(self, frame_mask: torch.Tensor) -> torch.Tensor:
        """frame_mask (B, T) bool, True = valid -> the description projected to H."""
        features = self.describe(frame_mask, self.features)
        return self.project(features.to(self.project.weight.dtype))


class ClipPosition(ClipFeatures):
    """Each frame's index as a fraction of its clip's valid frames, (B, T, H), added to the
    frame tokens."""

    describe = staticmethod(clip_position_features)


def clip_length_features(frame_mask: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal features (B, dim) of each clip's number of valid latent frames n, from
    frame_mask (B, T) (True = valid): n read as a position index, frequencies 1 to 1e-4."""
    return timestep_features(frame_mask.sum(1).float() / 1000.0, dim)


class ClipLength(ClipFeatures):
    """Each clip's number of valid latent frames, (B, H), added to the conditioning vector."""

    describe = staticmethod(clip_length_features)


def rotary_angles(num_frames: int, head_dim: int, device: torch.device,
                  base: float = 10000.0) -> tuple[torch.Tensor, torch.Tensor]:
    """cos, sin (T, head_dim/2) for frame indices 0..T-1."""
    inv = 1.0 / base ** (torch.arange(0, head_dim, 2, device=device).float() / head_dim)
    angles = torch.arange(num_frames, device=device).float()[:, None] * inv[None]
    return angles.cos(), angles.sin()


def apply_rotary(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Rotate pairs (even, odd) of the last axis of x (B, heads, T, head_dim)."""
    x1, x2 = x[..., 0::2], x[..., 1::2]
    out = torch.stack([x1 * cos - x2 * sin, x1 * sin + x2 * cos], dim=-1)
    return out.flatten(-2).type_as(x)


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """AdaLN: x (B, T, H) scaled and shifted per sample by (B, H) vectors."""
    return x * (1 + scale[:, None]) + shift[:, None]


class FlowBlock(nn.Module):
    """Self-attention (rotary, frame mask) -> cross-attention to text -> MLP, each AdaLN-Zero,
    each branch's output dropped out with p = config.dropout in training."""

    def __init__(self, config: FlowFieldConfig) -> None:
        super().__init__()
        h = config.hidden
        self.heads = config.heads
        self.norm_self = nn.LayerNorm(h, elementwise_affine=False, eps=1e-6)
        self.qkv = nn.Linear(h, 3 * h)
        self.out_self = nn.Linear(h, h)
        self.norm_cross = nn.LayerNorm(h, elementwise_affine=False, eps=1e-6)
        self.q_cross = nn.Linear(h, h)
        self.kv_cross = nn.Linear(h, 2 * h)
        self.out_cross = nn.Linear(h, h)
        self.norm_mlp = nn.LayerNorm(h, elementwise_affine=False, eps=1e-6)
        width = int(h * config.mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(h, width), nn.GELU(approximate="tanh"),
                                 nn.Linear(width, h))
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(h, 9 * h))
        self.drop = nn.Dropout(config.dropout)

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        b, n, _ = x.shape
        return x.view(b, n, self.heads, -1).transpose(1, 2)

    def _merge(self, x: torch.Tensor) -> torch.Tensor:
        b, _, n, _ = x.shape
        return x.transpose(1, 2).reshape(b, n, -1)

    def forward(self, x: torch.Tensor, cond: torch.Tensor, rope: tuple[torch.Tensor, torch.Tensor],
                frame_keys: torch.Tensor, text: torch.Tensor, text_keys: torch.Tensor
                ) -> torch.Tensor:
        """x (B, T, H), cond (B, H), text (B, L, H); *_keys (B, 1, 1, T|L) bool attend-masks."""
        (sh_s, sc_s, g_s, sh_c, sc_c, g_c, sh_m, sc_m, g_m) = self.modulation(cond).chunk(9, -1)

        q, k, v = self.qkv(modulate(self.norm_self(x), sh_s, sc_s)).chunk(3, dim=-1)
        q, k, v = self._split(q), self._split(k), self._split(v)
        q, k = apply_rotary(q, *rope), apply_rotary(k, *rope)
        a = F.scaled_dot_product_attention(q, k, v, attn_mask=frame_keys)
        x = x + g_s[:, None] * self.drop(self.out_self(self._merge(a)))

        q = self._split(self.q_cross(modulate(self.norm_cross(x), sh_c, sc_c)))
        k, v = self.kv_cross(text).chunk(2, dim=-1)
        a = F.scaled_dot_product_attention(q, self._split(k), self._split(v), attn_mask=text_keys)
        x = x + g_c[:, None] * self.drop(self.out_cross(self._merge(a)))

        return x + g_m[:, None] * self.drop(self.mlp(modulate(self.norm_mlp(x), sh_m, sc_m)))


class FlowField(nn.Module):
    """v_theta: `model(x, t, **conditions) -> velocity`, with x and velocity (B, T, P, D).

    Args:
        config: the architecture.
        codebooks: (P, K, D) codebook entries in the flow's normalised space
            (`CodeSpace.flow_codebooks`), needed to train a `codebook` head; when loading saved
            weights leave it None (the buffer comes with the state dict).
    """

    def __init__(self, config: FlowFieldConfig, codebooks: torch.Tensor | None = None) -> None:
        super().__init__()
        self.config = config
        c, h = config, config.hidden
        self.group_in = nn.ModuleList(
            nn.Sequential(nn.LayerNorm(c.group_dim), nn.Linear(c.group_dim, h // c.num_groups))
            for _ in range(c.num_groups))
        if c.self_condition:
            self.self_cond_in = nn.ModuleList(
                nn.Linear(c.group_dim, h // c.num_groups, bias=False)
                for _ in range(c.num_groups))
        if c.clip_position:
            self.clip_position = ClipPosition(h)
        if c.clip_length:
            self.clip_length = ClipLength(h)
        self.time_mlp = nn.Sequential(nn.Linear(c.time_freq_dim, h), nn.SiLU(), nn.Linear(h, h))
        self.pooled_in = nn.Linear(c.pooled_dim, h)
        self.text_in = nn.Sequential(nn.LayerNorm(c.text_dim), nn.Linear(c.text_dim, h))
        self.blocks = nn.ModuleList(FlowBlock(c) for _ in range(c.depth))
        self.norm_out = nn.LayerNorm(h, elementwise_affine=False, eps=1e-6)
        self.modulation_out = nn.Sequential(nn.SiLU(), nn.Linear(h, 2 * h))
        out = c.num_codes if c.velocity_head == "codebook" else c.group_dim
        self.group_out = nn.ModuleList(nn.Linear(h, out) for _ in range(c.num_groups))
        if c.velocity_head == "codebook":
            shape = (c.num_groups, c.num_codes, c.group_dim)
            if codebooks is not None and tuple(codebooks.shape) != shape:
                raise ValueError(f"codebooks must be (P, K, D) = {shape}, got "
                                 f"{tuple(codebooks.shape)}")
            self.register_buffer("codebooks", torch.zeros(shape) if codebooks is None
                                 else codebooks.detach().float().clone())
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Xavier linears; AdaLN-Zero: modulations and output heads start at zero, and so do
        the self-conditioning, clip-position and clip-length projections (the field starts as
        one without them)."""
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        zeroed = [b.modulation[-1] for b in self.blocks]
        zeroed += [self.modulation_out[-1], *self.group_out]
        zeroed += list(self.self_cond_in) if self.config.self_condition else []
        zeroed += [self.clip_position.project] if self.config.clip_position else []
        zeroed += [self.clip_length.project] if self.config.clip_length else []
        for m in zeroed:
            nn.init.zeros_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor, t: torch.Tensor | float, *, text_tokens: torch.Tensor,
                text_mask: torch.Tensor, text_pooled: torch.Tensor,
                frame_mask: torch.Tensor | None = None,
                self_cond: torch.Tensor | None = None,
                head_temperature: float = 1.0) -> torch.Tensor:
        """Velocity (B, T, P, D) at state x and flow time t (see `velocity_and_logits`)."""
        return self.velocity_and_logits(x, t, text_tokens=text_tokens, text_mask=text_mask,
                                        text_pooled=text_pooled, frame_mask=frame_mask,
                                        self_cond=self_cond,
                                        head_temperature=head_temperature)[0]

    def velocity_and_logits(self, x: torch.Tensor, t: torch.Tensor | float, *,
                            text_tokens: torch.Tensor, text_mask: torch.Tensor,
                            text_pooled: torch.Tensor, frame_mask: torch.Tensor | None = None,
                            self_cond: torch.Tensor | None = None,
                            head_temperature: float = 1.0
                            ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Velocity at state x and flow time t, and the codebook head's code logits.

        Args:
            x: (B, T, P, D) state on the path (normalised code space).
            t: (B,) or scalar flow time in [0, 1].
            text_tokens: (B, L, C) text token states; text_mask: (B, L) bool, True = real.
            text_pooled: (B, C_pooled) sentence vector.
            frame_mask: (B, T) bool, True = valid latent frame (None = all valid).
            self_cond: (B, T, P, D) earlier endpoint estimate, for a `self_condition` field
                only (None = zeros, i.e. no estimate yet).
            head_temperature: the codebook head's softmax temperature (> 0) in the endpoint
                estimate: below 1 the estimate leans to the likeliest codes, above 1 towards
                the codebook mean. A sampling setting: training and the returned logits use 1.
                The linear head has none (only 1 is accepted).

        Returns:
            (B, T, P, D) velocity, zero at padded frames, which never influence valid ones;
            (B, T, P, K) logits over each group's codebook entries (None for the linear head).
        """
        b, n, p, d = x.shape
        if not head_temperature > 0:
            raise ValueError(f"head_temperature must be > 0, got {head_temperature}")
        if head_temperature != 1.0 and self.config.velocity_head != "codebook":
            raise ValueError(f"head_temperature={head_temperature} needs the codebook head; this "
                             f"field's velocity_head is {self.config.velocity_head!r}")
        if (p, d) != (self.config.num_groups, self.config.group_dim):
            raise ValueError(f"x must be (B, T, {self.config.num_groups}, "
                             f"{self.config.group_dim}), got {tuple(x.shape)}")
        t = torch.as_tensor(t, dtype=x.dtype, device=x.device).expand(b)
        if frame_mask is None:
            frame_mask = torch.ones(b, n, dtype=torch.bool, device=x.device)
        text_mask = text_mask.bool()
        if not bool(text_mask.any(1).all()):
            raise ValueError("every text_mask row needs at least one real token (encode '' "
                             "for the unconditional input)")

        h = per_group(self.group_in, x)
        if self_cond is not None and not self.config.self_condition:
            raise ValueError("self_cond was given but this field was built without "
                             "self_condition (FlowFieldConfig.self_condition=False)")
        if self.config.self_condition:
            # zeros when there is no estimate yet, so the projection is in every graph (DDP)
            sc = torch.zeros_like(x) if self_cond is None else self_cond
            if sc.shape != x.shape:
                raise ValueError(f"self_cond must have x's shape {tuple(x.shape)}, got "
                                 f"{tuple(sc.shape)}")
            h = h + per_group(self.self_cond_in, sc)
        if self.config.clip_position:
            h = h + self.clip_position(frame_mask).to(x.dtype)
        h = h * frame_mask[..., None]
        cond = self.time_mlp(timestep_features(t, self.config.time_freq_dim).to(x.dtype))
        cond = cond + self.pooled_in(text_pooled)
        if self.config.clip_length:
            cond = cond + self.clip_length(frame_mask).to(x.dtype)
        text = self.text_in(text_tokens)
        rope = rotary_angles(n, self.config.hidden // self.config.heads, x.device)
        frame_keys = frame_mask[:, None, None, :]
        text_keys = text_mask[:, None, None, :]
        for block in self.blocks:
            h = block(h, cond, rope, frame_keys, text, text_keys)

        shift, scale = self.modulation_out(cond).chunk(2, dim=-1)
        h = modulate(self.norm_out(h), shift, scale)
        out = torch.stack([head(h) for head in self.group_out], dim=2)
        if self.config.velocity_head == "linear":
            return out * frame_mask[..., None, None], None
        weights = (out if head_temperature == 1.0 else out / head_temperature).softmax(-1)
        x1_hat = torch.einsum("btpk,pkd->btpd", weights, self.codebooks.to(out.dtype))
        velocity = RectifiedPath.velocity_toward(x1_hat, x, t, self.config.min_remaining_time)
        return velocity * frame_mask[..., None, None], out


def per_group(projections: nn.ModuleList, x: torch.Tensor) -> torch.Tensor:
    """Group g of x (B, T, P, D) through projections[g], concatenated: (B, T, H)."""
    return torch.cat([proj(x[:, :, g]) for g, proj in enumerate(projections)], dim=-1)


def count_parameters(module: nn.Module) -> int:
    """Parameters of a module (all of the field's are trained; works on the meta device, where
    nothing is allocated)."""
    return sum(p.numel() for p in module.parameters())
