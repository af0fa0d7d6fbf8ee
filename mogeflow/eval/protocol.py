"""The standard text-to-motion protocol: repeated, seeded scoring with 95% intervals.

Any model is scored through one interface, a `GenerateFn`:

    generate_fn(captions: list[str], lengths: np.ndarray (B,) frames, seed: int)
        -> list[np.ndarray (T_i, D) float32]    UNNORMALISED features, one per caption

(MoGeFlow and the baselines implement it). A model that rebuilds given motions (the tokenizer)
is wrapped in `Reconstruction`, which receives the same captions and lengths plus the real
motions of the draw, so it is scored by the same code path.

One repeat r (seed_r derived from `seed` and r, all recorded):
1. shuffle the split's samples with seed_r and keep whole batches of 32;
2. for each sample draw one of its captions and crop its motion to a multiple of 4 frames at a
   random offset (the real motion of this repeat);
3. real row: embed the real crops and their captions; generated rows: call each generate_fn
   per batch with the captions and the crop lengths, embed what it returns; every row gets
   the same seed per batch, so a row's scores do not depend on which rows are scored with it;
4. per row: R-Precision top-1/2/3 and MM-Dist over the batches of 32, FID against the Gaussian
   fit of a separate reference pass over the whole split (its own crops and captions, drawn
   once from `seed`), Diversity over 300 pairs; for generated rows MultiModality over
   `mm_prompts` prompts x 30 generations, 10 pairs;
5. per row: smoothness (`mogeflow.eval.smoothness`): raw and ~1 s averaged facing travel and
   their difference "jitter" (degrees per second), mean joint jerk (m/s^3), and for generated
   rows raw yaw travel and jerk as ratios to the real crops of the same repeat (the captions
   and lengths they were generated for): `yaw_travel_ratio`, `jerk_ratio`.
Each metric is reported as mean and 95% half-width 1.96 * std / sqrt(repeats) (std with ddof=0,
as the standard evaluation scripts compute it).
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from mogeflow.eval import metrics, smoothness
from mogeflow.eval.evaluator import TextMotionEvaluator, random_unit_crop
from mogeflow.motion.skeleton import get_skeleton

GenerateFn = Callable[[list[str], np.ndarray, int], list[np.ndarray]]

REAL_ROW = "real motion"
METRICS = ("R@1", "R@2", "R@3", "FID", "MM-Dist", "Diversity", "MultiModality")
HIGHER_IS_BETTER = {"R@1": True, "R@2": True, "R@3": True, "FID": False, "MM-Dist": False,
                    "Diversity": None, "MultiModality": None}
# Smoothness columns of `EvaluationResult.table` (every measure is in rows and the JSON).
SMOOTHNESS_COLUMNS = ("yaw_travel_ratio", "jitter", "jerk_ratio")


_REFERENCE, _REPEAT, _BATCH, _MULTIMODALITY = range(4)


def derived_seed(seed: int, *keys: int) -> int:
    """A 63-bit seed from SeedSequence([seed, *keys]): independent streams from one seed."""
    state = np.random.SeedSequence([seed, *keys]).generate_state(1, np.uint64)[0]
    return int(state >> np.uint64(1))


def repeat_seed(seed: int, repeat: int) -> int:
    """The seed of repeat `repeat` (shuffle, captions, crops, Diversity and MM pairs)."""
    return derived_seed(seed, _REPEAT, repeat)


class Reconstruction:
    """A `GenerateFn` that rebuilds the real motions it is given (e.g. tokenizer round trips).

    Args:
        reconstruct: list of (T_i, D) unnormalised features -> list of (T_i, D) features.

    The protocol passes the draw's real crops as `motions=`; MultiModality is not computed
    for it (a deterministic reconstruction of one motion has none).
    """

    def __init__(self, reconstruct: Callable[[list[np.ndarray]], list[np.ndarray]]):
        self.reconstruct = reconstruct

    def __call__(self, captions: list[str], lengths: np.ndarray, seed: int, *,
                 motions: list[np.ndarray] | None = None) -> list[np.ndarray]:
        if motions is None:
            raise ValueError("Reconstruction needs the real motions (motions=); it is called "
                             "by `evaluate`, which passes them")
        return self.reconstruct(list(motions))


def tokenizer_reconstruction(tokenizer, batch_size: int = 64) -> Reconstruction:
    """A `Reconstruction` through a frozen tokenizer's ``reconstruct((B, T, D), lengths)``.

    Motions are batched with zero padding; each result is cut to its length rounded down to
    the tokenizer's downsampling factor.
    """
    import torch

    def rebuild(motions: list[np.ndarray]) -> list[np.ndarray]:
        out = []
        for s in range(0, len(motions), batch_size):
            chunk = motions[s:s + batch_size]
            lengths = [m.shape[0] // tokenizer.downsample * tokenizer.downsample for m in chunk]
            padded = np.zeros((len(chunk), max(lengths), chunk[0].shape[1]), np.float32)
            for i, (m, n) in enumerate(zip(chunk, lengths, strict=True)):
                padded[i, :n] = m[:n]
            with torch.no_grad():
                rec = tokenizer.reconstruct(torch.from_numpy(padded), torch.tensor(lengths))
            rec = rec.cpu().numpy()
            out += [rec[i, :n] for i, n in enumerate(lengths)]
        return out

    return Reconstruction(rebuild)


@dataclass(frozen=True)
class Interval:
    """Mean and 95% half-width over repeats."""

    mean: float
    half_width: float

    def __str__(self) -> str:
        return f"{self.mean:.3f} ± {self.half_width:.3f}"

    def below(self, other: Interval) -> bool:
        """Whether this interval lies wholly below `other` (the two are apart, not touching)."""
        return self.mean + self.half_width < other.mean - other.half_width


def interval(values) -> Interval:
    """1.96 * std / sqrt(n) around the mean of per-repeat values."""
    v = np.asarray(values, dtype=np.float64)
    return Interval(float(v.mean()), float(1.96 * v.std() / math.sqrt(len(v))))


@dataclass
class EvaluationResult:
    """Per-repeat metric values of every row and the protocol that produced them.

    rows: row name -> metric -> list of per-repeat values (one per repeat).
    protocol: split, batch size, repeats, seeds, pair counts, fingerprints.
    """

    rows: dict[str, dict[str, list[float]]]
    protocol: dict
    notes: list[str] = field(default_factory=list)

    def summary(self) -> dict[str, dict[str, Interval]]:
        return {row: {m: interval(v) for m, v in values.items()}
                for row, values in self.rows.items()}

    def table(self) -> str:
        """A Markdown table of mean ± 95% half-width per row and metric.

        Smoothness columns: raw yaw travel and jerk as multiples of real motion's, and jitter
        (raw minus ~1 s averaged yaw travel, degrees per second).
        """
        summary = self.summary()
        cols = [m for m in METRICS + SMOOTHNESS_COLUMNS
                if any(m in r for r in summary.values())]
        head = "| row | " + " | ".join(cols) + " |"
        lines = [head, "|" + "---|" * (len(cols) + 1)]
        for row, values in summary.items():
            cells = [str(values[m]) if m in values else "-" for m in cols]
            lines.append(f"| {row} | " + " | ".join(cells) + " |")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {"protocol": self.protocol,
                "summary": {row: {m: asdict(iv) for m, iv in values.items()}
                            for row, values in self.summary().items()},
                "per_repeat": self.rows, "notes": self.notes}

    def save(self, path: str | Path) -> Path:
        """Write the result (protocol, summary, per-repeat values) as JSON."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return path

    def __str__(self) -> str:
        return self.table()


@dataclass
class _Draw:
    """One pass over a split: which samples, which caption, which crop."""

    samples: list
    tokens: list[list[str]]
    captions: list[str]
    motions: list[np.ndarray]

    @property
    def lengths(self) -> np.ndarray:
        return np.array([m.shape[0] for m in self.motions], dtype=np.int64)


def _draw(samples: list, order: np.ndarray, rng: np.random.Generator, unit: int) -> _Draw:
    chosen = [samples[i] for i in order]
    caps = [s.captions[int(rng.integers(len(s.captions)))] for s in chosen]
    motions = [random_unit_crop(s.features, unit, rng) for s in chosen]
    return _Draw(chosen, [list(c.tokens) for c in caps], [c.text for c in caps], motions)


def check_generated(motions: list, lengths: np.ndarray, feature_dim: int, who: str) -> list:
    """Validate what a generate_fn returned: one finite (T_i, D) array per caption."""
    if len(motions) != len(lengths):
        raise ValueError(f"{who} returned {len(motions)} motions for {len(lengths)} captions")
    out = []
    for i, m in enumerate(motions):
        m = np.asarray(m, dtype=np.float32)
        if m.ndim != 2 or m.shape[1] != feature_dim:
            raise ValueError(f"{who} motion {i} has shape {m.shape}; expected (T, {feature_dim})"
                             f" unnormalised features")
        if not np.isfinite(m).all():
            raise ValueError(f"{who} motion {i} contains NaN or inf")
        out.append(m)
    return out


def score_embeddings(text_emb: np.ndarray, motion_emb: np.ndarray,
                     reference: tuple[np.ndarray, np.ndarray], *, seed: int,
                     batch_size: int = metrics.R_PRECISION_BATCH,
                     diversity_pairs: int = metrics.DIVERSITY_PAIRS) -> dict[str, float]:
    """R@1/2/3, MM-Dist, FID against `reference` (mean, cov) and Diversity of one pass."""
    r = metrics.retrieval_scores(text_emb, motion_emb, batch_size=batch_size)
    return {"R@1": r.top_k[0], "R@2": r.top_k[1], "R@3": r.top_k[2],
            "FID": metrics.frechet_distance(*reference, *metrics.gaussian_stats(motion_emb)),
            "MM-Dist": r.mm_dist,
            "Diversity": metrics.diversity(motion_emb, seed=seed,
                                           pairs=min(diversity_pairs, len(motion_emb)))}


def _generate(fn: GenerateFn, captions: list[str], lengths: np.ndarray, seed: int,
              feature_dim: int, who: str, motions: list[np.ndarray]) -> list[np.ndarray]:
    extra = {"motions": motions} if isinstance(fn, Reconstruction) else {}
    return check_generated(fn(list(captions), np.asarray(lengths, np.int64), seed, **extra),
                           lengths, feature_dim, who)


def evaluate(generate_fn: GenerateFn | Mapping[str, GenerateFn] | None, dataset,
             split: str = "test", repeats: int = 20, seed: int = 0, *,
             evaluator: TextMotionEvaluator, name: str = "generated",
             batch_size: int = metrics.R_PRECISION_BATCH,
             diversity_pairs: int = metrics.DIVERSITY_PAIRS, mm_prompts: int = 96,
             mm_samples: int = 30, mm_pairs: int = metrics.MULTIMODALITY_PAIRS,
             include_real: bool = True, allow_mismatch: bool = False,
             progress: bool = True) -> EvaluationResult:
    """Score one or more generators (and the real motions) on a split of `dataset`.

    Args:
        generate_fn: a `GenerateFn`, a mapping row name -> `GenerateFn`, or None (real row only).
        dataset: a `mogeflow.data.MotionDataset`.
        evaluator: the frozen evaluator (`load_evaluator(dataset)` gives the dataset's own,
            training and caching it on first use: an explicit step, never done here).
        name: row name when `generate_fn` is a single function.
        diversity_pairs: 300 in the standard protocol; a split with fewer samples uses all.
        mm_prompts: prompts for MultiModality (0 skips it); each gets `mm_samples` generations.
        allow_mismatch: score a dataset other than the evaluator's training dataset.

    Returns an `EvaluationResult`; `result.table()` prints it, `result.save(path)` writes JSON.
    """
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    if evaluator is None:
        raise TypeError("evaluate needs a frozen evaluator (evaluator=None given); load the "
                        "dataset's own with mogeflow.eval.train_evaluator.load_evaluator(dataset)")
    evaluator.check_dataset(dataset.fingerprint, source=f"dataset {dataset.path}",
                            allow_mismatch=allow_mismatch)
    generators = ({} if generate_fn is None else dict(generate_fn)
                  if isinstance(generate_fn, Mapping) else {name: generate_fn})
    samples = dataset.split(split)
    n_used = len(samples) // batch_size * batch_size
    if n_used == 0:
        raise ValueError(f"split {split!r} of {dataset.path} has {len(samples)} samples, fewer "
                         f"than one batch of {batch_size}")
    unit, dim = evaluator.config.unit_length, evaluator.config.feature_dim
    skeleton = evaluator.config.skeleton
    notes = []
    if n_used < len(samples):
        notes.append(f"{len(samples) - n_used} of {len(samples)} samples left out of each repeat "
                     f"(the last incomplete batch of {batch_size}, as the standard protocol does)")
    pairs = min(diversity_pairs, n_used)
    if pairs < diversity_pairs:
        notes.append(f"Diversity over {pairs} pairs (the split has fewer than "
                     f"{diversity_pairs} samples)")
    if mm_prompts > n_used:
        notes.append(f"MultiModality over {n_used} prompts (asked for {mm_prompts}; the split "
                     f"has only {n_used} samples per repeat)")
        mm_prompts = n_used

    missing_before = Counter(evaluator.words.missing)
    reference_rng = np.random.default_rng(derived_seed(seed, _REFERENCE))
    reference = _draw(samples, np.arange(len(samples)), reference_rng, unit)
    reference_stats = metrics.gaussian_stats(evaluator.encode_motions(reference.motions))

    rows: dict[str, dict[str, list[float]]] = {}
    if include_real:
        rows[REAL_ROW] = {m: [] for m in METRICS[:-1] + smoothness.ABSOLUTE}
    for row, fn in generators.items():
        with_mm = mm_prompts and not isinstance(fn, Reconstruction)
        rows[row] = {m: [] for m in (METRICS if with_mm else METRICS[:-1])
                     + smoothness.ABSOLUTE + smoothness.RATIOS}
    seeds = [repeat_seed(seed, r) for r in range(repeats)]
    for r in tqdm(range(repeats), desc="repeats", disable=not progress):
        rng = np.random.default_rng(seeds[r])
        draw = _draw(samples, rng.permutation(len(samples))[:n_used], rng, unit)
        text_emb = evaluator.encode_texts(draw.tokens)
        real_smoothness = smoothness.smoothness_scores(draw.motions, skeleton)
        if include_real:
            scores = score_embeddings(text_emb, evaluator.encode_motions(draw.motions),
                                      reference_stats, seed=seeds[r], batch_size=batch_size,
                                      diversity_pairs=pairs)
            scores.update(real_smoothness)
            for m, v in scores.items():
                rows[REAL_ROW][m].append(v)
        mm_idx = rng.choice(n_used, mm_prompts, replace=False) if mm_prompts else None
        for row, fn in generators.items():
            generated = []
            for b in range(0, n_used, batch_size):
                sl = slice(b, b + batch_size)
                generated += _generate(fn, draw.captions[sl], draw.lengths[sl],
                                       derived_seed(seed, _BATCH, r, b), dim, row,
                                       draw.motions[sl])
            scores = score_embeddings(text_emb, evaluator.encode_motions(generated),
                                      reference_stats, seed=seeds[r], batch_size=batch_size,
                                      diversity_pairs=pairs)
            if mm_idx is not None and "MultiModality" in rows[row]:
                per_prompt = []
                for p, i in enumerate(mm_idx):
                    clips = _generate(fn, [draw.captions[i]] * mm_samples,
                                      np.full(mm_samples, draw.lengths[i]),
                                      derived_seed(seed, _MULTIMODALITY, r, p), dim,
                                      row, [draw.motions[i]] * mm_samples)
                    per_prompt.append(evaluator.encode_motions(clips))
                scores["MultiModality"] = metrics.multimodality(np.stack(per_prompt),
                                                                seed=seeds[r], pairs=mm_pairs)
            smooth = smoothness.smoothness_scores(generated, skeleton)
            scores.update(smooth)
            scores.update(smoothness.smoothness_ratios(smooth, real_smoothness))
            for m, v in scores.items():
                rows[row][m].append(v)

    missing = evaluator.words.missing - missing_before
    if missing:
        notes.append(f"{len(missing)} distinct caption word(s) not in {evaluator.words.source} "
                     f"were encoded as 'unk': " + ", ".join(
                         f"{w} ({n})" for w, n in missing.most_common(20)))
    protocol = {
        "split": split, "samples_in_split": len(samples), "samples_per_repeat": n_used,
        "batch_size": batch_size, "repeats": repeats, "seed": seed, "repeat_seeds": seeds,
        "seed_rule": "SeedSequence([seed, *keys]).generate_state(1, uint64) >> 1 with keys "
                     "reference pass (0,), repeat r (1, r), every generator's batch starting "
                     "at sample b (2, r, b), MultiModality prompt p (3, r, p)",
        "diversity_pairs": pairs, "mm_prompts": mm_prompts, "mm_samples": mm_samples,
        "mm_pairs": mm_pairs, "unit_length": unit, "interval": "1.96*std/sqrt(repeats)",
        "smoothness": {"skeleton": skeleton, "window_frames": smoothness.smoothing_window(
            get_skeleton(skeleton).fps), "ratios_to": "the real crops of the same repeat"},
        "dataset": {"name": getattr(dataset, "name", None), "path": str(dataset.path),
                    "fingerprint": dataset.fingerprint},
        "evaluator": {"fingerprint": evaluator.fingerprint,
                      "trained_on": evaluator.dataset_fingerprint,
                      "allow_mismatch": allow_mismatch},
        "rows": list(rows),
        "missing_words": dict(missing.most_common()),
    }
    return EvaluationResult(rows, protocol, notes)
