"""The one training loop: the tokenizer, the evaluator, the flow prior and the masked baseline all
train through `fit`.

A trainer supplies a `TrainTask`: the model, its loss on a step's batch, its validation metrics
and the partners its checkpoint must record. `fit` owns everything else, the same way for every
model:
  - AdamW (betas, weight decay), linear warm-up then cosine (or constant) learning rate,
    gradient-norm clipping (the norm is logged either way);
  - an EMA of the weights with warm-up, decay min(ema_decay, (1 + step) / (10 + step)), so a
    short run's average does not keep the initialisation (`ema_decay=None`: no EMA);
  - validation every `val_every` steps and at the end, on the main process, on the EMA copy;
  - the history (one record per logged step, validation metrics prefixed `val_`) in memory, in
    `history.jsonl` and inside every checkpoint;
  - atomic checkpoints every `checkpoint_every` steps, at the end and at `stop_at`;
    `resume=True` continues a run from its checkpoint bit-identically (same config and partners
    required), `resume=False` starts over;
  - DDP under torchrun: batches come from `GlobalBatchSampler`, so N processes train what one
    process trains on the same global batch;
  - a progress bar with the task's live metrics.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path

import torch

from mogeflow.configs import atomic_write_bytes, config_to_dict
from mogeflow.fingerprint import check_fingerprint
from mogeflow.training.checkpoint import load_checkpoint, save_checkpoint
from mogeflow.training.distributed import (
    DistContext,
    GlobalBatchSampler,
    all_reduce_mean,
    is_main,
    unwrap,
    wrap_ddp,
)
from mogeflow.training.ema import EMA
from mogeflow.training.history import append_jsonl
from mogeflow.training.progress import Progress
from mogeflow.training.schedule import lr_at, set_lr

CHECKPOINT = "checkpoint.pt"
HISTORY = "history.jsonl"


@dataclass(frozen=True)
class LoopConfig:
    """What the loop reads from a trainer's config (`LoopConfig.of(config)` takes every field
    of the same name, so each trainer config keeps one set of names)."""

    steps: int
    batch_size: int
    lr: float
    warmup_steps: int = 0
    schedule: str = "cosine"
    min_lr_ratio: float = 0.0
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 0.0
    grad_clip: float = 0.0
    ema_decay: float | None = None
    val_every: int = 0
    checkpoint_every: int = 0
    log_every: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"training setting {name} must be >= 1, got "
                                 f"{getattr(self, name)}")
        for name in ("warmup_steps", "val_every", "checkpoint_every", "grad_clip",
                     "weight_decay"):
            if getattr(self, name) < 0:
                raise ValueError(f"training setting {name} must be >= 0, got "
                                 f"{getattr(self, name)} (0 turns it off)")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"training setting lr must be a finite number > 0, got {self.lr}")
        if self.ema_decay is not None and not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"training setting ema_decay must be in [0, 1) or None, got "
                             f"{self.ema_decay}")
        lr_at(0, base_lr=self.lr, schedule=self.schedule)

    @classmethod
    def of(cls, config) -> LoopConfig:
        """The loop settings of a trainer config dataclass (fields it lacks keep defaults)."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{f.name: getattr(config, f.name) for f in dataclasses.fields(config)
                      if f.name in names})


@dataclass
class StepOutput:
    """One optimiser step's loss and what to log.

    loss: what is minimised on this process's shard, scaled so that DDP's gradient mean is the
        global batch's gradient.
    logs: scalars recorded in the history (averaged over processes).
    bar: what the progress bar shows (default: `logs`), e.g. code usage as a percentage.
    """

    loss: torch.Tensor
    logs: dict[str, torch.Tensor | float]
    bar: dict[str, object] | None = None


class TrainTask(ABC):
    """What a trainer gives `fit`: the model and everything that is the model's own.

    Attributes (set by subclasses):
        name: the progress bar's label.
        model: the module to train (on the training device; `fit` wraps it for DDP).
        config: the trainer's config dataclass, stored in checkpoints and compared on resume.
        num_samples: size of the training set the `GlobalBatchSampler` draws from.
    """

    name: str
    model: torch.nn.Module
    config: object
    num_samples: int

    @abstractmethod
    def loss(self, model: torch.nn.Module, step: int, sampler: GlobalBatchSampler
             ) -> StepOutput:
        """The loss of step `step` (0-based). Draw the batch with `sampler` (global indices and
        `sampler.step_generator(step)` for every random choice, then `sampler.shard`)."""

    def validate(self, model: torch.nn.Module, step: int) -> dict:
        """Validation metrics of `model` (the EMA copy when there is one) after `step` steps;
        main process only. Keys are recorded with a `val_` prefix."""
        return {}

    def partners(self) -> dict[str, str]:
        """Fingerprints of the frozen artifacts the run depends on (`name_fingerprint` keys);
        recorded in the checkpoint and required to match on resume."""
        return {}


@dataclass
class FitResult:
    """What `fit` returns.

    model: the trained module (unwrapped from DDP).
    averaged: the EMA copy of it (the model itself when the run has no EMA): what to export.
    history: every logged record of the run, resumed parts included.
    step: optimiser steps completed; finished: whether that is the whole schedule.
    """

    model: torch.nn.Module
    averaged: torch.nn.Module
    history: list[dict]
    step: int
    finished: bool


def fit(task: TrainTask, loop: LoopConfig, out_dir: str | Path | None, *, ctx: DistContext,
        resume: bool = True, stop_at: int | None = None, progress: bool = True) -> FitResult:
    """Train `task.model` for `loop.steps` optimiser steps (or until `stop_at`).

    Args:
        out_dir: gets `checkpoint.pt` and `history.jsonl`; None trains without either.
        ctx: from `init_distributed` (one process, or this process's place under torchrun).
        resume: continue from `out_dir/checkpoint.pt` when it exists; False starts over.
        stop_at: checkpoint after this many steps in all and return with `finished=False`,
            as an interruption would (the schedule still runs to `loop.steps`); calling again
            with `resume=True` continues bit-identically.
    """
    if stop_at is not None and (isinstance(stop_at, bool) or int(stop_at) != stop_at
                                or stop_at < 1):
        raise ValueError(f"stop_at must be a whole number of steps >= 1, got {stop_at!r}")
    out = Path(out_dir) if out_dir is not None else None
    model = wrap_ddp(task.model, ctx)
    optimizer = torch.optim.AdamW(model.parameters(), lr=loop.lr, betas=tuple(loop.betas),
                                  weight_decay=loop.weight_decay)
    ema = EMA(model, decay=loop.ema_decay) if loop.ema_decay is not None else None
    sampler = GlobalBatchSampler(task.num_samples, loop.batch_size, seed=loop.seed,
                                 rank=ctx.rank, world_size=ctx.world_size)
    start, history = _start(task, out, model, optimizer, ema, ctx, resume)
    averaged = copy.deepcopy(unwrap(model)) if ema is not None else unwrap(model)
    end = loop.steps if stop_at is None else min(int(stop_at), loop.steps)

    bar = Progress(total=loop.steps, initial=start, desc=task.name,
                   disable=not (progress and is_main()))
    for step in range(start, end):
        model.train()
        set_lr(optimizer, lr_at(step, base_lr=loop.lr, warmup_steps=loop.warmup_steps,
                                total_steps=loop.steps, schedule=loop.schedule,
                                min_lr_ratio=loop.min_lr_ratio))
        result = task.loss(model, step, sampler)
        optimizer.zero_grad(set_to_none=True)
        result.loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(
            model.parameters(), loop.grad_clip if loop.grad_clip > 0 else math.inf)
        optimizer.step()
        if ema is not None:
            ema.decay = min(loop.ema_decay, (1 + step) / (10 + step))
            ema.update(model)
        done = step + 1
        bar.step(**(result.bar if result.bar is not None else result.logs))

        record = {}
        if done % loop.log_every == 0 or done == loop.steps:
            record = {"step": done, **{k: float(all_reduce_mean(float(v)))
                                       for k, v in result.logs.items()},
                      "grad_norm": float(grad_norm), "lr": optimizer.param_groups[0]["lr"]}
        if is_main() and _due(done, loop.val_every, loop.steps):
            if ema is not None:
                ema.copy_to(averaged)
            was_training = averaged.training
            metrics = task.validate(averaged.eval(), done)
            averaged.train(was_training)
            if metrics:
                record = {"step": done, **record, **{f"val_{k}": v for k, v in metrics.items()}}
                bar.write(f"step {done}: " + ", ".join(f"{k} {_show(v)}"
                                                       for k, v in metrics.items()))
        if record:
            history.append(record)
            if out is not None:
                append_jsonl(out / HISTORY, record)
        if out is not None and (_due(done, loop.checkpoint_every, loop.steps) or done == end):
            save_checkpoint(out / CHECKPOINT, model=model, step=done, config=task.config,
                            optimizer=optimizer, ema=ema,
                            extra={"history": history, **task.partners()})
    bar.close()
    if ema is not None:
        ema.copy_to(averaged)
    done = max(start, end)
    return FitResult(model=unwrap(model), averaged=averaged.eval(), history=history, step=done,
                     finished=done >= loop.steps)


def _start(task: TrainTask, out: Path | None, model, optimizer, ema, ctx: DistContext,
           resume: bool) -> tuple[int, list[dict]]:
    """(first step, history so far): from the checkpoint when resuming, else a fresh start."""
    if out is None:
        return 0, []
    path = out / CHECKPOINT
    if not (resume and path.exists()):
        if is_main():
            out.mkdir(parents=True, exist_ok=True)
            (out / HISTORY).unlink(missing_ok=True)
        return 0, []
    ckpt = load_checkpoint(path, model=model, optimizer=optimizer, ema=ema,
                           map_location=ctx.device)
    for key, value in task.partners().items():
        what = key.removesuffix("_fingerprint").replace("_", " ")
        if key not in ckpt.extra:
            raise ValueError(f"{path} records no {what} fingerprint; it was not written by "
                             f"this trainer (start over with resume=False)")
        check_fingerprint(ckpt.extra[key], value, what=what,
                          expected_from=f"the checkpoint {path}",
                          actual_from=f"the {what} passed to the trainer")
    config = config_to_dict(task.config)
    if ckpt.config != config:
        changed = sorted(k for k in set(ckpt.config) | set(config)
                         if ckpt.config.get(k) != config.get(k))
        raise ValueError(f"{path} was written with other {type(task.config).__name__} "
                         f"settings (differing: {changed}); resume with the same settings, "
                         f"start over with resume=False, or use another output folder")
    history = list(ckpt.extra.get("history", []))
    if is_main():
        # the history file may hold records logged after the checkpoint: rewrite it to match
        atomic_write_bytes(out / HISTORY, "".join(json.dumps(r) + "\n" for r in history).encode())
    return ckpt.step, history


def _due(done: int, every: int, steps: int) -> bool:
    return done == steps or (every > 0 and done % every == 0)


def _show(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list | tuple) and value and all(isinstance(v, float) for v in value):
        return f"{min(value):.3g}..{max(value):.3g}"
    return str(value)
