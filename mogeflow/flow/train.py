"""Training the prior: rectified flow in normalised codebook space, conditioned on text.

Recipe per step (all random draws come from the step's generator for the GLOBAL batch, then
each DDP rank takes its shard, so N processes train exactly what one process trains):
  1. pick the batch's clips and, per clip, one of its captions; with p = cond_dropout replace
     the caption by "" (the unconditional input for guidance);
  2. x_1 = frozen codebook embeddings of the clip's codes, normalised per group and dim;
     x_0 ~ N(0, I), t ~ U(0, 1); x_t and the target dx_t = x_1 - x_0 from the rectified path;
  3. loss = mean squared error of v_theta(x_t, t, text) against dx_t over valid latent frames
     (mean over frames and dims), plus the length predictor's cross-entropy on the pooled
     text (its own parameters; no gradient reaches the vector field through it);
  4. AdamW (0.9, 0.95), weight decay 0.01, linear warm-up then cosine, clip grad-norm 1,
     EMA of the weights with decay min(ema_decay, (1 + step) / (10 + step)) (the EMA copy is
     what validation and sampling use).
Checkpoints, EMA, resume, DDP and the progress bar come from `mogeflow.training`.
"""

from __future__ import annotations

import argparse
import copy
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F

from mogeflow.configs import config_to_dict
from mogeflow.fingerprint import check_fingerprint
from mogeflow.flow.codespace import CodeSpace
from mogeflow.flow.length import length_to_class
from mogeflow.flow.model import VELOCITY_HEADS, FlowFieldConfig, preset_config
from mogeflow.flow.path import RectifiedPath
from mogeflow.flow.prior import FlowPrior, save_prior
from mogeflow.text.cache import CaptionEmbeddingCache
from mogeflow.text.encoders import UNCONDITIONAL, TextEncoder, TextEncoderConfig, build_text_encoder
from mogeflow.training import (
    EMA,
    GlobalBatchSampler,
    Progress,
    append_jsonl,
    init_distributed,
    is_main,
    load_checkpoint,
    lr_at,
    save_checkpoint,
    set_lr,
    unwrap,
    wrap_ddp,
)

CHECKPOINT = "checkpoint.pt"
HISTORY = "history.jsonl"
PRIOR_DIR = "prior"


@dataclass
class FlowTrainConfig:
    """Everything a prior training run needs (stored in its checkpoint and prior folder).

    Defaults are the paper's (lr 1e-4, warm-up 2000, batch 64, EMA 0.9999); `for_preset`
    gives the short-run settings used for the `tiny` and `cpu` presets.
    """

    preset: str = "cpu"
    field_config: FlowFieldConfig | None = None
    text: TextEncoderConfig = field(default_factory=TextEncoderConfig)
    steps: int = 3000
    batch_size: int = 64
    lr: float = 1e-4
    min_lr_ratio: float = 0.1
    warmup_steps: int = 2000
    weight_decay: float = 0.01
    betas: tuple[float, float] = (0.9, 0.95)
    grad_clip: float = 1.0
    ema_decay: float = 0.9999
    cond_dropout: float = 0.1
    length_weight: float = 0.1
    val_every: int = 250
    val_batches: int = 4
    checkpoint_every: int = 500
    log_every: int = 10
    seed: int = 0

    @classmethod
    def for_preset(cls, preset: str, **overrides) -> FlowTrainConfig:
        """Settings for short CPU runs of the small presets; the paper's for S/B/M/L."""
        short = {"tiny": dict(lr=1e-3, warmup_steps=20, ema_decay=0.99, batch_size=16,
                              steps=200, val_every=50, checkpoint_every=100),
                 # 3000 steps: 23 min on one idle core (0.45 s/step measured). lr 1e-3: the
                 # validation loss at 750 steps is 0.594 against 0.674 with 4e-4, which needs
                 # 1750 steps to get there
                 "cpu": dict(lr=1e-3, warmup_steps=200, ema_decay=0.999, batch_size=64,
                             steps=3000)}
        # the field's architecture is resolved here, not at training time, so that a config
        # (and every cache keyed by it) says which head and sizes it trains
        overrides.setdefault("field_config", preset_config(preset))
        return cls(preset=preset, **{**short.get(preset, {}), **overrides})


@dataclass
class CodeCaptionSet:
    """Code sequences of a split with their captions (what the prior trains on).

    Attributes:
        names: sample names.
        codes: per sample (T_i / 4, P) int64 tokenizer codes.
        captions: per sample, its captions (at least one each).
    """

    names: list[str]
    codes: list[np.ndarray]
    captions: list[list[str]]

    def __post_init__(self) -> None:
        if not (len(self.names) == len(self.codes) == len(self.captions)) or not self.names:
            raise ValueError(f"CodeCaptionSet needs equal, non-empty names/codes/captions, got "
                             f"{len(self.names)}/{len(self.codes)}/{len(self.captions)}")
        empty = [n for n, c in zip(self.names, self.captions, strict=True) if not c]
        if empty:
            raise ValueError(f"samples without captions: {empty[:5]} ({len(empty)} in all)")

    def __len__(self) -> int:
        return len(self.names)

    @classmethod
    def from_export(cls, codes_path: str | Path, dataset, tokenizer) -> CodeCaptionSet:
        """Codes from `FrozenTokenizer.export_codes` joined with the dataset's captions.

        Refuses an export written by another tokenizer or for another dataset.
        """
        from mogeflow.tokenizer.frozen import load_codes

        export = load_codes(codes_path, tokenizer)
        check_fingerprint(export.dataset_fingerprint, dataset.fingerprint, what="dataset",
                          expected_from=f"code export {codes_path}",
                          actual_from=f"dataset {dataset.name}")
        texts = {s.name: s.texts for s in dataset.split(export.split)}
        missing = [n for n in export.names if n not in texts]
        if missing:
            raise ValueError(f"code export {codes_path} names {len(missing)} samples that "
                             f"split {export.split!r} of {dataset.name} lacks: {missing[:5]}")
        return cls(list(export.names), list(export.codes), [texts[n] for n in export.names])

    @property
    def latent_lengths(self) -> np.ndarray:
        return np.array([len(c) for c in self.codes], dtype=np.int64)

    def all_captions(self) -> list[str]:
        return sorted({c for caps in self.captions for c in caps})


@dataclass
class Batch:
    """One (shard of a) training batch. x_0, x_1 (B, T, P, D); t (B,); frame_mask (B, T)."""

    x_0: torch.Tensor
    x_1: torch.Tensor
    t: torch.Tensor
    frame_mask: torch.Tensor
    text: dict[str, torch.Tensor]
    length_pooled: torch.Tensor
    length_class: torch.Tensor
    valid_frames_global: int


class BatchMaker:
    """Turns (step, sampler) into a `Batch`, drawing everything for the global batch."""

    def __init__(self, data: CodeCaptionSet, tokenizer, space: CodeSpace,
                 cache: CaptionEmbeddingCache, cond_dropout: float, device: torch.device):
        self.data, self.tokenizer, self.space, self.cache = data, tokenizer, space, cache
        self.cond_dropout, self.device = cond_dropout, device
        self.lengths = torch.from_numpy(data.latent_lengths)

    def make(self, indices: torch.Tensor, g: torch.Generator, shard) -> Batch:
        b = len(indices)
        lengths = self.lengths[indices]
        n = int(lengths.max())
        p, d = self.space.num_groups, self.space.group_dim
        pick = torch.rand(b, generator=g)
        drop = torch.rand(b, generator=g) < self.cond_dropout
        x_0 = torch.randn(b, n, p, d, generator=g)
        t = torch.rand(b, generator=g)
        valid_global = int(lengths.sum())

        local = shard(torch.arange(b))
        codes = torch.zeros(len(local), n, p, dtype=torch.long)
        true_caps, used_caps = [], []
        for row, j in enumerate(local.tolist()):
            i = int(indices[j])
            codes[row, :lengths[j]] = torch.from_numpy(self.data.codes[i])
            caps = self.data.captions[i]
            caption = caps[min(int(pick[j] * len(caps)), len(caps) - 1)]
            true_caps.append(caption)
            used_caps.append(UNCONDITIONAL if drop[j] else caption)
        mask = torch.arange(n)[None] < lengths[local][:, None]
        dev = self.device
        x_1 = self.space.endpoints(self.tokenizer, codes.to(dev))
        text = {k: v.to(dev) for k, v in self.cache.lookup(used_caps).as_conditions().items()}
        return Batch(x_0=x_0[local].to(dev), x_1=x_1, t=t[local].to(dev),
                     frame_mask=mask.to(dev), text=text,
                     length_pooled=self.cache.lookup(true_caps).pooled.to(dev),
                     length_class=length_to_class(4 * lengths[local]).to(dev),
                     valid_frames_global=valid_global)


def losses(model: torch.nn.Module, batch: Batch, world: int = 1
           ) -> tuple[torch.Tensor, torch.Tensor]:
    """(flow loss, length loss) of one batch shard.

    The flow loss is normalised by the GLOBAL number of valid frames (times the world size,
    since DDP averages gradients), so a sharded step equals the single-process step.
    """
    s = RectifiedPath().sample(batch.x_0, batch.x_1, batch.t)
    v, logits = model(s.x_t, s.t, **batch.text, frame_mask=batch.frame_mask,
                      length_pooled=batch.length_pooled)
    err = (v - s.dx_t).pow(2).mean(dim=(-1, -2))
    flow = (err * batch.frame_mask).sum() * world / batch.valid_frames_global
    return flow, F.cross_entropy(logits, batch.length_class)


@torch.no_grad()
def validation_losses(model: FlowPrior, maker: BatchMaker, config: FlowTrainConfig) -> dict:
    """Mean flow loss, length accuracy and length error (frames) on fixed validation draws."""
    model.eval()
    g = torch.Generator().manual_seed(config.seed + 99_991)
    n = len(maker.data)
    flow, acc, err, count = 0.0, 0.0, 0.0, 0
    for k in range(config.val_batches):
        indices = torch.arange(k * config.batch_size, (k + 1) * config.batch_size) % n
        batch = maker.make(indices, g, lambda v: v)
        f, _ = losses(model, batch)
        pred = model.length(batch.length_pooled).argmax(-1)
        flow += float(f)
        acc += float((pred == batch.length_class).float().mean())
        err += float((pred - batch.length_class).abs().float().mean()) * 4
        count += 1
    return {"val_flow": flow / count, "val_length_acc": acc / count,
            "val_length_err_frames": err / count}


def train_flow(tokenizer, train: CodeCaptionSet, val: CodeCaptionSet, config: FlowTrainConfig,
               out_dir: str | Path, *, text_encoder: TextEncoder | None = None,
               cache_dir: str | Path | None = None, resume: bool = True,
               device: str | torch.device | None = None,
               evaluate: Callable[[FlowPrior, CodeSpace, int], dict] | None = None,
               stop_at: int | None = None, tokenizer_dir: str | Path | None = None,
               progress: bool = True) -> Path | None:
    """Train (or resume) a prior; returns the exported prior folder `<out_dir>/prior`.

    With `stop_at`, the run checkpoints after that many steps and returns None (a time-boxed
    job; calling again with resume=True continues bit-identically).

    Args:
        tokenizer: the frozen tokenizer whose codes `train`/`val` hold (moved to the device).
        out_dir: gets `checkpoint.pt` (resumable, atomic), `history.jsonl` (metrics per log
            step) and `prior/` (EMA weights + config).
        text_encoder: built from `config.text` when None.
        cache_dir: caption-embedding cache folder (default `<out_dir>/text_cache`).
        resume: continue from `<out_dir>/checkpoint.pt` when it exists.
        evaluate: optional `f(ema_prior, code_space, step) -> metrics` run at validation
            time on the main process (e.g. a quick R@3 / FID with the frozen evaluator).
        tokenizer_dir: the tokenizer's folder, recorded in the prior so that
            `MoGeFlowPipeline.from_pretrained(prior_dir)` finds it.
    """
    out_dir = Path(out_dir)
    ctx = init_distributed(device)
    dev = ctx.device
    field_config = config.field_config or preset_config(config.preset)
    encoder = text_encoder or build_text_encoder(config.text)
    space = CodeSpace.from_tokenizer(tokenizer).to(dev)
    if hasattr(tokenizer, "to"):
        tokenizer.to(dev)  # code lookups on the training device
    codebooks = space.flow_codebooks(tokenizer)  # (P, K, D): the sizes the field must match
    p, k, d = codebooks.shape
    field_config = replace(field_config, num_groups=p, group_dim=d, num_codes=k,
                           text_dim=encoder.dim, pooled_dim=encoder.pooled_dim)
    config = FlowTrainConfig(**{**vars(config), "field_config": field_config})

    cache = CaptionEmbeddingCache(cache_dir or out_dir / "text_cache", encoder)
    if is_main():
        cache.add(train.all_captions() + val.all_captions() + [UNCONDITIONAL])
    if ctx.distributed:
        dist.barrier()
        cache = CaptionEmbeddingCache(cache.root, encoder)

    torch.manual_seed(config.seed)
    model = wrap_ddp(FlowPrior(field_config, codebooks if field_config.velocity_head ==
                               "codebook" else None), ctx)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, betas=config.betas,
                                  weight_decay=config.weight_decay)
    ema = EMA(model, decay=config.ema_decay)
    sampler = GlobalBatchSampler(len(train), config.batch_size, seed=config.seed,
                                 rank=ctx.rank, world_size=ctx.world_size)
    fingerprints = {"tokenizer_fingerprint": tokenizer.fingerprint,
                    "text_fingerprint": encoder.fingerprint}
    start = 0
    ckpt_path = out_dir / CHECKPOINT
    if resume and ckpt_path.exists():
        ckpt = load_checkpoint(ckpt_path, model=model, optimizer=optimizer, ema=ema,
                               map_location=dev)
        for key, what in (("tokenizer_fingerprint", "tokenizer"),
                          ("text_fingerprint", "text encoder")):
            check_fingerprint(ckpt.extra[key], fingerprints[key], what=what,
                              expected_from=f"the checkpoint {ckpt_path}",
                              actual_from=f"the {what} passed to train_flow")
        if ckpt.config != config_to_dict(config):
            raise ValueError(f"{ckpt_path} was written with other FlowTrainConfig settings; "
                             f"resume with the same settings or use another out_dir (its "
                             f"settings: {ckpt.config})")
        start = ckpt.step

    maker = BatchMaker(train, tokenizer, space, cache, config.cond_dropout, dev)
    val_maker = BatchMaker(val, tokenizer, space, cache, 0.0, dev)
    ema_model = copy.deepcopy(unwrap(model))

    def checkpoint(step: int) -> None:
        save_checkpoint(ckpt_path, model=model, step=step, config=config,
                        optimizer=optimizer, ema=ema, extra=fingerprints)

    bar = Progress(total=config.steps, initial=start, desc="flow prior",
                   disable=not (progress and is_main()))
    end = config.steps if stop_at is None else min(stop_at, config.steps)
    for step in range(start, end):
        model.train()
        set_lr(optimizer, lr_at(step, base_lr=config.lr, warmup_steps=config.warmup_steps,
                                total_steps=config.steps, min_lr_ratio=config.min_lr_ratio))
        batch = maker.make(sampler.global_indices(step), sampler.step_generator(step),
                           sampler.shard)
        flow, length = losses(model, batch, ctx.world_size)
        optimizer.zero_grad(set_to_none=True)
        (flow + config.length_weight * length).backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        # EMA warm-up: a short run's average must not keep the zero-initialised start
        ema.decay = min(config.ema_decay, (1 + step) / (10 + step))
        ema.update(model)
        done = step + 1
        bar.step(flow=float(flow.detach()), length=float(length.detach()))
        record = {}
        if done % config.log_every == 0 or done == config.steps:
            record = {"step": done, "flow": float(flow.detach()), "length": float(length.detach()),
                      "grad_norm": float(grad_norm), "lr": optimizer.param_groups[0]["lr"]}
        if is_main() and (done % config.val_every == 0 or done == config.steps):
            ema.copy_to(ema_model)
            record = {"step": done, **record, **validation_losses(ema_model, val_maker, config)}
            if evaluate is not None:
                record.update(evaluate(ema_model, space, done))
            bar.write(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                               for k, v in record.items()))
        if record:
            append_jsonl(out_dir / HISTORY, record)
        if done % config.checkpoint_every == 0 or done in (config.steps, end):
            checkpoint(done)
    bar.close()
    if end < config.steps:
        return None

    ema.copy_to(ema_model)
    if is_main():
        save_prior(out_dir / PRIOR_DIR, ema_model, space, text_config=config.text,
                   train=config_to_dict(config), tokenizer_dir=tokenizer_dir, **fingerprints)
    if ctx.distributed:
        dist.barrier()
    return out_dir / PRIOR_DIR


def _parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m mogeflow.flow.train",
                                description="Train the MoGeFlow prior on a frozen tokenizer "
                                            "(torchrun --nproc_per_node=N for DDP).")
    p.add_argument("--tokenizer-dir", required=True, help="a frozen tokenizer folder")
    p.add_argument("--dataset", default="builtin", help="'builtin' or a HumanML3D-layout folder")
    p.add_argument("--size", default="small", help="built-in corpus size (tiny/small/full)")
    p.add_argument("--codes-dir", help="folder with train.npz/val.npz code exports "
                                       "(default OUT/codes, written when missing)")
    p.add_argument("--preset", default="cpu", help="tiny / cpu / S / B / M / L")
    p.add_argument("--steps", type=int, help="optimiser steps (default: the preset's)")
    p.add_argument("--batch-size", type=int, help="global batch (default: the preset's)")
    p.add_argument("--lr", type=float, help="peak learning rate (default: the preset's)")
    p.add_argument("--velocity-head", choices=VELOCITY_HEADS,
                   help="the field's output head (default: the preset's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--text", default="minilm", choices=("minilm", "clip"))
    p.add_argument("--clip-path", default="", help="local CLIP weights for --text clip")
    p.add_argument("--out", required=True, help="output folder (checkpoint, history, prior/)")
    p.add_argument("--no-resume", action="store_true",
                   help="start over even when OUT holds a checkpoint")
    p.add_argument("--device", help="cpu / cuda (default: cuda when available)")
    return p.parse_args(argv)


def main(argv=None) -> None:
    from mogeflow.data import load_dataset
    from mogeflow.tokenizer.frozen import FrozenTokenizer
    from mogeflow.training import shutdown_distributed

    args = _parse(argv)
    init_distributed(args.device)  # before rank 0 exports the codes the others wait for
    overrides = {k: v for k, v in {"steps": args.steps, "batch_size": args.batch_size,
                                   "lr": args.lr}.items() if v is not None}
    if args.velocity_head:
        overrides["field_config"] = preset_config(args.preset, velocity_head=args.velocity_head)
    config = FlowTrainConfig.for_preset(
        args.preset, seed=args.seed,
        text=TextEncoderConfig(kind=args.text, clip_path=args.clip_path), **overrides)
    dataset = load_dataset(args.dataset, size=args.size, progress=is_main())
    tokenizer = FrozenTokenizer.load(args.tokenizer_dir)
    codes = Path(args.codes_dir) if args.codes_dir else Path(args.out) / "codes"
    if is_main():
        for split in ("train", "val"):
            if not (codes / f"{split}.npz").exists():
                tokenizer.export_codes(dataset, split, codes / f"{split}.npz")
    if dist.is_initialized():
        dist.barrier()
    sets = [CodeCaptionSet.from_export(codes / f"{s}.npz", dataset, tokenizer)
            for s in ("train", "val")]
    prior_dir = train_flow(tokenizer, *sets, config, args.out, resume=not args.no_resume,
                           device=args.device, tokenizer_dir=args.tokenizer_dir)
    if is_main():
        print(f"prior written to {prior_dir}", flush=True)
    shutdown_distributed()


if __name__ == "__main__":
    main()
