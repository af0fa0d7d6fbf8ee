"""Frozen text encoders for the prior: token states, masks and pooled sentence vectors.

`build_text_encoder(TextEncoderConfig(kind="minilm"))` is the default (the offline
all-MiniLM-L6-v2 package); `kind="clip"` with `clip_path=` uses local CLIP weights.
The empty caption "" is the unconditional input for classifier-free guidance.
"""

from mogeflow.text.cache import CaptionEmbeddingCache
from mogeflow.text.encoders import (
    UNCONDITIONAL,
    CLIPTextEncoder,
    MiniLMTextEncoder,
    TextEmbedding,
    TextEncoder,
    TextEncoderConfig,
    build_text_encoder,
)

__all__ = [
    "UNCONDITIONAL",
    "CLIPTextEncoder",
    "CaptionEmbeddingCache",
    "MiniLMTextEncoder",
    "TextEmbedding",
    "TextEncoder",
    "TextEncoderConfig",
    "build_text_encoder",
]
