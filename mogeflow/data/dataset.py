"""`MotionDataset`: a HumanML3D / KIT-ML folder with its splits loaded once and cached."""

from __future__ import annotations

import warnings
from functools import cached_property
from pathlib import Path

import numpy as np

from mogeflow.data.card import DatasetCard, SplitSummary, length_histogram
from mogeflow.data.clip_table import ClipTable
from mogeflow.data.folder import DatasetFolder
from mogeflow.data.lengths import LengthPolicy
from mogeflow.data.problems import DataWarning, Skipped, SkipReport
from mogeflow.data.samples import MotionSample, build_samples, sample_lengths
from mogeflow.data.signature import CorpusReference, CorpusSignature
from mogeflow.data.split_cache import load_split_table
from mogeflow.fingerprint import fingerprint_arrays, fingerprint_json, short
from mogeflow.motion.features import Normalizer
from mogeflow.motion.motion import Motion
from mogeflow.motion.skeleton import Skeleton

REAL_SUBSET = "real"


class MotionDataset:
    """Features, captions and statistics of one dataset folder.

    Each split is read once per process (and from the .npz split cache on later runs); the
    first load of a split warns (`DataWarning`) with every clip, caption line and span that
    was left out, and why.

    Args:
        path: a HumanML3D-layout folder.
        skeleton: "humanml3d" / "kit" / a Skeleton; detected from the feature width if None.
        policy: length limits and unit length; the skeleton's standard ones if None.
        name: display name (defaults to the folder name).
        cache_dir: where split caches go (default $MOGEFLOW_CACHE/splits).
        use_cache: False reads the clip files every time.
        progress: tqdm bar while reading a split from disk.
        reference: the corpus a generated folder was generated as (see `fingerprint`);
            `load_dataset` finds it from the folder's manifest.json.
    """

    def __init__(self, path: str | Path, *, skeleton: str | Skeleton | None = None,
                 policy: LengthPolicy | None = None, name: str | None = None,
                 cache_dir: str | Path | None = None, use_cache: bool = True,
                 progress: bool = True, reference: CorpusReference | None = None):
        self.folder = DatasetFolder(path, skeleton=skeleton)
        self.reference = reference
        self.skeleton = self.folder.skeleton
        self.policy = policy if policy is not None else LengthPolicy.for_skeleton(self.skeleton)
        self.name = name or self.folder.path.name
        self._cache_dir = cache_dir
        self._use_cache = use_cache
        self._progress = progress
        self._tables: dict[str, ClipTable] = {}
        self._samples: dict[str, tuple[list[MotionSample], list[Skipped]]] = {}

    @property
    def path(self) -> Path:
        return self.folder.path

    @property
    def fps(self) -> float:
        return self.skeleton.fps

    @property
    def feature_dim(self) -> int:
        return self.skeleton.feature_dim

    @property
    def splits(self) -> list[str]:
        """The standard splits this folder has (train, val, test), plus `real` if listed."""
        return self.folder.available_splits + ([REAL_SUBSET] if self.real_names else [])

    @property
    def mean(self) -> np.ndarray:
        """(D,) float32 feature mean from Mean.npy."""
        return self.folder.statistics[0]

    @property
    def std(self) -> np.ndarray:
        """(D,) float32 feature std from Std.npy."""
        return self.folder.statistics[1]

    def normalizer(self, variant: str = "plain") -> Normalizer:
        """"plain" (Mean/Std as stored) or "tokenizer" (root and contact std divided by 5)."""
        return Normalizer.from_statistics(self.mean, self.std, variant, self.skeleton)

    def clips(self, split: str) -> ClipTable:
        """Every readable clip of a split (captioned or not, any length), loaded once.

        `clips("real")` reads the clips named in real.txt.
        """
        if split not in self._tables:
            table = load_split_table(self.folder, split, cache_dir=self._cache_dir,
                                     use_cache=self._use_cache, progress=self._progress)
            source, full = f"split {split!r} of {self.path}", f"MotionDataset.skipped({split!r})"
            clips = SkipReport("clips", source, list(table.skipped_clips), full)
            clips.warn(total=len(table) + len(clips), stacklevel=4)
            SkipReport("caption files/lines", source, list(table.caption_problems),
                       full).warn(stacklevel=4)
            self._tables[split] = table
        return self._tables[split]

    def split(self, split: str) -> list[MotionSample]:
        """Text-motion samples of a split (whole clips and sub-spans) within the length policy.

        `split("real")` is the test-split samples of the clips listed in real.txt.
        """
        if split == REAL_SUBSET:
            if not self.real_names:
                raise FileNotFoundError(f"{self.path} has no real.txt, so no 'real' subset; "
                                        f"its splits are {self.splits}")
            real = set(self.real_names)
            return [s for s in self.split("test") if s.clip in real]
        if split not in self._samples:
            samples, skipped = build_samples(self.clips(split), self.policy, self.fps)
            SkipReport("samples", f"split {split!r} of {self.path} (length policy "
                       f"{self.policy.min_frames}..{self.policy.max_frames} frames)",
                       skipped, f"MotionDataset.skipped({split!r})").warn(
                total=len(samples) + len(skipped), stacklevel=3)
            self._samples[split] = (samples, skipped)
        return self._samples[split][0]

    def skipped(self, split: str) -> list[Skipped]:
        """Everything of a split left out: clips, caption lines and samples, with why."""
        table = self.clips(split)
        self.split(split)
        return table.skipped_clips + table.caption_problems + self._samples[split][1]

    def motion(self, sample: MotionSample, caption: int = 0) -> Motion:
        """A sample as a `Motion` (joints recovered from its features), for viewing/export."""
        return Motion.from_features(
            sample.features, fps=self.fps, skeleton=self.skeleton.name,
            text=sample.captions[caption].text,
            meta={"dataset": self.name, "sample": sample.name, "clip": sample.clip,
                  "start": sample.start})

    def lengths(self, split: str) -> np.ndarray:
        """(N,) frames of each sample of a split."""
        return sample_lengths(self.split(split))

    @cached_property
    def real_names(self) -> list[str]:
        """Clips of the `real` subset (real.txt); each must be in the test split."""
        names = self.folder.real_names
        if names:
            test, _ = self.folder.split_names("test")
            outside = sorted(set(names) - set(test))
            if outside:
                raise ValueError(f"{self.path / 'real.txt'} lists clips that are not in the "
                                 f"test split: {outside}; the real subset must be test-only")
        return names

    def attributes(self, clip: str) -> dict | None:
        """Ground truth of a clip (attributes/CLIP.json), or None when the folder has none."""
        return self.folder.attributes(clip)

    @cached_property
    def fingerprint(self) -> str:
        """Identity of the dataset's contents, the one every artifact trained on it records.

        `content_fingerprint`, except for a regenerated corpus with a `reference`: a
        regeneration whose `CorpusSignature` matches the reference's (same clips and captions,
        feature statistics within float noise) takes the reference's fingerprint, so artifacts
        trained on the reference load against a regeneration on another machine. One that does
        not match warns (`DataWarning`, saying what differs) and keeps its own.
        """
        own = self.content_fingerprint
        ref = self.reference
        if ref is None or own == ref.fingerprint:
            return own
        differences = ref.signature.differences(CorpusSignature.of(self))
        if not differences:
            return ref.fingerprint
        warnings.warn(DataWarning(
            f"{self.path} was generated as {ref.name} but is not that corpus: "
            f"{'; '.join(differences[:3])}. Artifacts trained on {ref.name} (dataset "
            f"{short(ref.fingerprint)}, recorded in {ref.source}) will refuse it as dataset "
            f"{short(own)}; delete the folder to regenerate it, or retrain them on it"),
            stacklevel=2)
        return own

    @cached_property
    def content_fingerprint(self) -> str:
        """Hash of the dataset's contents: statistics, every standard split, real.txt.

        Built from values (not file times or paths), so a copy of the folder has the same one.
        """
        return fingerprint_json({
            "skeleton": self.skeleton.name,
            "statistics": fingerprint_arrays({"mean": self.mean, "std": self.std}),
            "splits": {s: self.clips(s).content_fingerprint for s in self.folder.available_splits},
            "real": self.folder.real_names,
        })

    def summary(self) -> DatasetCard:
        """The dataset card's numbers (loads every split)."""
        per_split, all_lengths, vocabulary = {}, [], set()
        clips = frames = captions = 0
        for split in self.folder.available_splits:
            table = self.clips(split)
            samples = self.split(split)
            n_caps = sum(len(c) for c in table.captions)
            for caps in table.captions:
                for c in caps:
                    vocabulary.update(w.lower() for w in c.words)
            per_split[split] = SplitSummary(
                clips=len(table), samples=len(samples), frames=int(table.lengths.sum()),
                captions=n_caps, skipped_clips=len(table.skipped_clips),
                skipped_samples=len(self._samples[split][1]))
            clips += len(table)
            frames += int(table.lengths.sum())
            captions += n_caps
            all_lengths.append(sample_lengths(samples))
        edges, counts = length_histogram(np.concatenate(all_lengths), self.fps)
        return DatasetCard(
            name=self.name, path=str(self.path), skeleton=self.skeleton.name, fps=self.fps,
            fingerprint=self.fingerprint, splits=per_split, clips=clips, frames=frames,
            hours=frames / self.fps / 3600.0, captions=captions, vocabulary=len(vocabulary),
            histogram_seconds=edges, histogram_counts=counts, real_clips=len(self.real_names),
            **({"content_fingerprint": self.content_fingerprint, "reference": self.reference.name}
               if self.fingerprint != self.content_fingerprint else {}))

    def card(self) -> str:
        """The printable dataset card."""
        return str(self.summary())

    def __repr__(self) -> str:
        loaded = {s: len(self._samples[s][0]) for s in self._samples}
        return (f"MotionDataset({self.name!r}, skeleton={self.skeleton.name!r}, "
                f"path={str(self.path)!r}, splits={self.splits}, loaded samples={loaded}, "
                f"policy={self.policy.min_frames}..{self.policy.max_frames} frames"
                + (f", fingerprint={short(self.fingerprint)!r}"
                   if "fingerprint" in self.__dict__ else "") + ")")
