"""`TextMotionDataset`: (caption, normalised motion) items for prior and evaluator training."""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from mogeflow.data.dataset import MotionDataset
from mogeflow.data.lengths import unit_crop

MODES = ("pairs", "sample")


class TextMotionDataset(Dataset):
    """Text-motion samples of a split, cropped to whole units and normalised.

    Args:
        dataset, split: where the samples come from (`MotionDataset.split`).
        mode: "pairs" gives one item per (sample, caption); "sample" one item per sample with
            its caption drawn at random on each access (the standard prior-training loader).
        seed: randomness of item i in epoch e comes from (seed, e, i) alone, so results do not
            depend on worker count or access order; `set_epoch` moves to another draw. A
            torch.Generator is accepted too: one integer is drawn from it as the seed.
        random_crop: crop start drawn at random (else frame 0).
        drop_unit_prob: probability of cutting one more unit (MoMask's prior uses 1/3).
        variant: normalisation, "plain" or "tokenizer".

    Items: {"features": (T, D) float32 with T a multiple of the unit length, "length": T,
    "caption": str, "tokens": list of "word/POS", "name": sample name}.
    """

    def __init__(self, dataset: MotionDataset, split: str = "train", *, mode: str = "sample",
                 seed: int | torch.Generator = 0, random_crop: bool = True,
                 drop_unit_prob: float = 0.0, variant: str = "plain"):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.samples = dataset.split(split)
        if not self.samples:
            raise ValueError(f"split {split!r} of {dataset.path} has no text-motion samples "
                             "(see the DataWarning for what was skipped)")
        if isinstance(seed, torch.Generator):
            seed = int(torch.randint(0, 2**62, (1,), generator=seed))
        self.mode, self.seed, self.epoch = mode, int(seed), 0
        self.random_crop, self.drop_unit_prob = random_crop, drop_unit_prob
        self.unit_length = dataset.policy.unit_length
        self.normalizer = dataset.normalizer(variant)
        self._items = ([(i, j) for i, s in enumerate(self.samples)
                        for j in range(len(s.captions))] if mode == "pairs"
                       else [(i, -1) for i in range(len(self.samples))])

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, index: int) -> dict:
        i, j = self._items[index]
        sample = self.samples[i]
        rng = np.random.default_rng([self.seed, self.epoch, index])
        caption = sample.captions[j if j >= 0 else int(rng.integers(len(sample.captions)))]
        start, length = unit_crop(sample.length, self.unit_length,
                                  rng if self.random_crop else None, self.drop_unit_prob)
        x = self.normalizer.normalize(sample.features[start:start + length])
        return {"features": torch.from_numpy(x.astype(np.float32)), "length": length,
                "caption": caption.text, "tokens": list(caption.tokens), "name": sample.name}
