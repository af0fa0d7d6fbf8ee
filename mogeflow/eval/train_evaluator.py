"""Train a text-motion evaluator on a dataset's train split, freeze it, cache it.

Objective (why not the original margin loss): the published evaluator was trained with a
margin-based contrastive loss on one matched and one shuffled pair per sample. Here each batch
uses a symmetric InfoNCE whose logits are negative *squared Euclidean distances*,
``logits[i, j] = -||t_i - m_j||^2 / temperature``. The ranking it optimises is exactly the one
R-Precision and MM-Dist measure (Euclidean, within a batch), and every sample sees all B-1
in-batch mismatches instead of one, which reaches a usable evaluator in far fewer CPU steps.
Pairs whose captions are identical are masked out of the negatives (they are not mismatches).
The distance scale is left to the network (a fixed temperature is equivalent to a learned one
for unnormalised embeddings), so absolute FID / MM-Dist values are comparable only between runs
of the same evaluator, as with the published one.

Inputs per step: a random caption of each sample, and the clip cropped to a multiple of 4
frames at a random offset of 0..3 frames (as the standard loaders do).

Training runs through the one loop, `mogeflow.training.fit` (resume, DDP, progress). Under DDP
each process embeds its shard and the loss sees the whole global batch (embeddings gathered with
their gradients), so the in-batch negatives, and the run, are those of one process (to float
precision with `dropout=0`; with dropout each process draws its own masks).

Script: ``python -m mogeflow.eval.train_evaluator --dataset builtin --size small --out DIR``.
"""

from __future__ import annotations

import argparse
import json
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
import torch.distributed.nn as dist_nn
import torch.nn.functional as F

from mogeflow.configs import config_to_dict
from mogeflow.data.split_cache import cache_root
from mogeflow.eval.evaluator import (
    INPUT_HANDLING,
    EvaluatorConfig,
    TextMotionEvaluator,
    random_unit_crop,
)
from mogeflow.eval.metrics import R_PRECISION_BATCH, retrieval_scores
from mogeflow.eval.words import WordVectors
from mogeflow.fingerprint import fingerprint_json, short
from mogeflow.training import (
    LoopConfig,
    StepOutput,
    TrainTask,
    fit,
    init_distributed,
    is_main,
    seed_everything,
)
from mogeflow.training.history import Panel

# the figure `mogeflow.training.plots.history_figure` draws of an evaluator run
HISTORY_PANELS = (Panel("contrastive loss", ("loss",), "InfoNCE"),
                  Panel("validation retrieval", ("val_R@1", "val_R@3"), "R-precision"))


@dataclass
class EvaluatorTrainConfig:
    """How an evaluator is trained (stored beside its weights)."""

    model: EvaluatorConfig = field(default_factory=EvaluatorConfig)
    steps: int = 1000
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    temperature: float = 2.0
    grad_clip: float = 1.0
    val_every: int = 250
    checkpoint_every: int = 250
    seed: int = 0


class _Pairs:
    """A split's samples with every caption encoded once (word vectors, POS one-hots)."""

    def __init__(self, samples, words: WordVectors, max_tokens: int):
        self.motions = [s.features for s in samples]
        self.caption_rows: list[list[int]] = []
        encoded, texts = [], []
        for s in samples:
            rows = []
            for c in s.captions:
                rows.append(len(encoded))
                encoded.append(words.encode(list(c.tokens), max_tokens))
                texts.append(c.text.strip().lower())
            self.caption_rows.append(rows)
        self.word_emb = np.stack([e[0] for e in encoded])
        self.pos = np.stack([e[1] for e in encoded])
        self.lengths = np.array([e[2] for e in encoded])
        _, self.text_ids = np.unique(np.array(texts), return_inverse=True)

    def __len__(self) -> int:
        return len(self.motions)

    def draw(self, idx: np.ndarray, rng: np.random.Generator, unit: int,
             random_crop: bool = True) -> tuple[np.ndarray, list[np.ndarray]]:
        """(caption row per sample, motion crop per sample) for samples `idx`."""
        rows = np.array([self.caption_rows[i][rng.integers(len(self.caption_rows[i]))]
                         for i in idx])
        crops = [random_unit_crop(self.motions[i], unit, rng) if random_crop
                 else self.motions[i] for i in idx]
        return rows, crops

    def inputs(self, rows: np.ndarray, crops: list[np.ndarray], model: TextMotionEvaluator):
        """Model inputs ((word_emb, pos, lengths), (motion, motion_len)) of drawn samples."""
        dev = model.device
        text = (torch.from_numpy(self.word_emb[rows]).to(dev),
                torch.from_numpy(self.pos[rows]).to(dev), torch.from_numpy(self.lengths[rows]))
        return text, model.motion_inputs(crops)

    def batch(self, idx: np.ndarray, rng: np.random.Generator, model: TextMotionEvaluator,
              random_crop: bool = True):
        rows, crops = self.draw(idx, rng, model.config.unit_length, random_crop)
        text, motion = self.inputs(rows, crops, model)
        return text, motion, torch.from_numpy(self.text_ids[rows])


class _Embeddings(torch.nn.Module):
    """The evaluator's two encoders behind one `forward`, the call DDP synchronises."""

    def __init__(self, evaluator: TextMotionEvaluator):
        super().__init__()
        self.evaluator = evaluator

    def forward(self, text, motion) -> tuple[torch.Tensor, torch.Tensor]:
        return self.evaluator.embed_text(*text), self.evaluator.embed_motion(*motion)


class EvaluatorTask(TrainTask):
    """The evaluator's part of a training run: caption/motion pairs, InfoNCE, retrieval."""

    name = "evaluator"

    def __init__(self, evaluator: TextMotionEvaluator, config: EvaluatorTrainConfig,
                 train: _Pairs, val: _Pairs | None, dataset_fingerprint: str):
        self.model, self.config, self.num_samples = _Embeddings(evaluator), config, len(train)
        self.train, self.val = train, val
        self._partners = {"dataset_fingerprint": dataset_fingerprint}

    def loss(self, model, step, sampler) -> StepOutput:
        evaluator = self.model.evaluator
        idx = sampler.global_indices(step).numpy()
        seed = int(torch.randint(0, 2**62, (1,), generator=sampler.step_generator(step)))
        rows, crops = self.train.draw(idx, np.random.default_rng(seed),
                                      evaluator.config.unit_length)
        local = sampler.shard(torch.arange(len(idx))).numpy()
        text, motion = self.train.inputs(rows[local], [crops[i] for i in local], evaluator)
        text_emb, motion_emb = model(text, motion)
        if sampler.world_size > 1:
            text_emb = torch.cat(dist_nn.all_gather(text_emb))
            motion_emb = torch.cat(dist_nn.all_gather(motion_emb))
        loss = contrastive_loss(text_emb, motion_emb, torch.from_numpy(self.train.text_ids[rows]),
                                self.config.temperature)
        return StepOutput(loss, {"loss": loss.detach()})

    def validate(self, model, step) -> dict:
        return (retrieval_on(model.evaluator, self.val, seed=self.config.seed) or {}
                if self.val is not None else {})

    def partners(self) -> dict[str, str]:
        return self._partners


def contrastive_loss(text_emb: torch.Tensor, motion_emb: torch.Tensor, text_ids: torch.Tensor,
                     temperature: float) -> torch.Tensor:
    """Symmetric InfoNCE on -squared distances; (B, E), (B, E), (B,) caption ids -> scalar."""
    logits = -torch.cdist(text_emb, motion_emb).pow(2) / temperature
    same = text_ids[:, None] == text_ids[None, :]
    same.fill_diagonal_(False)
    logits = logits.masked_fill(same.to(logits.device), float("-inf"))
    target = torch.arange(len(text_emb), device=logits.device)
    return 0.5 * (F.cross_entropy(logits, target) + F.cross_entropy(logits.T, target))


@torch.no_grad()
def retrieval_on(model: TextMotionEvaluator, pairs: _Pairs, seed: int) -> dict | None:
    """R@1/2/3 and MM-Dist on a split (one random caption per sample, seeded); None if < 32."""
    if len(pairs) < R_PRECISION_BATCH:
        return None
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(pairs))
    was_training = model.training
    model.eval()
    text_emb, motion_emb = [], []
    for s in range(0, len(order), 256):
        text, motion, _ = pairs.batch(order[s:s + 256], rng, model)
        text_emb.append(model.embed_text(*text))
        motion_emb.append(model.embed_motion(*motion))
    model.train(was_training)
    scores = retrieval_scores(torch.cat(text_emb), torch.cat(motion_emb))
    return {"R@1": scores.top_k[0], "R@2": scores.top_k[1], "R@3": scores.top_k[2],
            "MM-Dist": scores.mm_dist}


def for_dataset(config: EvaluatorTrainConfig, dataset) -> EvaluatorTrainConfig:
    """A copy of `config` with the feature layout (skeleton, width) of `dataset`."""
    model = replace(config.model, skeleton=dataset.skeleton.name,
                    feature_dim=int(dataset.feature_dim))
    return replace(config, model=model)


def _dataset_identity(dataset) -> dict:
    return {"name": getattr(dataset, "name", str(dataset)), "fingerprint": dataset.fingerprint}


def train_evaluator(dataset, config: EvaluatorTrainConfig | None = None, *,
                    out_dir: str | Path | None = None, resume: bool = True,
                    device: str | torch.device | None = "cpu", stop_at: int | None = None,
                    progress: bool = True) -> TextMotionEvaluator | None:
    """Train an evaluator on `dataset.split("train")`, freeze it and (if `out_dir`) save it.

    Args:
        dataset: a `mogeflow.data.MotionDataset` (features, captions with word/POS tokens,
            mean/std, fingerprint).
        config: training settings; the feature layout is taken from the dataset.
        out_dir: where ``evaluator.safetensors`` / ``evaluator.json`` (and, while training,
            the resumable ``checkpoint.pt`` and ``history.jsonl``) are written.
        resume: continue from ``out_dir/checkpoint.pt`` when present; False starts over.
        stop_at: checkpoint after this many steps and return None (continue by calling again).
    """
    config = for_dataset(config or EvaluatorTrainConfig(), dataset)
    ctx = init_distributed(device)
    seed_everything(config.seed)
    words = WordVectors.glove_6b_50d()
    model = TextMotionEvaluator(config.model, words, dataset.mean,
                                np.where(dataset.std > 0, dataset.std, 1.0),
                                dataset_fingerprint=dataset.fingerprint).to(ctx.device)
    train = _Pairs(dataset.split("train"), words, config.model.max_text_tokens)
    train_missing = words.missing_report()
    train_missing_count = sum(words.missing.values())
    if train_missing_count:
        warnings.warn(f"evaluator training captions: {train_missing}", stacklevel=2)
    val = _Pairs(dataset.split("val"), words, config.model.max_text_tokens) \
        if "val" in dataset.splits else None
    if len(train) < config.batch_size:
        raise ValueError(f"train split of {dataset.path} has {len(train)} samples, fewer than "
                         f"one batch of {config.batch_size}; lower batch_size")
    task = EvaluatorTask(model, config, train, val, dataset.fingerprint)
    result = fit(task, LoopConfig.of(config), out_dir, ctx=ctx, resume=resume, stop_at=stop_at,
                 progress=progress)
    if not result.finished:
        return None
    model.freeze()
    report = {
        "training": config_to_dict(config),
        "dataset": _dataset_identity(dataset),
        "train_samples": len(train),
        "missing_words": {"train_tokens": train_missing_count, "report": train_missing},
        "val": retrieval_on(model, val, seed=config.seed) if val else None,
        "train_retrieval": retrieval_on(model, train, seed=config.seed),
    }
    model.training_report = report
    if out_dir is not None and is_main():
        model.save(out_dir, extra={"report": report})
    return model


def evaluator_cache_key(dataset, config: EvaluatorTrainConfig) -> str:
    """Folder name of a cached evaluator: dataset name + short fingerprint of data and config."""
    fp = fingerprint_json({"dataset": dataset.fingerprint, "config": config_to_dict(config),
                           "input_handling": INPUT_HANDLING})
    return f"{getattr(dataset, 'name', 'dataset')}-{short(fp)}"


def load_evaluator(dataset, cache_dir: str | Path | None = None,
                   config: EvaluatorTrainConfig | None = None, *,
                   device: str | torch.device = "cpu", progress: bool = True
                   ) -> TextMotionEvaluator:
    """The evaluator of `dataset`: loaded from the cache, or trained on first use and cached.

    The cache folder is ``cache_dir`` (default ``$MOGEFLOW_CACHE/evaluators``) /
    ``evaluator_cache_key(dataset, config)``; an interrupted training resumes there.
    """
    config = for_dataset(config or EvaluatorTrainConfig(), dataset)
    base = Path(cache_dir) if cache_dir is not None else cache_root() / "evaluators"
    folder = base / evaluator_cache_key(dataset, config)
    if (folder / "evaluator.json").is_file():
        model = TextMotionEvaluator.load(folder, device=device)
    else:
        model = train_evaluator(dataset, config, out_dir=folder, device=device,
                                progress=progress)
    model.check_dataset(dataset.fingerprint, source=f"dataset {dataset.path}")
    return model


def evaluator_for(dataset, pretrained: str | None = None,
                  config: EvaluatorTrainConfig | None = None, *,
                  device: str | torch.device = "cpu", progress: bool = True
                  ) -> TextMotionEvaluator:
    """The pretrained evaluator `pretrained` ("builtin") when it was trained on `dataset`
    (the same corpus fingerprint), else `load_evaluator(dataset, config=config)`.

    A shipped evaluator makes a run's rows comparable with the committed benchmark's (they are
    scored through the same file), and skips training one; on any other corpus, a user's
    HumanML3D folder included, the evaluator is the dataset's own.
    """
    if pretrained is not None:
        from mogeflow.pretrained import pretrained_evaluator

        model = pretrained_evaluator(pretrained, device=device)
        if model.dataset_fingerprint == dataset.fingerprint:
            print(f"evaluator: the pretrained {pretrained!r} one ({short(model.fingerprint)}), "
                  f"trained on this corpus ({short(dataset.fingerprint)})")
            return model
        print(f"evaluator: the pretrained {pretrained!r} one was trained on corpus "
              f"{short(model.dataset_fingerprint)}, not on {dataset.name} "
              f"({short(dataset.fingerprint)}); using this dataset's own instead")
    return load_evaluator(dataset, config=config, device=device, progress=progress)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m mogeflow.eval.train_evaluator",
        description="Train the text-motion evaluator of a dataset and save it frozen.")
    parser.add_argument("--dataset", default="builtin",
                        help="'builtin' or a HumanML3D-layout folder")
    parser.add_argument("--size", default="small", help="built-in corpus size")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--steps", type=int, default=EvaluatorTrainConfig.steps)
    parser.add_argument("--batch-size", type=int, default=EvaluatorTrainConfig.batch_size)
    parser.add_argument("--lr", type=float, default=EvaluatorTrainConfig.lr)
    parser.add_argument("--seed", type=int, default=EvaluatorTrainConfig.seed)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    from mogeflow.data import load_dataset

    dataset = load_dataset(args.dataset, size=args.size)
    config = EvaluatorTrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr,
                                  seed=args.seed)
    model = train_evaluator(dataset, config, out_dir=args.out, device=args.device)
    print(json.dumps({"out": args.out, "fingerprint": model.fingerprint,
                      **model.training_report}, indent=2))


if __name__ == "__main__":
    main()
