"""`WindowDataset`: fixed-length windows of a split's clips, for tokenizer training."""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from mogeflow.data.dataset import MotionDataset
from mogeflow.data.problems import SkipReport

TOKENIZER_WINDOW = 64


class WindowDataset(Dataset):
    """Every `window`-frame window (start positions `stride` apart) of every clip of a split.

    All readable clips count, captioned or not, as tokenizer training needs no text; clips
    shorter than the window are left out with a `DataWarning` (their count and a few names)
    and listed in full in `skipped` (`Skipped` items, with why). Item i is always the same
    window, so a shuffling sampler with a seeded generator makes the order reproducible.
    Features are normalised with the tokenizer variant unless `variant="plain"`.

    Items: {"features": (window, D) float32, "name": clip, "start": first frame}.
    """

    def __init__(self, dataset: MotionDataset, split: str = "train", *,
                 window: int = TOKENIZER_WINDOW, stride: int = 1, variant: str = "tokenizer"):
        if window < 1 or stride < 1:
            raise ValueError(f"window and stride must be >= 1, got {window} and {stride}")
        self.table = dataset.clips(split)
        self.window, self.stride = window, stride
        self.normalizer = dataset.normalizer(variant)
        lengths = self.table.lengths
        usable = np.nonzero(lengths >= window)[0]
        report = SkipReport("clips", f"windows of split {split!r} of {dataset.path}",
                            full_list="WindowDataset.skipped")
        for i in np.nonzero(lengths < window)[0]:
            report.add(self.table.names[i], f"shorter than the {window}-frame window")
        report.warn(total=len(lengths), stacklevel=3)
        self.skipped = report.items
        if len(usable) == 0:
            raise ValueError(f"no clip of split {split!r} of {dataset.path} has {window} "
                             "frames; use a shorter window")
        self._clips = usable
        counts = (lengths[usable] - window) // stride + 1
        self._first = np.concatenate([[0], np.cumsum(counts)])

    def __len__(self) -> int:
        return int(self._first[-1])

    def __getitem__(self, index: int) -> dict:
        if not 0 <= index < len(self):
            raise IndexError(f"window {index} out of range for {len(self)} windows")
        k = int(np.searchsorted(self._first, index, side="right") - 1)
        clip = int(self._clips[k])
        start = int(index - self._first[k]) * self.stride
        x = self.table.clip(clip)[start:start + self.window]
        return {"features": torch.from_numpy(self.normalizer.normalize(x).astype(np.float32)),
                "name": self.table.names[clip], "start": start}
