"""A disk cache of caption embeddings keyed by the text encoder's fingerprint.

Training looks every caption up here instead of re-running the encoder: each distinct caption is
encoded once per encoder, ever. One file per encoder fingerprint, so a different encoder (or
different settings) never reads another's embeddings.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from tqdm.auto import tqdm

from mogeflow.configs import atomic_write_bytes
from mogeflow.fingerprint import short
from mogeflow.text.encoders import UNCONDITIONAL, TextEmbedding, TextEncoder, check_captions


class CaptionEmbeddingCache:
    """Caption -> (token states (L, C), pooled (C,)) for one encoder, persisted as .npz.

    Args:
        root: folder of cache files (created); the file is `<root>/<fingerprint[:12]>.npz`.
        encoder: the frozen encoder; only used for captions not yet in the cache.
    """

    def __init__(self, root: str | Path, encoder: TextEncoder) -> None:
        self.encoder = encoder
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.path = self.root / f"{short(encoder.fingerprint)}.npz"
        self._index: dict[str, int] = {}
        self._tokens: list[np.ndarray] = []
        self._pooled: list[np.ndarray] = []
        if self.path.exists():
            self._read()

    def __len__(self) -> int:
        return len(self._index)

    def __contains__(self, caption: str) -> bool:
        return caption in self._index

    def _read(self) -> None:
        with np.load(self.path, allow_pickle=False) as data:
            stored = str(data["fingerprint"])
            if stored != self.encoder.fingerprint:
                raise ValueError(f"caption cache {self.path} was written by encoder {stored}, "
                                 f"not {self.encoder.fingerprint}; delete it to rebuild")
            captions = json.loads(str(data["captions"]))
            offsets, tokens, pooled = data["offsets"], data["tokens"], data["pooled"]
        for i, caption in enumerate(captions):
            self._index[caption] = i
            self._tokens.append(tokens[offsets[i]:offsets[i + 1]])
            self._pooled.append(pooled[i])

    def _write(self) -> None:
        captions = sorted(self._index, key=self._index.get)
        lengths = [len(t) for t in self._tokens]
        buffer = io.BytesIO()
        np.savez(buffer, fingerprint=np.array(self.encoder.fingerprint),
                 captions=np.array(json.dumps(captions)),
                 offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
                 tokens=np.concatenate(self._tokens).astype(np.float32),
                 pooled=np.stack(self._pooled).astype(np.float32))
        # per-process temporary name: two trainings side by side write the same cache
        atomic_write_bytes(self.path, buffer.getvalue())

    def add(self, captions: list[str], batch_size: int = 128, progress: bool = True) -> int:
        """Encode and store the captions not yet cached; returns how many were new."""
        new = sorted(set(check_captions(captions)) - set(self._index))
        if not new:
            return 0
        for i in tqdm(range(0, len(new), batch_size), desc="encoding captions",
                      disable=not progress or len(new) <= batch_size, leave=False):
            chunk = new[i:i + batch_size]
            emb = self.encoder.encode(chunk).to("cpu")
            for j, caption in enumerate(chunk):
                self._index[caption] = len(self._tokens)
                self._tokens.append(emb.tokens[j][emb.mask[j]].numpy())
                self._pooled.append(emb.pooled[j].numpy())
        self._write()
        return len(new)

    def lookup(self, captions: list[str]) -> TextEmbedding:
        """A padded CPU batch for `captions` (encoding any that are missing first)."""
        captions = check_captions(captions)
        self.add(captions)
        rows = [self._index[c] for c in captions]
        length = max(len(self._tokens[r]) for r in rows)
        tokens = np.zeros((len(rows), length, self._tokens[rows[0]].shape[1]), np.float32)
        mask = np.zeros((len(rows), length), bool)
        for i, r in enumerate(rows):
            n = len(self._tokens[r])
            tokens[i, :n] = self._tokens[r]
            mask[i, :n] = True
        pooled = np.stack([self._pooled[r] for r in rows])
        return TextEmbedding(torch.from_numpy(tokens), torch.from_numpy(mask),
                             torch.from_numpy(pooled))


def caption_cache(root: str | Path, encoder: TextEncoder, captions: list[str], *,
                  progress: bool = True) -> CaptionEmbeddingCache:
    """A cache at `root` holding `captions` and the unconditional "" (what a prior trains on).

    Under torchrun rank 0 encodes while the others wait, then every rank reads the file.
    """
    cache = CaptionEmbeddingCache(root, encoder)
    distributed = dist.is_available() and dist.is_initialized()
    if not distributed or dist.get_rank() == 0:
        cache.add(list(captions) + [UNCONDITIONAL], progress=progress)
    if distributed:
        dist.barrier()
        cache = CaptionEmbeddingCache(root, encoder)
    return cache
