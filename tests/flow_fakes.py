"""A stand-in frozen tokenizer with the FrozenTokenizer interface, for the flow tests.

Random codebooks with non-zero mean and non-unit spread (so normalisation matters) and a fixed
linear decoder; realistic shapes: P=6 groups, K=128 codes, D=32 dims, x4 downsampling.
"""

from __future__ import annotations

import numpy as np
import torch

from mogeflow.fingerprint import fingerprint_arrays
from mogeflow.flow.code_captions import CodeCaptionSet
from mogeflow.motion.skeleton import HUMANML3D
from mogeflow.text.encoders import TextEmbedding, TextEncoder, TextEncoderConfig


class FakeTokenizer:
    num_groups, num_codes, code_dim, downsample, feature_dim = 6, 128, 32, 4, 263
    skeleton = HUMANML3D

    def __init__(self, seed: int = 0):
        g = torch.Generator().manual_seed(seed)
        p, k, d = self.num_groups, self.num_codes, self.code_dim
        # two halves of each codebook sit on either side of a random direction: the codes
        # 0..63 and 64..127 are far apart, as motion codebooks' geometry makes kinds of motion
        side = torch.where(torch.arange(k) < k // 2, -1.0, 1.0)[None, :, None]
        direction = torch.nn.functional.normalize(torch.randn(p, 1, d, generator=g), dim=-1)
        self.codebooks = (2.0 * torch.randn(p, k, d, generator=g) + 8.0 * side * direction
                          + 5.0 * torch.randn(p, 1, d, generator=g))
        self.decoder = torch.randn(p * d, self.downsample * self.feature_dim, generator=g) / 40
        self.fingerprint = fingerprint_arrays({"codebooks": self.codebooks.numpy(),
                                               "decoder": self.decoder.numpy()})

    def codebook(self, p: int) -> torch.Tensor:
        return self.codebooks[p]

    def embed(self, codes: torch.Tensor) -> torch.Tensor:
        cb = self.codebooks.to(codes.device)
        return torch.stack([cb[p][codes[..., p]] for p in range(self.num_groups)], dim=-2)

    def project(self, states: torch.Tensor) -> torch.Tensor:
        cb = self.codebooks.to(states.device)
        return torch.stack([torch.cdist(states[..., p, :].reshape(-1, self.code_dim), cb[p])
                            .argmin(-1).view(states.shape[:-2]) for p in range(self.num_groups)],
                           dim=-1)

    def decode(self, x: torch.Tensor) -> torch.Tensor:
        emb = self.embed(x) if not x.is_floating_point() else x
        b, n = emb.shape[:2]
        out = emb.reshape(b, n, -1) @ self.decoder.to(emb.device)
        return out.view(b, n * self.downsample, self.feature_dim)


def code_caption_set(tokenizer: FakeTokenizer, n: int = 24, seed: int = 0,
                     max_frames: int = 49) -> CodeCaptionSet:
    """Clips whose codes depend on their caption: 'walk' clips use low codes, 'jump' high.
    Latent lengths 10..max_frames."""
    rng = np.random.default_rng(seed)
    names, codes, captions = [], [], []
    for i in range(n):
        frames = int(rng.integers(10, max_frames + 1))
        jump = i % 2 == 1
        base = rng.integers(64, 128, size=(frames, 6)) if jump else rng.integers(0, 64, (frames, 6))
        names.append(f"clip{i:03d}")
        codes.append(base.astype(np.int64))
        captions.append(["a person jumps up", "someone hops"] if jump
                        else ["a person walks forward", "someone strolls ahead"])
    return CodeCaptionSet(names, codes, captions)


class FakeTextEncoder(TextEncoder):
    """Word-hash text encoder (16-d): each word a fixed random vector; cheap for process tests
    that are not about text (the real MiniLM is tested in test_text_encoders)."""

    dim = pooled_dim = 16
    fingerprint = "f" * 64

    def __init__(self):
        super().__init__(TextEncoderConfig(kind="minilm"))

    def _module(self) -> torch.nn.Module:
        return torch.nn.Identity()

    def _encode(self, captions: list[str]) -> TextEmbedding:
        words = [["<s>", *c.split()] for c in captions]
        n = max(len(w) for w in words)
        tokens = torch.zeros(len(captions), n, self.dim)
        mask = torch.zeros(len(captions), n, dtype=torch.bool)
        for i, ws in enumerate(words):
            for j, w in enumerate(ws):
                seed = int.from_bytes(w.encode()[:8].ljust(8, b"\0"), "little") % 2**31
                tokens[i, j] = torch.randn(self.dim, generator=torch.Generator().manual_seed(seed))
                mask[i, j] = True
        pooled = torch.nn.functional.normalize(tokens.sum(1), dim=-1)
        return TextEmbedding(tokens, mask, pooled)
