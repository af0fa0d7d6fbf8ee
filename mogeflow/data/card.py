"""`DatasetCard`: the numbers that describe a dataset, printable and JSON-ready."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np


@dataclass(frozen=True)
class SplitSummary:
    """Counts for one split: readable clips, text-motion samples, frames, captions, skipped."""

    clips: int
    samples: int
    frames: int
    captions: int
    skipped_clips: int
    skipped_samples: int


@dataclass(frozen=True)
class DatasetCard:
    """Summary of a dataset over its splits.

    Attributes:
        name, path, skeleton, fps, fingerprint: what and where the dataset is.
        splits: per-split counts.
        clips, frames, hours, captions: totals over the splits (clips, not samples).
        vocabulary: distinct lower-cased caption words.
        histogram_seconds: bin edges (seconds) of the sample-length histogram.
        histogram_counts: samples per bin.
        real_clips: clips in the `real` subset (0 when the folder has none).
        content_fingerprint: the hash of these bytes, when it is not `fingerprint` (a
            regeneration recognised as its reference corpus; "" otherwise).
        reference: the name of that reference corpus ("" when none).
    """

    name: str
    path: str
    skeleton: str
    fps: float
    fingerprint: str
    splits: dict[str, SplitSummary]
    clips: int
    frames: int
    hours: float
    captions: int
    vocabulary: int
    histogram_seconds: list[float] = field(default_factory=list)
    histogram_counts: list[int] = field(default_factory=list)
    real_clips: int = 0
    content_fingerprint: str = ""
    reference: str = ""

    def to_dict(self) -> dict:
        return asdict(self)

    def __str__(self) -> str:
        lines = [
            f"dataset {self.name} ({self.skeleton}, {self.fps:g} fps)",
            f"  path         {self.path}",
            f"  fingerprint  {self.fingerprint[:12]}" + (
                f" ({self.reference}; these bytes hash to {self.content_fingerprint[:12]}, "
                "the same corpus within float noise)" if self.content_fingerprint else ""),
            f"  clips        {self.clips}",
            f"  frames       {self.frames} ({self.hours:.2f} h)",
            f"  captions     {self.captions}",
            f"  vocabulary   {self.vocabulary} words",
        ]
        if self.real_clips:
            lines.append(f"  real subset  {self.real_clips} clips (test split)")
        lines.append("  split        clips  samples   frames  captions  skipped clips/samples")
        for name, s in self.splits.items():
            lines.append(f"  {name:<10} {s.clips:>7} {s.samples:>8} {s.frames:>8} "
                         f"{s.captions:>9}  {s.skipped_clips}/{s.skipped_samples}")
        if self.histogram_counts:
            lines.append("  sample length (s)")
            top = max(self.histogram_counts) or 1
            edges = self.histogram_seconds
            for i, count in enumerate(self.histogram_counts):
                bar = "#" * int(round(30 * count / top))
                lines.append(f"  {edges[i]:>4g}-{edges[i + 1]:<4g} {bar:<30} {count}")
        return "\n".join(lines)


def length_histogram(lengths: np.ndarray, fps: float) -> tuple[list[float], list[int]]:
    """One-second bins from 0 to the longest sample: (edges in seconds, counts)."""
    if len(lengths) == 0:
        return [], []
    seconds = np.asarray(lengths) / fps
    edges = np.arange(0.0, np.floor(seconds.max()) + 2.0)
    counts, _ = np.histogram(seconds, bins=edges)
    return edges.tolist(), counts.tolist()
