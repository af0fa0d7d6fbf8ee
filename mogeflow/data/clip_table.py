"""`ClipTable`: every clip of one split in memory, and its one-file .npz form for the cache."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mogeflow.data.captions import Caption
from mogeflow.data.problems import Skipped
from mogeflow.fingerprint import fingerprint_bytes

CACHE_FORMAT = 3


@dataclass
class ClipTable:
    """The readable clips of a split, features concatenated along time.

    Attributes:
        names: clip names, split-file order.
        features: (N, D) float32, all clips back to back (unnormalised).
        offsets: (C + 1,) int64; clip i is features[offsets[i]:offsets[i + 1]].
        captions: per clip, its valid caption lines.
        skipped_clips: clips of the split file that could not be used, with why.
        caption_problems: caption files or lines that could not be used, with why.
    """

    names: list[str]
    features: np.ndarray
    offsets: np.ndarray
    captions: list[list[Caption]]
    skipped_clips: list[Skipped] = field(default_factory=list)
    caption_problems: list[Skipped] = field(default_factory=list)
    _fingerprint: str | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        # Samples are views into `features`; read-only so no caller edits the shared copy.
        self.features.flags.writeable = False

    def __len__(self) -> int:
        return len(self.names)

    @property
    def lengths(self) -> np.ndarray:
        """(C,) frames per clip."""
        return np.diff(self.offsets)

    def clip(self, i: int) -> np.ndarray:
        """(T_i, D) view of clip i."""
        return self.features[self.offsets[i]:self.offsets[i + 1]]

    def index(self, name: str) -> int:
        return self.names.index(name)

    def structure(self, indices: list[int] | None = None) -> list:
        """Names, captions (text, tokens, span) and lengths of the clips at `indices` (all by
        default): everything of the split but the feature values, JSON-ready."""
        indices = range(len(self)) if indices is None else indices
        lengths, captions = self.lengths, self._caption_rows()
        return [[self.names[i], int(lengths[i]), captions[i]] for i in indices]

    def _caption_rows(self) -> list:
        return [[[c.text, list(c.tokens), c.start, c.end] for c in caps]
                for caps in self.captions]

    def _meta(self) -> dict:
        return {"names": self.names, "captions": self._caption_rows()}

    @property
    def content_fingerprint(self) -> str:
        """Identity of the split's contents: names, captions and feature values.

        Independent of file times and of where the folder lives, so a copied dataset keeps it.
        Hashed once (seconds for all of HumanML3D) and stored in the cache file.
        """
        if self._fingerprint is None:
            self._fingerprint = self._hash()
        return self._fingerprint

    def _hash(self) -> str:
        meta = json.dumps(self._meta(), sort_keys=True, separators=(",", ":")).encode()
        flat = np.ascontiguousarray(self.features, dtype=np.float32).reshape(-1).view(np.uint8)
        return fingerprint_bytes(meta, self.offsets.astype(np.int64).tobytes(),
                                 str(self.features.shape[1]).encode(), flat)

    def save(self, path: str | Path) -> None:
        """Write the table to `path` (.npz) atomically: readers never see a partial file."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = dict(self._meta(), format=CACHE_FORMAT,
                    fingerprint=self.content_fingerprint,
                    skipped_clips=[[s.item, s.reason] for s in self.skipped_clips],
                    caption_problems=[[s.item, s.reason] for s in self.caption_problems])
        tmp = path.with_name(f".{path.name}.{np.random.default_rng().integers(1 << 62)}.tmp")
        with open(tmp, "wb") as f:
            np.savez(f, features=self.features, offsets=self.offsets,
                     meta=np.array(json.dumps(meta)))
        tmp.replace(path)

    @classmethod
    def load(cls, path: str | Path) -> ClipTable:
        """Read a table written by `save`; ValueError when it is not one of this format."""
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            if meta.get("format") != CACHE_FORMAT:
                raise ValueError(f"{path} is a split cache of format {meta.get('format')}, "
                                 f"this version reads format {CACHE_FORMAT}")
            features, offsets = data["features"], data["offsets"]
        return cls(
            names=meta["names"], features=features, offsets=offsets,
            captions=[[Caption(t, tuple(tok), s, e) for t, tok, s, e in caps]
                      for caps in meta["captions"]],
            skipped_clips=[Skipped(*s) for s in meta["skipped_clips"]],
            caption_problems=[Skipped(*s) for s in meta["caption_problems"]],
            _fingerprint=meta["fingerprint"],
        )
