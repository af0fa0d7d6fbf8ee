"""Training the prior: rectified flow in normalised codebook space, conditioned on text.

Recipe per step (all random draws come from the step's generator for the GLOBAL batch, then
each DDP rank takes its shard, so N processes train exactly what one process trains):
  1. pick the batch's clips and, per clip, one of its captions; with p = cond_dropout replace
     the caption by "" (the unconditional input for guidance);
  2. x_1 = frozen codebook embeddings of the clip's codes, normalised per group and dim;
     x_0 ~ N(0, I), t ~ U(0, 1); x_t and the target dx_t = x_1 - x_0 from the rectified path;
  3. loss = mean squared error of v_theta(x_t, t, text) against dx_t over valid latent frames
     (mean over frames and dims), plus the length predictor's cross-entropy on the pooled
     text (its own parameters; no gradient reaches the vector field through it); the recipe
     levers of `FlowTrainConfig` (time sampling, endpoint weighting, code cross-entropy)
     change this step only; a `self_condition` field gets, on a random half of the steps,
     its own endpoint estimate from a first pass without gradient as an extra input;
  4. AdamW (0.9, 0.95), weight decay 0.01, linear warm-up then cosine, clip grad-norm 1,
     EMA of the weights with decay min(ema_decay, (1 + step) / (10 + step)) (the EMA copy is
     what validation and sampling use).
The loop itself (optimiser, schedule, EMA, validation, checkpoints, resume, DDP, progress) is
`mogeflow.training.fit`; this module supplies the batches, the loss and the validation.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import torch
import torch.distributed as dist
import torch.nn.functional as F

from mogeflow.configs import config_to_dict
from mogeflow.flow.code_captions import CodeCaptionSet, code_caption_sets
from mogeflow.flow.codespace import CodeSpace
from mogeflow.flow.length import length_to_class, min_frames_for
from mogeflow.flow.model import VELOCITY_HEADS, FlowFieldConfig, preset_config
from mogeflow.flow.path import RectifiedPath
from mogeflow.flow.prior import FlowPrior, save_prior
from mogeflow.text.cache import CaptionEmbeddingCache, caption_cache
from mogeflow.text.encoders import UNCONDITIONAL, TextEncoder, TextEncoderConfig, build_text_encoder
from mogeflow.training import LoopConfig, StepOutput, TrainTask, fit, init_distributed, is_main
from mogeflow.training.history import Panel

PRIOR_DIR = "prior"


# the figure `mogeflow.training.plots.history_figure` draws of a prior run
HISTORY_PANELS = (Panel("flow matching loss", ("flow", "val_flow"), "flow MSE", log=True),
                  Panel("length predictor", ("length",), "cross-entropy"))


TIME_SAMPLINGS = ("uniform", "logit_normal")
LOSS_WEIGHTINGS = ("velocity", "endpoint")
SELF_CONDITION_RATE = 0.5  # share of training steps that self-condition (Analog Bits' 50%)


@dataclass
class FlowTrainConfig:
    """Everything a prior training run needs (stored in its checkpoint and prior folder).

    Defaults are the paper's (lr 1e-4, warm-up 2000, batch 64, EMA 0.9999, t ~ U(0, 1), the
    flow-only velocity MSE); `for_preset` gives the short-run settings used for the `tiny`
    and `cpu` presets.

    Recipe levers (each off by default, i.e. the paper's):
        time_sampling: "uniform", or "logit_normal": t = sigmoid(time_loc + time_scale * n),
            n ~ N(0, 1) (time_loc > 0 shifts training towards t = 1, where codes are decided).
        loss_weighting: "velocity" (the paper's MSE on v), or "endpoint": each sample's error
            times (1 - t)^2, i.e. the MSE of the implied endpoint x_t + (1 - t) v against x_1,
            which does not let the t -> 1 end dominate the loss.
        code_ce_weight: weight of a cross-entropy of the codebook head's logits against the
            true code of each (frame, group): a departure from the paper's flow-only loss.
        code_ce_smoothing: tau > 0 spreads that cross-entropy's target over the group's codes
            by codebook geometry, softmax(-d^2 / tau) with d^2 the mean squared per-dim
            distance to the true code in the flow's normalised space (`code_targets`), so a
            near miss that decodes alike costs less than a far one; 0 = the one-hot target.
    """

    def __post_init__(self) -> None:
        if self.time_sampling not in TIME_SAMPLINGS:
            raise ValueError(f"time_sampling must be one of {TIME_SAMPLINGS}, got "
                             f"{self.time_sampling!r}")
        if self.loss_weighting not in LOSS_WEIGHTINGS:
            raise ValueError(f"loss_weighting must be one of {LOSS_WEIGHTINGS}, got "
                             f"{self.loss_weighting!r}")
        if not self.time_scale > 0:
            raise ValueError(f"time_scale must be > 0, got {self.time_scale}")
        if self.code_ce_weight < 0:
            raise ValueError(f"code_ce_weight must be >= 0, got {self.code_ce_weight}")
        if self.code_ce_smoothing < 0:
            raise ValueError(f"code_ce_smoothing must be >= 0, got {self.code_ce_smoothing}")
        if self.code_ce_smoothing > 0 and self.code_ce_weight == 0:
            raise ValueError("code_ce_smoothing shapes the code cross-entropy's target; it needs "
                             "code_ce_weight > 0")
        head = self.field_config.velocity_head if self.field_config is not None else None
        if self.code_ce_weight > 0 and head == "linear":
            raise ValueError("code_ce_weight needs the codebook velocity head (the linear head "
                             "has no code logits); set field_config.velocity_head='codebook'")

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
    time_sampling: str = "uniform"
    time_loc: float = 0.0
    time_scale: float = 1.0
    loss_weighting: str = "velocity"
    code_ce_weight: float = 0.0
    code_ce_smoothing: float = 0.0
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
                 # 3000 steps: 23 min on one idle core (0.45 s/step measured). lr 2e-3: at
                 # 3000 steps on the 6000-step PartVQ, s = 2, FID 0.346 against 0.733 / 0.404
                 # / 0.380 at 5e-4 / 1e-3 / 4e-3 (bench/results/flow_recipe_3000_plateau_lr.md)
                 # endpoint weighting + code cross-entropy (a departure from the paper's
                 # flow-only loss): at the demo's 800 steps, s = 2, R@3 0.804 / FID 2.66
                 # against 0.757 / 7.14 for the paper's recipe on the same tokenizer and
                 # evaluator (bench/results/flow_recipe_800.md)
                 "cpu": dict(lr=2e-3, warmup_steps=200, ema_decay=0.999, batch_size=64,
                             steps=3000, loss_weighting="endpoint", code_ce_weight=1.0)}
        # the field's architecture is resolved here, not at training time, so that a config
        # (and every cache keyed by it) says which head and sizes it trains
        overrides.setdefault("field_config", preset_config(preset))
        settings = {**short.get(preset, {}), **overrides}
        if overrides["field_config"].velocity_head == "linear" and "code_ce_weight" not in \
                overrides:
            settings["code_ce_weight"] = 0.0  # a codebook-head lever: the linear head has no codes
        return cls(preset=preset, **settings)


@dataclass
class Batch:
    """One (shard of a) training batch. x_0, x_1 (B, T, P, D); codes (B, T, P); t (B,);
    frame_mask (B, T); self_condition: whether this step feeds the field its own endpoint
    estimate (one draw for the global batch, so every rank agrees)."""

    x_0: torch.Tensor
    x_1: torch.Tensor
    codes: torch.Tensor
    t: torch.Tensor
    frame_mask: torch.Tensor
    text: dict[str, torch.Tensor]
    length_pooled: torch.Tensor
    length_class: torch.Tensor
    valid_frames_global: int
    self_condition: bool = False


class BatchMaker:
    """Turns (step, sampler) into a `Batch`, drawing everything for the global batch."""

    def __init__(self, data: CodeCaptionSet, tokenizer, space: CodeSpace,
                 cache: CaptionEmbeddingCache, cond_dropout: float, device: torch.device,
                 time_sampling: tuple[str, float, float] = ("uniform", 0.0, 1.0),
                 self_condition_rate: float = 0.0):
        self.data, self.tokenizer, self.space, self.cache = data, tokenizer, space, cache
        self.cond_dropout, self.device, self.time_sampling = cond_dropout, device, time_sampling
        self.self_condition_rate = self_condition_rate
        self.lengths = torch.from_numpy(data.latent_lengths)
        self.min_frames = min_frames_for(tokenizer.skeleton)

    def make(self, indices: torch.Tensor, g: torch.Generator, shard) -> Batch:
        b = len(indices)
        lengths = self.lengths[indices]
        n = int(lengths.max())
        p, d = self.space.num_groups, self.space.group_dim
        pick = torch.rand(b, generator=g)
        drop = torch.rand(b, generator=g) < self.cond_dropout
        x_0 = torch.randn(b, n, p, d, generator=g)
        kind, loc, scale = self.time_sampling
        t = (torch.rand(b, generator=g) if kind == "uniform"
             else torch.sigmoid(loc + scale * torch.randn(b, generator=g)))
        valid_global = int(lengths.sum())
        # drawn last and only when used, so runs without self-conditioning keep their batches
        self_condition = (bool(torch.rand((), generator=g) < self.self_condition_rate)
                          if self.self_condition_rate > 0 else False)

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
        return Batch(x_0=x_0[local].to(dev), x_1=x_1, codes=codes.to(dev), t=t[local].to(dev),
                     frame_mask=mask.to(dev), text=text,
                     length_pooled=self.cache.lookup(true_caps).pooled.to(dev),
                     length_class=length_to_class(4 * lengths[local], self.min_frames).to(dev),
                     valid_frames_global=valid_global, self_condition=self_condition)


@dataclass
class FlowLosses:
    """The terms of one batch shard (scalars). `velocity` is the paper's velocity MSE whatever
    the weighting; `flow` is the weighted objective term; `code_ce` is 0 when unused."""

    flow: torch.Tensor
    velocity: torch.Tensor
    code_ce: torch.Tensor
    length: torch.Tensor


def code_targets(codebooks: torch.Tensor, tau: float) -> torch.Tensor:
    """(P, K, K) soft code targets: row [p, k] is group p's target when its true code is k,
    softmax over codes j of -d^2(k, j) / tau, d^2 the mean squared per-dim distance between
    the entries of codebooks (P, K, D)."""
    if not tau > 0:
        raise ValueError(f"tau must be > 0, got {tau}")
    books = codebooks.float()
    d2 = torch.cdist(books, books).pow(2) / books.shape[-1]
    return torch.softmax(-d2 / tau, dim=-1)


def losses(model: torch.nn.Module, batch: Batch, world: int = 1, *,
           weighting: str = "velocity", code_ce: bool = False,
           min_remaining_time: float = 0.05,
           targets: torch.Tensor | None = None) -> FlowLosses:
    """The loss terms of one batch shard.

    Frame terms are normalised by the GLOBAL number of valid frames (times the world size,
    since DDP averages gradients), so a sharded step equals the single-process step.
    `targets` (P, K, K, from `code_targets`, on the model's device) replaces the code
    cross-entropy's one-hot target.
    With `batch.self_condition`, a first pass without gradient estimates the endpoint and the
    loss is that of the second pass, which reads the estimate (self-conditioning).
    """
    s = RectifiedPath().sample(batch.x_0, batch.x_1, batch.t)
    conditions = {**batch.text, "frame_mask": batch.frame_mask,
                  "length_pooled": batch.length_pooled}
    self_cond = None
    if batch.self_condition:
        with torch.no_grad():
            v_first = model(s.x_t, s.t, **conditions)[0]
        self_cond = RectifiedPath.endpoint_from(v_first, s.x_t, s.t, min_remaining_time)
    v, length_logits, code_logits = model(s.x_t, s.t, **conditions, self_cond=self_cond)
    scale = world / batch.valid_frames_global
    err = (v - s.dx_t).pow(2).mean(dim=(-1, -2))
    velocity = (err * batch.frame_mask).sum() * scale
    flow = velocity
    if weighting == "endpoint":
        remaining = (1 - s.t).clamp_min(min_remaining_time)
        flow = (err * remaining[:, None].pow(2) * batch.frame_mask).sum() * scale
    ce = velocity.new_zeros(())
    if code_ce:
        if targets is None:
            truth = batch.codes.flatten()
        else:
            groups = torch.arange(batch.codes.shape[-1], device=batch.codes.device)
            truth = targets[groups, batch.codes].flatten(0, 2)
        per = F.cross_entropy(code_logits.flatten(0, 2).float(), truth,
                              reduction="none").view(batch.codes.shape).mean(-1)
        ce = (per * batch.frame_mask).sum() * scale
    return FlowLosses(flow, velocity, ce, F.cross_entropy(length_logits, batch.length_class))


@torch.no_grad()
def validation_losses(model: FlowPrior, maker: BatchMaker, config: FlowTrainConfig) -> dict:
    """Mean velocity MSE (t ~ U(0, 1), unweighted, whatever the training recipe, so runs
    compare), length accuracy and length error (frames) on fixed validation draws (recorded
    as `val_flow`, `val_length_acc`, `val_length_err_frames`)."""
    model.eval()
    g = torch.Generator().manual_seed(config.seed + 99_991)
    n = len(maker.data)
    flow, acc, err, count = 0.0, 0.0, 0.0, 0
    for k in range(config.val_batches):
        indices = torch.arange(k * config.batch_size, (k + 1) * config.batch_size) % n
        batch = maker.make(indices, g, lambda v: v)
        flow += float(losses(model, batch).velocity)
        pred = model.length(batch.length_pooled).argmax(-1)
        acc += float((pred == batch.length_class).float().mean())
        err += float((pred - batch.length_class).abs().float().mean()) * 4
        count += 1
    return {"flow": flow / count, "length_acc": acc / count,
            "length_err_frames": err / count}


class FlowTask(TrainTask):
    """The prior's part of a training run: batches, the flow + length loss, validation."""

    name = "flow prior"

    def __init__(self, model: FlowPrior, config: FlowTrainConfig, maker: BatchMaker,
                 val_maker: BatchMaker, partners: dict[str, str],
                 evaluate: Callable[[FlowPrior, CodeSpace, int], dict] | None = None):
        self.model, self.config, self.num_samples = model, config, len(maker.data)
        self.maker, self.val_maker, self._partners = maker, val_maker, partners
        self.evaluate = evaluate
        self.targets = (code_targets(model.field.codebooks, config.code_ce_smoothing)
                        if config.code_ce_smoothing > 0 else None)

    def loss(self, model, step, sampler) -> StepOutput:
        batch = self.maker.make(sampler.global_indices(step), sampler.step_generator(step),
                                sampler.shard)
        c = self.config
        terms = losses(model, batch, sampler.world_size, weighting=c.loss_weighting,
                       code_ce=c.code_ce_weight > 0,
                       min_remaining_time=c.field_config.min_remaining_time,
                       targets=self.targets)
        logs = {"flow": terms.velocity.detach(), "length": terms.length.detach()}
        if c.loss_weighting != "velocity":
            logs["weighted_flow"] = terms.flow.detach()
        if c.code_ce_weight > 0:
            logs["code_ce"] = terms.code_ce.detach()
        return StepOutput(terms.flow + c.code_ce_weight * terms.code_ce
                          + c.length_weight * terms.length, logs)

    def validate(self, model, step) -> dict:
        metrics = validation_losses(model, self.val_maker, self.config)
        if self.evaluate is not None:
            metrics.update(self.evaluate(model, self.maker.space, step))
        return metrics

    def partners(self) -> dict[str, str]:
        return self._partners


def train_flow(tokenizer, train: CodeCaptionSet, val: CodeCaptionSet, config: FlowTrainConfig,
               out_dir: str | Path, *, text_encoder: TextEncoder | None = None,
               cache_dir: str | Path | None = None, resume: bool = True,
               device: str | torch.device | None = None,
               evaluate: Callable[[FlowPrior, CodeSpace, int], dict] | None = None,
               stop_at: int | None = None, tokenizer_dir: str | Path | None = None,
               progress: bool = True) -> Path | None:
    """Train (or resume) a prior through `mogeflow.training.fit`; returns `<out_dir>/prior`.

    With `stop_at`, the run checkpoints after that many steps and returns None (a time-boxed
    job; calling again with resume=True continues bit-identically).

    Args:
        tokenizer: the frozen tokenizer whose codes `train`/`val` hold (moved to the device).
        out_dir: gets `checkpoint.pt` (resumable, atomic), `history.jsonl` (metrics per log
            step) and `prior/` (EMA weights + config).
        text_encoder: built from `config.text` when None.
        cache_dir: caption-embedding cache folder (default `<out_dir>/text_cache`).
        resume: continue from `<out_dir>/checkpoint.pt` when it exists; False starts over.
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
    config = replace(config, field_config=field_config)
    cache = caption_cache(cache_dir or out_dir / "text_cache", encoder,
                          train.all_captions() + val.all_captions(), progress=progress)

    torch.manual_seed(config.seed)
    model = FlowPrior(field_config, codebooks if field_config.velocity_head == "codebook"
                      else None, min_frames=min_frames_for(tokenizer.skeleton)).to(dev)
    partners = {"tokenizer_fingerprint": tokenizer.fingerprint,
                "text_fingerprint": encoder.fingerprint}
    times = (config.time_sampling, config.time_loc, config.time_scale)
    # validation always self-conditions, as the sampler does
    rates = (SELF_CONDITION_RATE, 1.0) if field_config.self_condition else (0.0, 0.0)
    task = FlowTask(model, config, BatchMaker(train, tokenizer, space, cache,
                                              config.cond_dropout, dev, times, rates[0]),
                    BatchMaker(val, tokenizer, space, cache, 0.0, dev,
                               self_condition_rate=rates[1]), partners, evaluate)
    result = fit(task, LoopConfig.of(config), out_dir, ctx=ctx, resume=resume, stop_at=stop_at,
                 progress=progress)
    if not result.finished:
        return None
    if is_main():
        save_prior(out_dir / PRIOR_DIR, result.averaged, space, text_config=config.text,
                   train=config_to_dict(config), tokenizer_dir=tokenizer_dir, **partners)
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
    p.add_argument("--time-sampling", choices=TIME_SAMPLINGS,
                   help="flow-time draw (default: the preset's; the paper's is uniform)")
    p.add_argument("--loss-weighting", choices=LOSS_WEIGHTINGS,
                   help="velocity (the paper's MSE) or endpoint (default: the preset's)")
    p.add_argument("--code-ce-weight", type=float,
                   help="code cross-entropy weight, codebook head only; 0 = the paper's "
                        "flow-only loss (default: the preset's)")
    p.add_argument("--code-ce-smoothing", type=float,
                   help="spread the code cross-entropy's target by codebook distance, "
                        "softmax(-d^2 / tau); 0 = one-hot (default: the preset's)")
    p.add_argument("--velocity-head", choices=VELOCITY_HEADS,
                   help="the field's output head (default: the preset's)")
    p.add_argument("--self-condition", action="store_true",
                   help="feed the field its own endpoint estimate (self-conditioning)")
    p.add_argument("--clip-position", action=argparse.BooleanOptionalAction, default=None,
                   help="each frame also reads how far into its clip it is "
                        "(FlowFieldConfig.clip_position; default: the preset's, on for cpu)")
    p.add_argument("--clip-length", action=argparse.BooleanOptionalAction, default=None,
                   help="the conditioning also reads the clip's number of latent frames "
                        "(FlowFieldConfig.clip_length; default: the preset's, off for all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--text", default="minilm", choices=("minilm", "clip"))
    p.add_argument("--clip-path", default="", help="local CLIP weights for --text clip")
    p.add_argument("--out", required=True, help="output folder (checkpoint, history, prior/)")
    p.add_argument("--no-resume", action="store_true",
                   help="start over even when OUT holds a checkpoint")
    p.add_argument("--device", help="cpu / cuda (default: cuda when available)")
    return p.parse_args(argv)


def config_from_args(args: argparse.Namespace) -> FlowTrainConfig:
    """The `FlowTrainConfig` the command line asks for: the preset's, with each given flag."""
    overrides = {k: v for k, v in {"steps": args.steps, "batch_size": args.batch_size,
                                   "lr": args.lr, "time_sampling": args.time_sampling,
                                   "loss_weighting": args.loss_weighting,
                                   "code_ce_weight": args.code_ce_weight,
                                   "code_ce_smoothing": args.code_ce_smoothing}.items()
                 if v is not None}
    field = {k: v for k, v in {"velocity_head": args.velocity_head,
                               "self_condition": args.self_condition or None,
                               "clip_position": args.clip_position,
                               "clip_length": args.clip_length}.items()
             if v is not None}
    if field:
        overrides["field_config"] = preset_config(args.preset, **field)
    return FlowTrainConfig.for_preset(
        args.preset, seed=args.seed,
        text=TextEncoderConfig(kind=args.text, clip_path=args.clip_path), **overrides)


def main(argv=None) -> None:
    from mogeflow.data import load_dataset
    from mogeflow.tokenizer.frozen import FrozenTokenizer
    from mogeflow.training import shutdown_distributed

    args = _parse(argv)
    config = config_from_args(args)
    init_distributed(args.device)  # before rank 0 exports the codes the others wait for
    dataset = load_dataset(args.dataset, size=args.size, progress=is_main())
    tokenizer = FrozenTokenizer.load(args.tokenizer_dir)
    codes = Path(args.codes_dir) if args.codes_dir else Path(args.out) / "codes"
    sets = code_caption_sets(tokenizer, dataset, codes, progress=is_main())
    prior_dir = train_flow(tokenizer, *sets, config, args.out, resume=not args.no_resume,
                           device=args.device, tokenizer_dir=args.tokenizer_dir)
    if is_main():
        print(f"prior written to {prior_dir}", flush=True)
    shutdown_distributed()


if __name__ == "__main__":
    main()
