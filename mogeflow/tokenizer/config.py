"""Tokenizer and training configs, and the named presets (`tiny`, `cpu`, `paper`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from mogeflow.motion.skeleton import get_skeleton

TOKENIZER_KINDS = ("partvq", "rvq")


@dataclass
class TokenizerConfig:
    """Everything that defines a tokenizer's architecture (saved as config.json).

    Attributes:
        kind: "partvq" (one encoder + codebook per joint group, shared decoder) or "rvq"
            (one whole-body encoder, `num_layers` residual codebooks).
        width: channels of the conv encoders/decoder.
        code_dim: d, the dimension of every codebook entry.
        num_codes: K entries per codebook.
        stages: x2 downsampling stages (2 -> T/4 latent steps).
        depth, dilation_growth: the dilated residual stack of each stage.
        num_layers: residual codebooks of the "rvq" kind (ignored by "partvq").
        ema_decay, dead_threshold: codebook EMA decay; entries whose EMA count falls below
            the threshold are reset to batch vectors.
    """

    kind: str = "partvq"
    skeleton: str = "humanml3d"
    feature_dim: int = 263
    width: int = 512
    code_dim: int = 128
    num_codes: int = 128
    stages: int = 2
    depth: int = 3
    dilation_growth: int = 3
    num_layers: int = 6
    ema_decay: float = 0.99
    dead_threshold: float = 1.0

    def __post_init__(self):
        if self.kind not in TOKENIZER_KINDS:
            raise ValueError(f"tokenizer kind must be one of {TOKENIZER_KINDS}, got {self.kind!r}")

    @property
    def downsample(self) -> int:
        return 2 ** self.stages


@dataclass
class TrainConfig:
    """A tokenizer training run (stored in every checkpoint).

    Loss: smooth-L1(recon, x) + ric_weight * smooth-L1 on the ric dims + commitment *
    commitment loss (the reference's), plus temporal_weight * smooth-L1 between the frame-to-
    frame differences of recon and x (0 = off, the reference; a departure that penalises the
    decoder's frame-rate jitter, which per-frame losses barely see). AdamW(betas) with linear
    warm-up, then `schedule`.
    """

    tokenizer: TokenizerConfig = field(default_factory=TokenizerConfig)
    partition: str = "data"
    num_groups: int = 6
    steps: int = 1000
    batch_size: int = 256
    window: int = 64
    lr: float = 2e-4
    betas: tuple[float, float] = (0.9, 0.99)
    weight_decay: float = 0.0
    warmup_steps: int = 100
    schedule: str = "cosine"
    min_lr_ratio: float = 0.1
    grad_clip: float = 1.0
    commitment: float = 0.02
    ric_weight: float = 0.5
    temporal_weight: float = 0.0
    val_every: int = 200
    val_batches: int = 4
    checkpoint_every: int = 200
    seed: int = 0

    def __post_init__(self):
        for name in ("ric_weight", "commitment", "temporal_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


_PRESETS = {
    "tiny": dict(tokenizer=dict(width=16, code_dim=8, num_codes=32, depth=1),
                 steps=20, batch_size=8, window=32, lr=1e-3, warmup_steps=2, val_every=10,
                 val_batches=1, checkpoint_every=10),
    "cpu": dict(tokenizer=dict(width=64, code_dim=32, num_codes=128, depth=2),
                steps=2000, batch_size=64, window=64, lr=1e-3, warmup_steps=100,
                val_every=500, val_batches=4, checkpoint_every=500),
    "paper": dict(tokenizer=dict(width=512, code_dim=128, num_codes=128, depth=3),
                  steps=100_000, batch_size=256, window=64, lr=2e-4, warmup_steps=1000,
                  val_every=2000, val_batches=16, checkpoint_every=2000),
}

PRESETS = tuple(_PRESETS)


def train_preset(name: str, **overrides) -> TrainConfig:
    """A `TrainConfig` preset; `overrides` replace top-level fields, `kind` the model's, and
    `skeleton` ("humanml3d", "kit" or a Skeleton) the model's skeleton and feature width."""
    if name not in _PRESETS:
        raise ValueError(f"unknown tokenizer preset {name!r}; choose from {list(PRESETS)}")
    spec = dict(_PRESETS[name])
    model = dict(spec.pop("tokenizer"))
    if "kind" in overrides:
        model["kind"] = overrides.pop("kind")
    if "skeleton" in overrides:
        skeleton = get_skeleton(overrides.pop("skeleton"))
        model.update(skeleton=skeleton.name, feature_dim=skeleton.feature_dim)
    if "tokenizer" in overrides:
        model.update(dataclasses.asdict(overrides.pop("tokenizer")))
    return TrainConfig(tokenizer=TokenizerConfig(**model), **{**spec, **overrides})
