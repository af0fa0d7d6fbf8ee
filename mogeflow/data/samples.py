"""Text-motion samples of a split: whole clips and captioned sub-spans, length-filtered."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mogeflow.data.captions import Caption
from mogeflow.data.clip_table import ClipTable
from mogeflow.data.lengths import LengthPolicy
from mogeflow.data.problems import Skipped


@dataclass(frozen=True)
class MotionSample:
    """One motion with its captions.

    Attributes:
        name: the clip name, or `CLIP@START-END` (frames) for a captioned sub-span.
        clip: the clip it comes from.
        features: (T, D) float32 unnormalised features (a view into the split's table).
        captions: the captions describing exactly this motion.
        start: first frame within the clip (0 for a whole clip).
    """

    name: str
    clip: str
    features: np.ndarray
    captions: tuple[Caption, ...]
    start: int = 0

    @property
    def length(self) -> int:
        return int(self.features.shape[0])

    @property
    def texts(self) -> list[str]:
        return [c.text for c in self.captions]

    def __repr__(self) -> str:
        return (f"MotionSample({self.name!r}, frames={self.length}, "
                f"captions={len(self.captions)})")


def build_samples(table: ClipTable, policy: LengthPolicy, fps: float
                  ) -> tuple[list[MotionSample], list[Skipped]]:
    """Samples of a split and the clips / spans left out, with why.

    A clip is a sample when it has a whole-clip caption; each distinct captioned sub-span is a
    sample of its own (its frames: int(start * fps) to int(end * fps), as the standard loaders
    cut them, at the dataset's fps). Captions of the same span are merged into one sample.
    Every sample must pass the length policy.
    """
    samples: list[MotionSample] = []
    skipped: list[Skipped] = []
    for i, name in enumerate(table.names):
        clip = table.clip(i)
        if not table.captions[i]:
            skipped.append(Skipped(name, "no usable caption"))
            continue
        whole = tuple(c for c in table.captions[i] if c.whole_clip)
        if whole:
            why = policy.rejects(len(clip))
            if why is None:
                samples.append(MotionSample(name, name, clip, whole))
            else:
                skipped.append(Skipped(name, why))
        spans: dict[tuple[int, int], list[Caption]] = {}
        for c in table.captions[i]:
            if not c.whole_clip:
                a, b = int(c.start * fps), min(int(c.end * fps), len(clip))
                spans.setdefault((a, b), []).append(c)
        for (a, b), caps in spans.items():
            span_name = f"{name}@{a}-{b}"
            why = policy.rejects(max(b - a, 0))
            if why is None:
                samples.append(MotionSample(span_name, name, clip[a:b], tuple(caps), start=a))
            else:
                skipped.append(Skipped(span_name, f"sub-span {why}"))
    return samples, skipped


def sample_lengths(samples: list[MotionSample]) -> np.ndarray:
    """(N,) frames per sample."""
    return np.array([s.length for s in samples], dtype=np.int64)
