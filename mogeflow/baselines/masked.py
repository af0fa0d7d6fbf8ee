"""The categorical baseline: a MoMask-style masked transformer prior over frozen PartVQ codes.

Where MoGeFlow generates continuous codebook embeddings, this prior predicts code INDICES as
unordered labels on the same frozen tokenizer (paper Table 5, "categorical prior"). It shares
with the flow prior: the text encoder and caption cache, the transformer body (`FlowBlock`s at
the flow preset's size), the training data (`CodeCaptionSet`), the optimiser and schedule
(`MaskedTrainConfig.matching(flow_config)` copies steps, batch, warm-up, betas, weight
decay, clipping, EMA, condition dropout and the field's body size, and the lr and body dropout
unless this prior has its own tuned ones for the preset, `TUNED_LR` and `TUNED_DROPOUT`), and
the one training loop, `mogeflow.training.fit`
(EMA warm-up, checkpoints, resume, DDP, progress), so the two priors differ only in what the
comparison varies.

Training step: per clip one caption ("" with p = cond_dropout); mask a cosine-scheduled
fraction of its (frame, group) tokens; of those, `random_replace` get a random code instead
of [MASK]; cross-entropy on the masked tokens only. Sampling: `decode_iteratively` with
guidance on the logits; the frozen decoder decodes the codes.

On disk (`save_masked_prior` / `load_masked_prior`):
    config.json         architecture, text encoder, partner fingerprints, training
    model.safetensors   the EMA weights
    fingerprint.json    kind, format and the files' sha256 (`mogeflow.fingerprint`)
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F

from mogeflow.baselines.masked_model import MaskedCodeTransformer, MaskedTransformerConfig
from mogeflow.baselines.masking import (
    GuidedLogits,
    decode_iteratively,
    sample_seed,
    training_mask,
)
from mogeflow.checks import check_count, check_number
from mogeflow.configs import config_to_dict
from mogeflow.fingerprint import json_file, safetensors_file, stored_as, write_artifact
from mogeflow.flow.code_captions import CodeCaptionSet
from mogeflow.flow.length import MAX_FRAMES, UNIT_FRAMES
from mogeflow.flow.model import preset_config
from mogeflow.flow.prior import CONFIG_FILE, WEIGHTS_FILE, check_partners, read_prior_folder
from mogeflow.flow.sample import Terminal, frame_mask
from mogeflow.flow.train import FlowTrainConfig
from mogeflow.pipeline import Request, TextToMotionPipeline
from mogeflow.text.cache import CaptionEmbeddingCache, caption_cache
from mogeflow.text.encoders import (
    UNCONDITIONAL,
    TextEmbedding,
    TextEncoder,
    TextEncoderConfig,
    build_text_encoder,
)
from mogeflow.training import LoopConfig, StepOutput, TrainTask, fit, init_distributed, is_main
from mogeflow.training.history import Panel

MASKED_KIND = "masked-prior"
MASKED_FORMAT = "mogeflow-masked-prior-2"
PRIOR_DIR = "prior"


# the figure `mogeflow.training.plots.history_figure` draws of a masked-prior run
HISTORY_PANELS = (Panel("masked cross-entropy", ("ce", "val_ce"), "cross-entropy", log=True),
                  Panel("masked-token accuracy", ("acc", "val_acc"), "accuracy"))


# the categorical prior's peak lr per flow preset, from the same sweep as the flow's: on the cpu
# preset (3000 steps, 6000-step PartVQ, s = 2) FID 0.352 at 1e-3 against 0.431 / 0.729 / 0.869
# at 5e-4 / 2e-3 / 4e-3, where the flow's best is 2e-3 (bench/results/flow_recipe_3000_plateau_
# lr.md, flow_recipe_3000_plateau_masked_lr.md);
# its validation cross-entropy is lowest at 1500 steps and rises after, sooner at a higher lr
TUNED_LR = {"cpu": 1e-3}

# the categorical prior's residual-branch dropout per flow preset (MoGeFlow keeps its preset's,
# 0): on the cpu preset (3000 steps, 6000-step weight-4 PartVQ, s = 2, 10 repeats) FID
# 0.443 +- 0.016 at 0.1 against 0.533 +- 0.023 without, paired -0.090 +- 0.033, where MoGeFlow's
# worsens, 0.432 +- 0.023 against 0.365 +- 0.016 (bench/results/flow_recipe_3000_temporal4_
# dropout_both.md); its validation cross-entropy stops rising after 1500 steps
TUNED_DROPOUT = {"cpu": 0.1}


@dataclass
class MaskedTrainConfig:
    """A masked-prior training run. Shared fields mean what they mean in `FlowTrainConfig`;
    build it with `matching(flow_config)` for an equal-budget comparison."""

    preset: str = "cpu"
    model: MaskedTransformerConfig | None = None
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
    random_replace: float = 0.1
    val_every: int = 250
    val_batches: int = 4
    checkpoint_every: int = 500
    log_every: int = 10
    seed: int = 0

    @classmethod
    def matching(cls, flow: FlowTrainConfig, **overrides) -> MaskedTrainConfig:
        """The flow run's budget and optimiser (every field both configs share) and its field's
        body size, except the peak lr and the body's dropout where this prior has its own
        tuned ones for the flow's preset (`TUNED_LR`, `TUNED_DROPOUT`); an `lr` or `model`
        override wins over both."""
        shared = {f.name: getattr(flow, f.name) for f in fields(cls)
                  if f.name in {g.name for g in fields(FlowTrainConfig)}}
        if flow.preset in TUNED_LR:
            shared["lr"] = TUNED_LR[flow.preset]
        # resolved here, as the flow's field is, so that every cache keyed by this config says
        # which body it trains; train_masked fits P, K and the text sizes to its partners
        field = flow.field_config or preset_config(flow.preset)
        shared["model"] = MaskedTransformerConfig.for_field(
            field, dropout=TUNED_DROPOUT.get(flow.preset, field.dropout))
        return cls(**{**shared, **overrides})


@dataclass
class MaskedBatch:
    """Inputs (B, T, P) with [MASK]/random ids, targets (B, T, P), loss mask (B, T, P), and the
    number of masked tokens in the whole global batch (the loss's normaliser under DDP)."""

    inputs: torch.Tensor
    targets: torch.Tensor
    masked: torch.Tensor
    frame_mask: torch.Tensor
    text: dict[str, torch.Tensor]
    masked_global: int


class MaskedBatchMaker:
    """(indices, generator) -> `MaskedBatch`; every random draw comes from the step's generator."""

    def __init__(self, data: CodeCaptionSet, cache: CaptionEmbeddingCache, *, num_groups: int,
                 num_codes: int, cond_dropout: float, random_replace: float,
                 device: torch.device):
        self.data, self.cache, self.device = data, cache, device
        self.num_groups, self.num_codes = num_groups, num_codes
        self.cond_dropout, self.random_replace = cond_dropout, random_replace
        self.lengths = torch.from_numpy(data.latent_lengths)

    def make(self, indices: torch.Tensor, g: torch.Generator, shard=lambda v: v) -> MaskedBatch:
        """Draw everything for the global batch `indices`, then keep this rank's `shard`."""
        b, p, k = len(indices), self.num_groups, self.num_codes
        lengths = self.lengths[indices]
        n = int(lengths.max())
        pick = torch.rand(b, generator=g)
        drop = torch.rand(b, generator=g) < self.cond_dropout
        masked = training_mask(lengths, n, p, g)
        replace_ = (torch.rand(b, n, p, generator=g) < self.random_replace) & masked
        random_codes = torch.randint(0, k, (b, n, p), generator=g)
        masked_global = int(masked.sum())
        local = shard(torch.arange(b))
        targets = torch.zeros(len(local), n, p, dtype=torch.long)
        captions = []
        for row, j in enumerate(local.tolist()):
            i = int(indices[j])
            targets[row, :lengths[j]] = torch.from_numpy(self.data.codes[i])
            caps = self.data.captions[i]
            caption = caps[min(int(pick[j] * len(caps)), len(caps) - 1)]
            captions.append(UNCONDITIONAL if drop[j] else caption)
        masked, replace_, random_codes = masked[local], replace_[local], random_codes[local]
        inputs = torch.where(masked, k, targets)
        inputs = torch.where(replace_, random_codes, inputs)
        dev = self.device
        text = {key: v.to(dev) for key, v in self.cache.lookup(captions).as_conditions().items()}
        return MaskedBatch(inputs.to(dev), targets.to(dev), masked.to(dev),
                           frame_mask(lengths[local], n).to(dev), text, masked_global)


def masked_loss(model: torch.nn.Module, batch: MaskedBatch, world: int = 1
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """(cross-entropy over the masked tokens, accuracy of the argmax on them) of one shard.

    Both are sums over the shard divided by the GLOBAL masked count (times the world size,
    since DDP averages gradients), so a sharded step equals the single-process step.
    """
    logits = model(batch.inputs, **batch.text, frame_mask=batch.frame_mask)
    chosen = logits[batch.masked]
    target = batch.targets[batch.masked]
    scale = world / batch.masked_global
    loss = F.cross_entropy(chosen.float(), target, reduction="sum") * scale
    return loss, (chosen.argmax(-1) == target).float().sum() * scale


@torch.no_grad()
def validation_losses(model: torch.nn.Module, maker: MaskedBatchMaker,
                      config: MaskedTrainConfig) -> dict[str, float]:
    """Mean masked cross-entropy and accuracy on fixed validation draws (`val_ce`, `val_acc`)."""
    model.eval()
    g = torch.Generator().manual_seed(config.seed + 99_991)
    n = len(maker.data)
    loss, acc = 0.0, 0.0
    for k in range(config.val_batches):
        batch = maker.make(torch.arange(k * config.batch_size, (k + 1) * config.batch_size) % n,
                           g)
        lo, ac = masked_loss(model, batch)
        loss, acc = loss + float(lo), acc + float(ac)
    return {"ce": loss / config.val_batches, "acc": acc / config.val_batches}


class MaskedTask(TrainTask):
    """The masked prior's part of a training run: masked batches, cross-entropy, validation."""

    name = "masked prior"

    def __init__(self, model: MaskedCodeTransformer, config: MaskedTrainConfig,
                 maker: MaskedBatchMaker, val_maker: MaskedBatchMaker,
                 partners: dict[str, str]):
        self.model, self.config, self.num_samples = model, config, len(maker.data)
        self.maker, self.val_maker, self._partners = maker, val_maker, partners

    def loss(self, model, step, sampler) -> StepOutput:
        batch = self.maker.make(sampler.global_indices(step), sampler.step_generator(step),
                                sampler.shard)
        loss, acc = masked_loss(model, batch, sampler.world_size)
        return StepOutput(loss, {"ce": loss.detach(), "acc": acc.detach()})

    def validate(self, model, step) -> dict:
        return validation_losses(model, self.val_maker, self.config)

    def partners(self) -> dict[str, str]:
        return self._partners


def train_masked(tokenizer, train: CodeCaptionSet, val: CodeCaptionSet,
                 config: MaskedTrainConfig, out_dir: str | Path, *,
                 text_encoder: TextEncoder | None = None, cache_dir: str | Path | None = None,
                 resume: bool = True, device: str | torch.device | None = None,
                 stop_at: int | None = None, progress: bool = True) -> Path | None:
    """Train (or resume) the masked prior through `mogeflow.training.fit`, the flow prior's
    loop; returns the exported folder `<out_dir>/prior` (None when stopped at `stop_at`).

    Args:
        tokenizer: the frozen tokenizer whose codes `train` / `val` hold.
        out_dir: gets `checkpoint.pt` (resumable), `history.jsonl` and `prior/` (EMA weights).
        cache_dir: caption-embedding cache (default `<out_dir>/text_cache`).
        resume: continue from `<out_dir>/checkpoint.pt` when it exists; False starts over.
    """
    out_dir = Path(out_dir)
    ctx = init_distributed(device)
    dev = ctx.device
    encoder = text_encoder or build_text_encoder(config.text)
    sizes = dict(num_groups=tokenizer.num_groups, num_codes=tokenizer.num_codes,
                 text_dim=encoder.dim, pooled_dim=encoder.pooled_dim)
    model_config = (replace(config.model, **sizes) if config.model else
                    MaskedTransformerConfig.for_flow_preset(config.preset, **sizes))
    config = replace(config, model=model_config)
    cache = caption_cache(cache_dir or out_dir / "text_cache", encoder,
                          train.all_captions() + val.all_captions(), progress=progress)

    torch.manual_seed(config.seed)
    model = MaskedCodeTransformer(model_config).to(dev)
    partners = {"tokenizer_fingerprint": tokenizer.fingerprint,
                "text_fingerprint": encoder.fingerprint}
    common = dict(num_groups=model_config.num_groups, num_codes=model_config.num_codes,
                  random_replace=config.random_replace, device=dev)
    task = MaskedTask(model, config,
                      MaskedBatchMaker(train, cache, cond_dropout=config.cond_dropout, **common),
                      MaskedBatchMaker(val, cache, cond_dropout=0.0, **common), partners)
    result = fit(task, LoopConfig.of(config), out_dir, ctx=ctx, resume=resume, stop_at=stop_at,
                 progress=progress)
    if not result.finished:
        return None
    if is_main():
        save_masked_prior(out_dir / PRIOR_DIR, result.averaged, text_config=config.text,
                          train=config_to_dict(config), **partners)
    if ctx.distributed:
        dist.barrier()
    return out_dir / PRIOR_DIR


@dataclass
class MaskedPriorInfo:
    """What a masked-prior folder says about itself besides its weights."""

    model: MaskedTransformerConfig
    text: TextEncoderConfig
    tokenizer_fingerprint: str
    text_fingerprint: str
    fingerprint: str
    train: dict


def masked_prior_files(model: MaskedCodeTransformer, *, text_config: TextEncoderConfig,
                       tokenizer_fingerprint: str, text_fingerprint: str,
                       train: dict | None = None, weights_dtype: torch.dtype | None = None
                       ) -> dict[str, bytes]:
    """The files of a masked-prior folder (see module docstring), unsealed; `weights_dtype`
    as in `mogeflow.flow.prior.prior_files`."""
    config = {"model": config_to_dict(model.config), "text": config_to_dict(text_config),
              "tokenizer_fingerprint": tokenizer_fingerprint,
              "text_fingerprint": text_fingerprint, "train": train or {}}
    return {CONFIG_FILE: json_file(config),
            WEIGHTS_FILE: safetensors_file(stored_as(model.state_dict(), weights_dtype))}


def save_masked_prior(directory: str | Path, model: MaskedCodeTransformer, *,
                      text_config: TextEncoderConfig, tokenizer_fingerprint: str,
                      text_fingerprint: str, train: dict | None = None) -> Path:
    """Write `model`'s weights (pass the EMA copy) and config into `directory`, atomically."""
    files = masked_prior_files(model, text_config=text_config,
                               tokenizer_fingerprint=tokenizer_fingerprint,
                               text_fingerprint=text_fingerprint, train=train)
    write_artifact(directory, files, kind=MASKED_KIND, format=MASKED_FORMAT)
    return Path(directory)


def load_masked_prior(directory: str | Path, *, tokenizer_fingerprint: str | None = None,
                      text_fingerprint: str | None = None, device: torch.device | str = "cpu"
                      ) -> tuple[MaskedCodeTransformer, MaskedPriorInfo]:
    """Read a masked-prior folder (every byte verified); refuse it (`FingerprintMismatch`) for
    another tokenizer or text encoder than it was trained with."""
    art, config, tensors = read_prior_folder(directory, kind=MASKED_KIND, format=MASKED_FORMAT,
                                             writer="train_masked / save_masked_prior")
    info = MaskedPriorInfo(model=art.config(MaskedTransformerConfig, config, "model",
                                            CONFIG_FILE),
                           text=art.config(TextEncoderConfig, config, "text", CONFIG_FILE),
                           tokenizer_fingerprint=art.field(config, "tokenizer_fingerprint",
                                                           CONFIG_FILE),
                           text_fingerprint=art.field(config, "text_fingerprint", CONFIG_FILE),
                           fingerprint=art.fingerprint,
                           train=art.field(config, "train", CONFIG_FILE))
    check_partners(info, tokenizer_fingerprint, text_fingerprint,
                   f"the masked prior in {directory}")
    model = MaskedCodeTransformer(info.model)
    art.load_state(model, tensors, WEIGHTS_FILE)
    return model.eval().requires_grad_(False).to(device), info


@dataclass
class MaskedSampling:
    """Defaults of a call: decoding steps, guidance scale s, Gumbel temperature, batch size.
    (MoMask decodes in 10 steps with guidance 4.)"""

    steps: int = 10
    guidance: float = 4.0
    temperature: float = 1.0
    batch_size: int = 32

    def check(self) -> None:
        for name in ("steps", "batch_size"):
            check_count(getattr(self, name), name)
        for name in ("guidance", "temperature"):
            check_number(getattr(self, name), name)


class MaskedPriorPipeline(TextToMotionPipeline):
    """Text -> codes (iterative decoding with guidance) -> frozen decoder -> `Motion`s.

    The call, `generate_fn`, `save_pretrained` / `from_pretrained` are `MoGeFlowPipeline`'s
    (`TextToMotionPipeline`); only the draw differs. The masked prior has no length
    predictor: every call needs lengths.

    Args:
        model: the trained `MaskedCodeTransformer` (EMA weights).
        tokenizer: the frozen tokenizer it was trained on (checked by fingerprint).
        text_encoder: the frozen text encoder it was trained with (checked by fingerprint).
    """

    prior_kind, prior_format = MASKED_KIND, MASKED_FORMAT
    settings_type = MaskedSampling

    def __init__(self, model: MaskedCodeTransformer, tokenizer, text_encoder: TextEncoder,
                 info: MaskedPriorInfo, defaults: MaskedSampling | None = None, *,
                 tokenizer_dir: str | Path | None = None) -> None:
        super().__init__(tokenizer, text_encoder, info, tokenizer_dir=tokenizer_dir,
                         defaults=defaults)
        self.model = model.eval()

    @property
    def module(self) -> torch.nn.Module:
        return self.model

    @classmethod
    def _load_prior(cls, directory: Path, device) -> tuple[tuple, MaskedPriorInfo]:
        model, info = load_masked_prior(directory, device=device)
        return (model,), info

    def _prior_files(self, weights_dtype: torch.dtype | None) -> dict[str, bytes]:
        return masked_prior_files(self.model, text_config=self.info.text,
                                  tokenizer_fingerprint=self.info.tokenizer_fingerprint,
                                  text_fingerprint=self.info.text_fingerprint,
                                  weights_dtype=weights_dtype,
                                  train=self.info.train)

    def _check(self, settings: MaskedSampling) -> None:
        settings.check()

    def _sample(self, request: Request, rows: torch.Tensor, cond: TextEmbedding,
                uncond: TextEmbedding, latent: torch.Tensor) -> Terminal:
        s, cfg = request.settings, self.model.config
        # 4.-5. guided iterative decoding; prompt i's draws depend only on (seed, i)
        logits = GuidedLogits(self.model, cond, uncond, s.guidance, frame_mask(latent))
        generators = [torch.Generator().manual_seed(sample_seed(request.seed, i))
                      for i in rows.tolist()]
        codes = decode_iteratively(logits, latent, num_groups=cfg.num_groups,
                                   num_codes=cfg.num_codes, steps=s.steps,
                                   generators=generators, max_frames=MAX_FRAMES // UNIT_FRAMES,
                                   temperature=s.temperature)
        return Terminal(codes, codes)

    @torch.no_grad()
    def sample_codes(self, prompts: list[str], lengths, *, seed: int = 0,
                     **settings) -> list[np.ndarray]:
        """(T_i / 4, P) int64 codes per prompt, without decoding them.

        lengths: frames per prompt (40..196 on HumanML3D, 24..196 on KIT-ML, rounded down
            to a multiple of 4).
        settings: override `MaskedSampling` fields (steps, guidance, temperature, batch_size).
        """
        request = self.request(prompts, lengths, seed, **settings)
        return [end.codes[j, :int(n)].cpu().numpy()
                for _, end, latent in self.terminals(request)
                for j, n in enumerate(latent.tolist())]
