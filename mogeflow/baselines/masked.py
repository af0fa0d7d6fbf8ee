"""The categorical baseline: a MoMask-style masked transformer prior over frozen PartVQ codes.

Where MoGeFlow generates continuous codebook embeddings, this prior predicts code INDICES as
unordered labels on the same frozen tokenizer (paper Table 5, "categorical prior"). It shares
with the flow prior: the text encoder and caption cache, the transformer body (`FlowBlock`s at
the flow preset's size), the training data (`CodeCaptionSet`), the optimiser and schedule
(`MaskedTrainConfig.matching(flow_config)` copies steps, batch, lr, warm-up, betas, weight
decay, clipping, EMA and condition dropout), and `mogeflow.training` for checkpoints, resume,
EMA and progress.

Training step: per clip one caption ("" with p = cond_dropout); mask a cosine-scheduled
fraction of its (frame, group) tokens; of those, `random_replace` get a random code instead
of [MASK]; cross-entropy on the masked tokens only. Sampling: `decode_iteratively` with
guidance on the logits; the frozen decoder decodes the codes.

On disk (`save_masked_prior` / `load_masked_prior`):
    config.json         format, architecture, text encoder, partner fingerprints, training
    model.safetensors   the EMA weights
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file

from mogeflow.baselines.masked_model import MaskedCodeTransformer, MaskedTransformerConfig
from mogeflow.baselines.masking import (
    GuidedLogits,
    decode_iteratively,
    sample_seed,
    training_mask,
)
from mogeflow.checks import check_count, check_lengths, check_number, check_prompts, check_seed
from mogeflow.configs import config_from_dict, config_to_dict
from mogeflow.fingerprint import check_fingerprint, fingerprint_files
from mogeflow.flow.length import MAX_FRAMES, UNIT_FRAMES
from mogeflow.flow.prior import check_partners, read_prior_folder
from mogeflow.flow.sample import frame_mask
from mogeflow.flow.train import CodeCaptionSet, FlowTrainConfig
from mogeflow.text.cache import CaptionEmbeddingCache
from mogeflow.text.encoders import UNCONDITIONAL, TextEncoder, TextEncoderConfig, build_text_encoder
from mogeflow.training import (
    EMA,
    GlobalBatchSampler,
    Progress,
    append_jsonl,
    load_checkpoint,
    lr_at,
    save_checkpoint,
    set_lr,
)

MASKED_FORMAT = "mogeflow-masked-prior-1"
CHECKPOINT = "checkpoint.pt"
HISTORY = "history.jsonl"
PRIOR_DIR = "prior"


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
        """The flow run's budget and optimiser (every field both configs share)."""
        shared = {f.name: getattr(flow, f.name) for f in fields(cls)
                  if f.name in {g.name for g in fields(FlowTrainConfig)}}
        return cls(**{**shared, **overrides})


@dataclass
class MaskedBatch:
    """Inputs (B, T, P) with [MASK]/random ids, targets (B, T, P), loss mask (B, T, P)."""

    inputs: torch.Tensor
    targets: torch.Tensor
    masked: torch.Tensor
    frame_mask: torch.Tensor
    text: dict[str, torch.Tensor]


class MaskedBatchMaker:
    """(indices, generator) -> `MaskedBatch`; every random draw comes from the step's generator."""

    def __init__(self, data: CodeCaptionSet, cache: CaptionEmbeddingCache, *, num_groups: int,
                 num_codes: int, cond_dropout: float, random_replace: float,
                 device: torch.device):
        self.data, self.cache, self.device = data, cache, device
        self.num_groups, self.num_codes = num_groups, num_codes
        self.cond_dropout, self.random_replace = cond_dropout, random_replace
        self.lengths = torch.from_numpy(data.latent_lengths)

    def make(self, indices: torch.Tensor, g: torch.Generator) -> MaskedBatch:
        b, p, k = len(indices), self.num_groups, self.num_codes
        lengths = self.lengths[indices]
        n = int(lengths.max())
        pick = torch.rand(b, generator=g)
        drop = torch.rand(b, generator=g) < self.cond_dropout
        masked = training_mask(lengths, n, p, g)
        replace_ = (torch.rand(b, n, p, generator=g) < self.random_replace) & masked
        random_codes = torch.randint(0, k, (b, n, p), generator=g)
        targets = torch.zeros(b, n, p, dtype=torch.long)
        captions = []
        for row, i in enumerate(indices.tolist()):
            targets[row, :lengths[row]] = torch.from_numpy(self.data.codes[i])
            caps = self.data.captions[i]
            caption = caps[min(int(pick[row] * len(caps)), len(caps) - 1)]
            captions.append(UNCONDITIONAL if drop[row] else caption)
        inputs = torch.where(masked, k, targets)
        inputs = torch.where(replace_, random_codes, inputs)
        dev = self.device
        text = {key: v.to(dev) for key, v in self.cache.lookup(captions).as_conditions().items()}
        return MaskedBatch(inputs.to(dev), targets.to(dev), masked.to(dev),
                           frame_mask(lengths, n).to(dev), text)


def masked_loss(model: torch.nn.Module, batch: MaskedBatch) -> tuple[torch.Tensor, torch.Tensor]:
    """(cross-entropy over the masked tokens, accuracy of the argmax on them)."""
    logits = model(batch.inputs, **batch.text, frame_mask=batch.frame_mask)
    chosen = logits[batch.masked]
    target = batch.targets[batch.masked]
    loss = F.cross_entropy(chosen.float(), target)
    return loss, (chosen.argmax(-1) == target).float().mean()


@torch.no_grad()
def validation_losses(model: torch.nn.Module, maker: MaskedBatchMaker,
                      config: MaskedTrainConfig) -> dict[str, float]:
    """Mean masked cross-entropy and accuracy on fixed validation draws."""
    model.eval()
    g = torch.Generator().manual_seed(config.seed + 99_991)
    n = len(maker.data)
    loss, acc = 0.0, 0.0
    for k in range(config.val_batches):
        batch = maker.make(torch.arange(k * config.batch_size, (k + 1) * config.batch_size) % n,
                           g)
        lo, ac = masked_loss(model, batch)
        loss, acc = loss + float(lo), acc + float(ac)
    return {"val_ce": loss / config.val_batches, "val_acc": acc / config.val_batches}


def train_masked(tokenizer, train: CodeCaptionSet, val: CodeCaptionSet,
                 config: MaskedTrainConfig, out_dir: str | Path, *,
                 text_encoder: TextEncoder | None = None, cache_dir: str | Path | None = None,
                 resume: bool = True, device: str | torch.device = "cpu",
                 progress: bool = True) -> Path:
    """Train (or resume) the masked prior; returns the exported folder `<out_dir>/prior`.

    Args:
        tokenizer: the frozen tokenizer whose codes `train` / `val` hold.
        out_dir: gets `checkpoint.pt` (resumable), `history.jsonl` and `prior/` (EMA weights).
        cache_dir: caption-embedding cache (default `<out_dir>/text_cache`).
    """
    out_dir = Path(out_dir)
    dev = torch.device(device)
    encoder = text_encoder or build_text_encoder(config.text)
    model_config = config.model or MaskedTransformerConfig.for_flow_preset(
        config.preset, num_groups=tokenizer.num_groups, num_codes=tokenizer.num_codes,
        text_dim=encoder.dim, pooled_dim=encoder.pooled_dim)
    if (model_config.num_groups, model_config.num_codes) != (tokenizer.num_groups,
                                                             tokenizer.num_codes):
        raise ValueError(f"model config has P={model_config.num_groups}, K="
                         f"{model_config.num_codes}; the tokenizer has P={tokenizer.num_groups},"
                         f" K={tokenizer.num_codes}")
    config = replace(config, model=model_config)
    cache = CaptionEmbeddingCache(cache_dir or out_dir / "text_cache", encoder)
    cache.add(train.all_captions() + val.all_captions() + [UNCONDITIONAL])

    torch.manual_seed(config.seed)
    model = MaskedCodeTransformer(model_config).to(dev)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, betas=config.betas,
                                  weight_decay=config.weight_decay)
    ema = EMA(model, decay=config.ema_decay)
    sampler = GlobalBatchSampler(len(train), config.batch_size, seed=config.seed)
    fingerprints = {"tokenizer_fingerprint": tokenizer.fingerprint,
                    "text_fingerprint": encoder.fingerprint}
    start, ckpt_path = 0, out_dir / CHECKPOINT
    if resume and ckpt_path.exists():
        ckpt = load_checkpoint(ckpt_path, model=model, optimizer=optimizer, ema=ema,
                               map_location=dev)
        for key, what in (("tokenizer_fingerprint", "tokenizer"),
                          ("text_fingerprint", "text encoder")):
            check_fingerprint(ckpt.extra[key], fingerprints[key], what=what,
                              expected_from=f"the checkpoint {ckpt_path}",
                              actual_from=f"the {what} passed to train_masked")
        if ckpt.config != config_to_dict(config):
            raise ValueError(f"{ckpt_path} was written with other MaskedTrainConfig settings; "
                             f"resume with the same settings or use another out_dir")
        start = ckpt.step
    common = dict(num_groups=model_config.num_groups, num_codes=model_config.num_codes,
                  random_replace=config.random_replace, device=dev)
    maker = MaskedBatchMaker(train, cache, cond_dropout=config.cond_dropout, **common)
    val_maker = MaskedBatchMaker(val, cache, cond_dropout=0.0, **common)
    ema_model = copy.deepcopy(model)

    bar = Progress(total=config.steps, initial=start, desc="masked prior", disable=not progress)
    for step in range(start, config.steps):
        model.train()
        set_lr(optimizer, lr_at(step, base_lr=config.lr, warmup_steps=config.warmup_steps,
                                total_steps=config.steps, min_lr_ratio=config.min_lr_ratio))
        batch = maker.make(sampler.global_indices(step), sampler.step_generator(step))
        loss, acc = masked_loss(model, batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        ema.update(model)
        done = step + 1
        bar.step(ce=float(loss.detach()), acc=float(acc))
        record = {}
        if done % config.log_every == 0 or done == config.steps:
            record = {"step": done, "ce": float(loss.detach()), "acc": float(acc),
                      "grad_norm": float(grad_norm), "lr": optimizer.param_groups[0]["lr"]}
        if done % config.val_every == 0 or done == config.steps:
            ema.copy_to(ema_model)
            record = {"step": done, **record, **validation_losses(ema_model, val_maker, config)}
            bar.write(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                               for k, v in record.items()))
        if record:
            append_jsonl(out_dir / HISTORY, record)
        if done % config.checkpoint_every == 0 or done == config.steps:
            save_checkpoint(ckpt_path, model=model, step=done, config=config,
                            optimizer=optimizer, ema=ema, extra=fingerprints)
    bar.close()
    ema.copy_to(ema_model)
    return save_masked_prior(out_dir / PRIOR_DIR, ema_model, text_config=config.text,
                             train=config_to_dict(config), **fingerprints)


@dataclass
class MaskedPriorInfo:
    """What a masked-prior folder says about itself besides its weights."""

    model: MaskedTransformerConfig
    text: TextEncoderConfig
    tokenizer_fingerprint: str
    text_fingerprint: str
    fingerprint: str
    train: dict


def save_masked_prior(directory: str | Path, model: MaskedCodeTransformer, *,
                      text_config: TextEncoderConfig, tokenizer_fingerprint: str,
                      text_fingerprint: str, train: dict | None = None) -> Path:
    """Write `model`'s weights (pass the EMA copy) and config into `directory`."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tmp = directory / ".model.safetensors.tmp"
    save_file({k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()},
              str(tmp))
    tmp.replace(directory / "model.safetensors")
    config = {"format": MASKED_FORMAT, "model": config_to_dict(model.config),
              "text": config_to_dict(text_config), "tokenizer_fingerprint": tokenizer_fingerprint,
              "text_fingerprint": text_fingerprint, "train": train or {}}
    (directory / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    return directory


def load_masked_prior(directory: str | Path, *, tokenizer_fingerprint: str | None = None,
                      text_fingerprint: str | None = None, device: torch.device | str = "cpu"
                      ) -> tuple[MaskedCodeTransformer, MaskedPriorInfo]:
    """Read a masked-prior folder; refuse it (`FingerprintMismatch`) for another tokenizer or
    text encoder than it was trained with."""
    directory = Path(directory)
    config, weights, config_path = read_prior_folder(
        directory, MASKED_FORMAT, "train_masked / save_masked_prior", kind="masked-prior")
    info = MaskedPriorInfo(model=config_from_dict(MaskedTransformerConfig, config["model"]),
                           text=config_from_dict(TextEncoderConfig, config["text"]),
                           tokenizer_fingerprint=config["tokenizer_fingerprint"],
                           text_fingerprint=config["text_fingerprint"],
                           fingerprint=fingerprint_files([weights, config_path]),
                           train=config["train"])
    check_partners(info, tokenizer_fingerprint, text_fingerprint,
                   f"the masked prior in {directory}")
    model = MaskedCodeTransformer(info.model)
    model.load_state_dict(load_file(str(weights)))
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


class MaskedPriorPipeline:
    """Text -> codes (iterative decoding with guidance) -> frozen decoder -> raw features.

    Args:
        model: the trained `MaskedCodeTransformer` (EMA weights).
        tokenizer: the frozen tokenizer it was trained on (checked by fingerprint).
        text_encoder: the frozen text encoder it was trained with (checked by fingerprint).
    """

    def __init__(self, model: MaskedCodeTransformer, tokenizer, text_encoder: TextEncoder,
                 info: MaskedPriorInfo, defaults: MaskedSampling | None = None) -> None:
        check_fingerprint(info.tokenizer_fingerprint, tokenizer.fingerprint, what="tokenizer",
                          expected_from="the masked prior",
                          actual_from="the pipeline's tokenizer")
        check_fingerprint(info.text_fingerprint, text_encoder.fingerprint, what="text encoder",
                          expected_from="the masked prior",
                          actual_from="the pipeline's text encoder")
        self.model, self.tokenizer, self.text_encoder, self.info = (model.eval(), tokenizer,
                                                                    text_encoder, info)
        self.defaults = defaults or MaskedSampling()
        self.defaults.check()

    @classmethod
    def from_pretrained(cls, directory: str | Path, tokenizer, *,
                        device: torch.device | str = "cpu",
                        defaults: MaskedSampling | None = None) -> MaskedPriorPipeline:
        """Load a masked-prior folder for `tokenizer` (a `FrozenTokenizer`)."""
        _, info = load_masked_prior(directory, tokenizer_fingerprint=tokenizer.fingerprint)
        encoder = build_text_encoder(info.text, device)
        model, info = load_masked_prior(directory, tokenizer_fingerprint=tokenizer.fingerprint,
                                        text_fingerprint=encoder.fingerprint, device=device)
        return cls(model, tokenizer, encoder, info, defaults)

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    @torch.no_grad()
    def sample_codes(self, prompts: list[str], lengths, *, seed: int = 0,
                     **settings) -> list[np.ndarray]:
        """(T_i / 4, P) int64 codes per prompt; prompt i's draw depends only on (seed, i).

        lengths: frames per prompt (40..196, rounded down to a multiple of 4).
        settings: override `MaskedSampling` fields (steps, guidance, temperature, batch_size).
        """
        s = replace(self.defaults, **settings)
        s.check()
        prompts = check_prompts(prompts)
        frames = check_lengths(lengths, len(prompts))
        if frames is None:
            raise ValueError("the masked prior needs lengths (it has no length predictor)")
        seed = check_seed(seed)
        dev, cfg = self.device, self.model.config
        cond_all = self.text_encoder.encode(prompts).to(dev)
        uncond = self.text_encoder.encode([UNCONDITIONAL]).to(dev)
        latent = torch.tensor(frames, device=dev) // UNIT_FRAMES
        out = []
        for lo in range(0, len(prompts), s.batch_size):
            rows = torch.arange(lo, min(lo + s.batch_size, len(prompts)), device=dev)
            lengths_b = latent[rows]
            logits = GuidedLogits(self.model, cond_all.select(rows), uncond, s.guidance,
                                  frame_mask(lengths_b))
            generators = [torch.Generator().manual_seed(sample_seed(int(seed), i))
                          for i in rows.tolist()]
            codes = decode_iteratively(logits, lengths_b, num_groups=cfg.num_groups,
                                       num_codes=cfg.num_codes, steps=s.steps,
                                       generators=generators,
                                       max_frames=MAX_FRAMES // UNIT_FRAMES,
                                       temperature=s.temperature)
            out += [codes[j, :int(n)].cpu().numpy() for j, n in enumerate(lengths_b.tolist())]
        return out

    def generate_fn(self, captions: list[str], lengths: np.ndarray, seed: int,
                    **settings) -> list[np.ndarray]:
        """The evaluator's `generate_fn(captions, lengths (B,), seed) -> [(T_i, D) float32]`:
        unnormalised features, T_i = lengths[i] rounded down to a multiple of 4."""
        codes = self.sample_codes(list(captions), [int(n) for n in np.asarray(lengths)],
                                  seed=int(seed), **settings)
        out: list[np.ndarray | None] = [None] * len(codes)
        for n in sorted({len(c) for c in codes}):
            rows = [i for i, c in enumerate(codes) if len(c) == n]
            feats = self.tokenizer.decode(torch.from_numpy(np.stack([codes[i] for i in rows])))
            for j, i in enumerate(rows):
                out[i] = feats[j].float().cpu().numpy().astype(np.float32)
        return out
