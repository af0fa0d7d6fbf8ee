"""The categorical prior's network: a masked transformer over per-frame group code indices.

Axis legend: B batch, T latent frames (motion frames / 4), P joint groups, K codebook entries,
H hidden size, L text tokens, C text state size.

One token per latent frame, as in the flow prior; the token is the SUM of P per-group index
embeddings (each group has K + 1 ids: its K codes and [MASK] = K). The transformer body is the
flow prior's own `FlowBlock` (rotary self-attention over frames, cross-attention to the text
tokens, MLP, each AdaLN-Zero) at the flow preset's size; the AdaLN conditioning vector is a
projection of the pooled text (there is no flow time), plus the clip's length with
`clip_length`. P classification heads give logits over each group's K codes.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from mogeflow.flow.model import (
    PRESETS,
    ClipLength,
    ClipPosition,
    FlowBlock,
    FlowFieldConfig,
    modulate,
    rotary_angles,
)

# the flow field's settings this transformer's body shares with it
BODY_FIELDS = ("hidden", "depth", "heads", "mlp_ratio", "dropout", "clip_position",
               "clip_length")


@dataclass
class MaskedTransformerConfig:
    """Architecture of the masked transformer (saved as JSON beside the weights).

    Attributes:
        num_groups: P, joint groups of the tokenizer.
        num_codes: K, entries per group codebook ([MASK] is id K).
        hidden, depth, heads, mlp_ratio: the transformer body (as the flow prior's preset).
        text_dim: C, size of the text token states; pooled_dim: the pooled text vector.
        dropout: the body's residual-branch dropout in training (`FlowFieldConfig.dropout`).
        clip_position: each frame token also reads how far into its clip it is
            (`FlowFieldConfig.clip_position`, the same `ClipPosition`).
        clip_length: the conditioning vector also reads the clip's number of valid latent
            frames (`FlowFieldConfig.clip_length`, the same `ClipLength`).
    """

    num_groups: int = 6
    num_codes: int = 128
    hidden: int = 768
    depth: int = 12
    heads: int = 12
    mlp_ratio: float = 4.0
    text_dim: int = 384
    pooled_dim: int = 384
    dropout: float = 0.0
    clip_position: bool = False
    clip_length: bool = False

    def __post_init__(self) -> None:
        self.body()  # the flow config validates hidden / heads

    @property
    def mask_id(self) -> int:
        return self.num_codes

    def body(self) -> FlowFieldConfig:
        """The flow field config whose blocks this transformer reuses."""
        return FlowFieldConfig(num_groups=self.num_groups, hidden=self.hidden, depth=self.depth,
                               heads=self.heads, mlp_ratio=self.mlp_ratio,
                               text_dim=self.text_dim, pooled_dim=self.pooled_dim,
                               dropout=self.dropout, clip_position=self.clip_position,
                               clip_length=self.clip_length)

    @classmethod
    def for_flow_preset(cls, preset: str, *, num_groups: int, num_codes: int, text_dim: int,
                        pooled_dim: int) -> MaskedTransformerConfig:
        """The body size of flow preset `preset` ("tiny", "cpu", "S", ...)."""
        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
        body = {k: v for k, v in PRESETS[preset].items() if k in BODY_FIELDS}
        return cls(num_groups=num_groups, num_codes=num_codes, text_dim=text_dim,
                   pooled_dim=pooled_dim, **body)

    @classmethod
    def for_field(cls, field: FlowFieldConfig, **overrides) -> MaskedTransformerConfig:
        """The body, sizes and text dims of flow field config `field`; `overrides` win."""
        own = {f: getattr(field, f) for f in ("num_groups", "num_codes", "text_dim",
                                              "pooled_dim", *BODY_FIELDS)}
        return cls(**{**own, **overrides})


class MaskedCodeTransformer(nn.Module):
    """`model(codes, **conditions) -> logits`: codes (B, T, P) with [MASK] ids -> (B, T, P, K)."""

    def __init__(self, config: MaskedTransformerConfig) -> None:
        super().__init__()
        self.config = config
        c, h = config, config.hidden
        body = config.body()
        self.code_in = nn.ModuleList(nn.Embedding(c.num_codes + 1, h)
                                     for _ in range(c.num_groups))
        if c.clip_position:
            self.clip_position = ClipPosition(h)
        if c.clip_length:
            self.clip_length = ClipLength(h)
        self.pooled_in = nn.Sequential(nn.Linear(c.pooled_dim, h), nn.SiLU(), nn.Linear(h, h))
        self.text_in = nn.Sequential(nn.LayerNorm(c.text_dim), nn.Linear(c.text_dim, h))
        self.blocks = nn.ModuleList(FlowBlock(body) for _ in range(c.depth))
        self.norm_out = nn.LayerNorm(h, elementwise_affine=False, eps=1e-6)
        self.modulation_out = nn.Sequential(nn.SiLU(), nn.Linear(h, 2 * h))
        self.group_out = nn.ModuleList(nn.Linear(h, c.num_codes) for _ in range(c.num_groups))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Xavier linears, small embeddings; AdaLN-Zero gates and output heads start at zero
        (every block the identity, uniform logits), and so do the clip-position and clip-length
        projections."""
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.Embedding):
                nn.init.normal_(m.weight, std=0.02)
        zeroed = [b.modulation[-1] for b in self.blocks] + [self.modulation_out[-1],
                                                           *self.group_out]
        zeroed += [self.clip_position.project] if self.config.clip_position else []
        zeroed += [self.clip_length.project] if self.config.clip_length else []
        for m in zeroed:
            nn.init.zeros_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)

    def forward(self, codes: torch.Tensor, *, text_tokens: torch.Tensor,
                text_mask: torch.Tensor, text_pooled: torch.Tensor,
                frame_mask: torch.Tensor | None = None) -> torch.Tensor:
        """Logits of every (frame, group) token.

        Args:
            codes: (B, T, P) long, values 0..K (K = [MASK]); padded frames may hold any id.
            text_tokens: (B, L, C); text_mask: (B, L) bool, True = real token.
            text_pooled: (B, C_pooled).
            frame_mask: (B, T) bool, True = valid latent frame (None = all valid).

        Returns:
            (B, T, P, K) logits; padded frames never influence valid ones.
        """
        b, n, p = codes.shape
        c = self.config
        if p != c.num_groups:
            raise ValueError(f"codes must be (B, T, {c.num_groups}), got {tuple(codes.shape)}")
        if codes.numel() and (int(codes.min()) < 0 or int(codes.max()) > c.mask_id):
            raise ValueError(f"codes must lie in 0..{c.mask_id} ({c.mask_id} = [MASK]), got "
                             f"{int(codes.min())}..{int(codes.max())}")
        if frame_mask is None:
            frame_mask = torch.ones(b, n, dtype=torch.bool, device=codes.device)
        text_mask = text_mask.bool()
        if not bool(text_mask.any(1).all()):
            raise ValueError("every text_mask row needs at least one real token (encode '' "
                             "for the unconditional input)")
        h = sum(embed(codes[..., g]) for g, embed in enumerate(self.code_in))
        if c.clip_position:
            h = h + self.clip_position(frame_mask)
        h = h * frame_mask[..., None]
        cond = self.pooled_in(text_pooled)
        if c.clip_length:
            cond = cond + self.clip_length(frame_mask)
        text = self.text_in(text_tokens)
        rope = rotary_angles(n, c.hidden // c.heads, codes.device)
        frame_keys = frame_mask[:, None, None, :]
        text_keys = text_mask[:, None, None, :]
        for block in self.blocks:
            h = block(h, cond, rope, frame_keys, text, text_keys)
        shift, scale = self.modulation_out(cond).chunk(2, dim=-1)
        h = modulate(self.norm_out(h), shift, scale)
        return torch.stack([head(h) for head in self.group_out], dim=2)
