"""Nearest-caption retrieval: a text-to-motion baseline that needs no training.

A prompt is matched against every caption of a dataset split by TF-IDF cosine similarity over
lightly stemmed words; a seeded draw among the best matches picks the clip whose features are
returned. It is the floor a trained prior has to beat on R-Precision, and it lets the sampler
app run before any prior exists.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mogeflow.motion.motion import Motion
from mogeflow.motion.skeleton import get_skeleton

_STOP_WORDS = frozenset(
    "a an the person someone man woman human figure he she they it his her their its and then "
    "while with of to in on at by is are was be being been as that this who which".split())
_WORD = re.compile(r"[a-z]+")


def caption_terms(text: str) -> list[str]:
    """Lower-cased content words with plural/tense endings stripped ("walks" -> "walk")."""
    terms = []
    for word in _WORD.findall(text.lower()):
        if word in _STOP_WORDS:
            continue
        for suffix in ("ing", "ed", "es", "s"):
            if word.endswith(suffix) and len(word) - len(suffix) >= 3:
                word = word[: -len(suffix)]
                break
        terms.append(word)
    return terms


@dataclass(frozen=True)
class Match:
    """A retrieved caption: its clip's index in the generator, the caption, the cosine score."""

    clip: int
    caption: str
    score: float


class RetrievalGenerator:
    """Returns the features of dataset clips whose captions best match the prompt.

    Args:
        source: a `MotionDataset` (its `split` samples are used), a list of samples with
            `.features` and `.texts`, or a list of (caption(s), features (T, D)) pairs.
        split: the dataset split to search when `source` is a dataset.
        top_k: a seed draws among the k best clips, weighted by score (seed-reproducible).
        skeleton, fps: of the features.

    Call it as a `generate_fn(captions, lengths, seed) -> list[(T_i, D)]` (lengths in frames;
    longer clips are cropped to a seeded window, shorter ones hold their last pose), or use
    `sample(...)` for `Motion`s with their retrieved captions and a length per clip.
    """

    def __init__(self, source, *, split: str = "train", top_k: int = 3,
                 skeleton: str = "humanml3d", fps: float | None = None):
        if top_k < 1:
            raise ValueError(f"top_k must be >= 1, got {top_k}")
        self.skeleton = get_skeleton(getattr(source, "skeleton", skeleton)).name
        self.fps = float(fps if fps is not None else getattr(source, "fps", None)
                         or get_skeleton(self.skeleton).fps)
        self.top_k = top_k
        self.features, self.captions, owners = [], [], []
        for item in (source.split(split) if hasattr(source, "split") else source):
            if hasattr(item, "features"):
                texts, feats = item.texts, item.features
            else:
                texts, feats = item
                texts = [texts] if isinstance(texts, str) else list(texts)
            feats = np.asarray(feats, dtype=np.float32)
            dim = get_skeleton(self.skeleton).feature_dim
            if feats.ndim != 2 or feats.shape[1] != dim or feats.shape[0] < 2:
                raise ValueError(f"clip {len(self.features)} has features {feats.shape}; "
                                 f"need (T >= 2, {dim})")
            for text in texts:
                self.captions.append(text)
                owners.append(len(self.features))
            self.features.append(feats)
        if not self.captions:
            raise ValueError("RetrievalGenerator needs at least one captioned clip")
        self._owner = np.array(owners)
        docs = [Counter(caption_terms(c)) for c in self.captions]
        vocab = sorted({t for d in docs for t in d})
        self._index = {t: i for i, t in enumerate(vocab)}
        df = np.zeros(len(vocab))
        for d in docs:
            for t in d:
                df[self._index[t]] += 1
        self._idf = np.log((1 + len(docs)) / (1 + df)) + 1.0
        self._matrix = np.stack([self._vector(d) for d in docs])

    def _vector(self, counts: Counter) -> np.ndarray:
        v = np.zeros(len(self._index))
        for term, n in counts.items():
            if term in self._index:
                v[self._index[term]] = 1.0 + np.log(n)
        v *= self._idf
        norm = np.linalg.norm(v)
        return v / norm if norm > 0 else v

    def query(self, prompt: str, k: int | None = None) -> list[Match]:
        """The k best clips for a prompt (one entry per clip, its best caption), best first.

        Raises ValueError when the prompt has no word any caption uses.
        """
        if not isinstance(prompt, str) or not prompt.strip():
            raise ValueError("the prompt is empty; describe a motion, e.g. 'a person walks "
                             "forward'")
        q = self._vector(Counter(caption_terms(prompt)))
        if not q.any():
            raise ValueError(f"no word of the prompt {prompt!r} occurs in the "
                             f"{len(self.captions)} dataset captions; try other words")
        scores = self._matrix @ q
        best: dict[int, int] = {}
        for i in np.argsort(-scores, kind="stable"):
            clip = int(self._owner[i])
            if clip not in best:
                best[clip] = int(i)
            if len(best) == (k or self.top_k):
                break
        return [Match(clip, self.captions[i], float(scores[i])) for clip, i in best.items()]

    def pick(self, prompt: str, seed: int) -> Match:
        """Seeded draw among the top-k matches, weighted by score."""
        matches = [m for m in self.query(prompt) if m.score > 0]
        weights = np.array([m.score for m in matches])
        rng = np.random.default_rng(seed)
        return matches[int(rng.choice(len(matches), p=weights / weights.sum()))]

    def fit_length(self, features: np.ndarray, length: int, seed: int) -> np.ndarray:
        """Crop (T, D) features to `length` frames at a seeded offset, or extend them by
        holding the last pose (zero velocities, feet in contact)."""
        t = features.shape[0]
        if length <= t:
            start = int(np.random.default_rng(seed).integers(0, t - length + 1))
            return features[start:start + length].copy()
        hold = np.repeat(features[-1:], length - t, axis=0)
        skel = get_skeleton(self.skeleton)
        j = skel.num_joints
        hold[:, 0:3] = 0.0
        vel = 4 + 9 * (j - 1)
        hold[:, vel:vel + 3 * j] = 0.0
        hold[:, -4:] = 1.0
        return np.concatenate([features, hold], axis=0)

    def __call__(self, captions: Sequence[str], lengths: np.ndarray, seed: int
                 ) -> list[np.ndarray]:
        """generate_fn: one (lengths[i], D) float32 feature array per caption."""
        lengths = np.asarray(lengths).reshape(-1)
        if len(lengths) != len(captions):
            raise ValueError(f"got {len(captions)} captions but {len(lengths)} lengths")
        out = []
        for i, (caption, length) in enumerate(zip(captions, lengths, strict=True)):
            if int(length) < 1:
                raise ValueError(f"length {int(length)} for caption {i}; lengths are frames >= 1")
            match = self.pick(caption, seed + i)
            out.append(self.fit_length(self.features[match.clip], int(length), seed + i))
        return out

    def sample(self, prompt: str, *, num_samples: int = 1, length: int | None = None,
               seed: int = 0) -> list[Motion]:
        """`num_samples` Motions for one prompt; `length` None keeps each clip's own length.
        Each Motion's meta names the retrieved caption and its score."""
        motions = []
        for i in range(num_samples):
            match = self.pick(prompt, seed + i)
            feats = self.features[match.clip]
            if length is not None:
                feats = self.fit_length(feats, int(length), seed + i)
            motions.append(Motion.from_features(
                feats, fps=self.fps, skeleton=self.skeleton, text=prompt,
                meta={"generator": "retrieval", "retrieved_caption": match.caption,
                      "score": round(match.score, 4), "seed": seed + i}))
        return motions
