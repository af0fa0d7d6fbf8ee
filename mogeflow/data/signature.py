"""`CorpusSignature`: a generated corpus's identity up to floating-point noise.

A dataset's fingerprint hashes every feature value, which is right for a folder of files
someone hands over (HumanML3D, KIT-ML): the bytes are the data. A generated corpus is
different: the same generator, size and seed write the same clips on every machine, but not
the same bits. BLAS kernels and vectorised maths differ by CPU, so about 1% of the float32
features of the built-in corpus come out one unit in the last place apart (measured on the
tiny corpus under two OpenBLAS kernels: largest difference 5e-10, per-dimension means and
standard deviations 1e-12 of a standard deviation apart). A signature keeps what must agree
exactly (clip names, captions, lengths, the real subset) as a hash, and the feature values as
per-split, per-dimension mean and standard deviation plus one checksum per clip (a fixed
random projection of its standardised frames, averaged over time), all compared within
`TOLERANCE` standard deviations: eight orders of magnitude above that noise, while a 1% change
of one feature of one clip moves its checksum by about 6e-4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mogeflow.fingerprint import fingerprint_json

TOLERANCE = 1e-4
"""Largest difference of a split's per-dimension mean or std (in units of the reference's
std of that dimension, see `scale`) or of a clip's checksum (already in std units), still
counted as the same corpus."""
MIN_SCALE = 1e-6
"""The std below which a dimension counts as constant: differences are measured against this."""
RELATIVE_SCALE = 1e-2
"""A dimension's scale is at least this share of its magnitude: float32 noise is relative
(one ulp is 6e-8 of a value), so a constant 0.47 that moves one ulp on another machine is
measured against 0.0047, not against `MIN_SCALE`."""


@dataclass(frozen=True)
class CorpusSignature:
    """What identifies a dataset's contents across machines.

    Attributes:
        structure: hash of the skeleton, the real subset's names and, per split, the clip
            names, their captions (text, tokens, span) and their lengths.
        statistics: split -> (mean (D,), std (D,)) float64 over every frame of the split.
        clips: split -> (C,) float64, each clip's checksum (see `checksums`).
    """

    structure: str
    statistics: dict[str, tuple[np.ndarray, np.ndarray]]
    clips: dict[str, np.ndarray]

    @classmethod
    def of(cls, dataset, *, leave_out: frozenset[str] | set[str] = frozenset()
           ) -> CorpusSignature:
        """The signature of `dataset` (a `MotionDataset`) over its standard splits; clips
        named in `leave_out` are left out of both parts."""
        structure, statistics, clips = {}, {}, {}
        for split in dataset.folder.available_splits:
            table = dataset.clips(split)
            keep = [i for i, name in enumerate(table.names) if name not in leave_out]
            structure[split] = table.structure(keep)
            parts = [table.clip(i) for i in keep]
            frames = (np.concatenate(parts) if parts else
                      np.zeros((0, table.features.shape[1]), np.float32))
            mean, std = frames.mean(0, dtype=np.float64), frames.std(0, dtype=np.float64)
            statistics[split] = (mean, std)
            clips[split] = checksums(parts, mean, std)
        real = sorted(set(dataset.folder.real_names) - set(leave_out))
        return cls(fingerprint_json({"skeleton": dataset.skeleton.name, "real": real,
                                     "splits": structure}), statistics, clips)

    def differences(self, other: CorpusSignature, tolerance: float = TOLERANCE) -> list[str]:
        """What differs between `self` (the reference) and `other`, beyond `tolerance`:
        an empty list when they are the same corpus."""
        if self.structure != other.structure:
            return [f"clip names, captions or lengths differ (structure {self.structure[:12]}"
                    f" against {other.structure[:12]})"]
        if set(self.statistics) != set(other.statistics):
            return [f"splits differ: {sorted(self.statistics)} against "
                    f"{sorted(other.statistics)}"]
        found = []
        for split, (mean, std) in self.statistics.items():
            scale = feature_scale(mean, std)
            for what, ref, got in (("mean", mean, other.statistics[split][0]),
                                   ("std", std, other.statistics[split][1])):
                if ref.shape != got.shape:
                    found.append(f"{split}: feature width {ref.shape[0]} against "
                                 f"{got.shape[0]}")
                    continue
                gap = np.abs(got - ref) / scale
                if gap.max() > tolerance:
                    dim = int(gap.argmax())
                    found.append(f"{split}: {what} of feature {dim} is {got[dim]:.6g} against "
                                 f"{ref[dim]:.6g} ({gap[dim]:.2g} std apart, tolerance "
                                 f"{tolerance:g}; {int((gap > tolerance).sum())} features)")
            gap = np.abs(other.clips[split] - self.clips[split])
            if gap.size and gap.max() > tolerance:
                found.append(f"{split}: {int((gap > tolerance).sum())} clips differ, the most "
                             f"clip {int(gap.argmax())} ({gap.max():.2g} std apart, tolerance "
                             f"{tolerance:g})")
        return found

    def to_dict(self) -> dict:
        """JSON-ready; floats are written in full so `from_dict` restores them exactly."""
        return {"structure": self.structure,
                "statistics": {s: {"mean": m.tolist(), "std": d.tolist()}
                               for s, (m, d) in self.statistics.items()},
                "clips": {s: c.tolist() for s, c in self.clips.items()}}

    @classmethod
    def from_dict(cls, record: dict) -> CorpusSignature:
        return cls(record["structure"],
                   {s: (np.asarray(v["mean"], np.float64), np.asarray(v["std"], np.float64))
                    for s, v in record["statistics"].items()},
                   {s: np.asarray(c, np.float64) for s, c in record["clips"].items()})


def feature_scale(mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """(D,) what a difference in each feature is measured against: its std, at least
    `MIN_SCALE` and `RELATIVE_SCALE` of its mean's magnitude."""
    return np.maximum(np.maximum(std, MIN_SCALE), RELATIVE_SCALE * np.abs(mean))


def checksums(clips: list[np.ndarray], mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """(C,) one number per clip (T_i, D): its frames standardised by the split's `mean` and
    `std`, projected on fixed random signs, averaged over time and scaled by 1/sqrt(D), so
    each is in standard deviations of the split."""
    if not clips:
        return np.zeros(0)
    signs = np.random.default_rng(0).choice([-1.0, 1.0], size=mean.shape[0])
    weights = signs / feature_scale(mean, std) / np.sqrt(mean.shape[0])
    # Elementwise products and sums, not a matrix product: BLAS kernels differ by CPU.
    return np.array([((clip.astype(np.float64) - mean) * weights).sum(1).mean()
                     for clip in clips])


@dataclass(frozen=True)
class CorpusReference:
    """A generated corpus that artifacts were trained on, as a regeneration must match it.

    Attributes:
        name: e.g. "builtin-small-0".
        fingerprint: the reference's content fingerprint, the one its artifacts record.
        signature: its `CorpusSignature`; a regeneration within tolerance of it takes
            `fingerprint` as its own (`MotionDataset.fingerprint`).
        source: where the reference is recorded, for messages.
    """

    name: str
    fingerprint: str
    signature: CorpusSignature
    source: str
