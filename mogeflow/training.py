"""Shared training utilities: configs, checkpoints, resume, EMA, lr schedule, DDP, progress.

The tokenizer, the evaluator and the flow prior all train through these pieces, so every
trainer resumes the same way and runs the same way under `torchrun`.

- Checkpoints: `save_checkpoint` writes model / optimizer / scheduler / EMA state, the step,
  the config and every RNG state (python, numpy, torch CPU and CUDA, and named
  `torch.Generator`s) atomically (temp file + `os.replace`); `load_checkpoint` reads it back
  with `torch.load(weights_only=True)` and restores it all, so a resumed run is bit-identical
  to an uninterrupted one.
- `EMA`: exponential moving average of a model's floating-point state.
- `lr_at`: the pure learning-rate function (linear warm-up, then cosine or constant).
- DDP: `init_distributed` (from the torchrun environment; gloo on CPU, NCCL on GPU),
  `wrap_ddp`, `unwrap`, `all_reduce_mean`, `all_gather_cat`, `is_main`, `log`,
  `append_jsonl` metric history,
  `GlobalBatchSampler` (N processes together see exactly the global batch one process sees).
- `Progress`: a tqdm bar (main process only) showing the loss and extra statistics.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from tqdm.auto import tqdm

from mogeflow.configs import atomic_torch_save, config_to_dict

# ---------------------------------------------------------------------------------------------
# RNG state as weights_only-loadable values


def rng_state(generators: Mapping[str, torch.Generator] | None = None) -> dict:
    """Every RNG state as tensors and plain types (loadable with `weights_only=True`)."""
    version, mt, gauss = random.getstate()
    np_state = np.random.get_state()
    state = {
        "python": {"version": version, "state": torch.tensor(mt, dtype=torch.int64),
                   "gauss": gauss},
        "numpy": {"kind": np_state[0], "key": torch.from_numpy(np_state[1].astype(np.int64)),
                  "pos": int(np_state[2]), "has_gauss": int(np_state[3]),
                  "cached_gaussian": float(np_state[4])},
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "generators": {name: g.get_state() for name, g in (generators or {}).items()},
    }
    return state


def set_rng_state(state: Mapping, generators: Mapping[str, torch.Generator] | None = None) -> None:
    """Restore what `rng_state` captured; named generators must match the saved names."""
    py = state["python"]
    random.setstate((py["version"], tuple(int(x) for x in py["state"].tolist()), py["gauss"]))
    npst = state["numpy"]
    np.random.set_state((npst["kind"], npst["key"].numpy().astype(np.uint32), npst["pos"],
                         npst["has_gauss"], npst["cached_gaussian"]))
    torch.set_rng_state(state["torch"])
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    saved = state["generators"]
    generators = generators or {}
    if set(saved) != set(generators):
        raise ValueError(f"checkpoint holds RNG generators {sorted(saved)} but the caller passed "
                         f"{sorted(generators)}; pass the same named generators used for saving")
    for name, g in generators.items():
        g.set_state(saved[name])


def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch (CPU and CUDA) from one integer."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


# ---------------------------------------------------------------------------------------------
# EMA of weights


class EMA:
    """Exponential moving average of a model's floating-point parameters and buffers.

    `update(model)` after each optimiser step: shadow = decay * shadow + (1 - decay) * value.
    Integer buffers (counters) are copied. `copy_to(model)` writes the averages into a model
    (e.g. a copy used for sampling or validation).
    """

    def __init__(self, model: torch.nn.Module, decay: float = 0.999):
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"EMA decay must be in [0, 1), got {decay}")
        self.decay = decay
        self.shadow = {k: v.detach().clone() for k, v in unwrap(model).state_dict().items()}

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        for k, v in unwrap(model).state_dict().items():
            s = self.shadow[k]
            if s.is_floating_point():
                s.lerp_(v.detach(), 1.0 - self.decay)
            else:
                s.copy_(v)

    @torch.no_grad()
    def copy_to(self, model: torch.nn.Module) -> None:
        unwrap(model).load_state_dict(self.shadow)

    def state_dict(self) -> dict:
        return {"decay": self.decay, "shadow": self.shadow}

    def load_state_dict(self, state: Mapping) -> None:
        self.decay = float(state["decay"])
        self.shadow = {k: v.clone() for k, v in state["shadow"].items()}


# ---------------------------------------------------------------------------------------------
# Learning rate


def lr_at(step: int, *, base_lr: float, warmup_steps: int = 0, total_steps: int | None = None,
          schedule: str = "cosine", min_lr_ratio: float = 0.0) -> float:
    """Learning rate at optimiser step `step` (0-based): linear warm-up, then cosine or constant.

    Cosine decays from `base_lr` to `min_lr_ratio * base_lr` over steps warmup..total_steps.
    """
    if schedule not in ("cosine", "constant"):
        raise ValueError(f"unknown lr schedule {schedule!r}; use 'cosine' or 'constant'")
    if warmup_steps > 0 and step < warmup_steps:
        return base_lr * (step + 1) / warmup_steps
    if schedule == "constant" or total_steps is None or total_steps <= warmup_steps:
        return base_lr
    progress = min(1.0, (step - warmup_steps) / (total_steps - warmup_steps))
    return base_lr * (min_lr_ratio + (1 - min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress)))


def set_lr(optimizer: torch.optim.Optimizer, lr: float) -> None:
    """Set every parameter group's learning rate (the schedule lives in `lr_at`, not here)."""
    for group in optimizer.param_groups:
        group["lr"] = lr


# ---------------------------------------------------------------------------------------------
# Distributed


@dataclass(frozen=True)
class DistContext:
    """Where this process sits in a (possibly one-process) run."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def init_distributed(device: str | torch.device | None = None) -> DistContext:
    """Join the process group torchrun describes (RANK, WORLD_SIZE, LOCAL_RANK, MASTER_*).

    Without those variables (or WORLD_SIZE=1) this is a plain single process. The backend is
    NCCL when the device is CUDA and gloo otherwise; each CUDA process takes GPU LOCAL_RANK.
    `device=None` picks CUDA when available.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(device)
    if device.type == "cuda":
        device = torch.device("cuda", local if device.index is None else device.index)
        torch.cuda.set_device(device)
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo",
                                rank=rank, world_size=world)
    return DistContext(rank=rank, world_size=world, local_rank=local, device=device)


def shutdown_distributed() -> None:
    """Leave the process group if one was joined."""
    if dist.is_initialized():
        dist.destroy_process_group()


def _dist_active() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def is_main() -> bool:
    """True on rank 0 (and in a single-process run)."""
    return not _dist_active() or dist.get_rank() == 0


def world_size() -> int:
    return dist.get_world_size() if _dist_active() else 1


def log(*args, **kwargs) -> None:
    """print() on the main process only."""
    if is_main():
        print(*args, **kwargs, flush=True)


def append_jsonl(path: str | Path, record: Mapping) -> None:
    """Append one JSON line of metrics (main process only): the run's history for plots."""
    if not is_main():
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(json.dumps(dict(record)) + "\n")


def read_jsonl(path: str | Path) -> list[dict]:
    """All records written by `append_jsonl`."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def wrap_ddp(model: torch.nn.Module, ctx: DistContext) -> torch.nn.Module:
    """Move the model to the context's device and wrap it in DDP when distributed."""
    model = model.to(ctx.device)
    if not ctx.distributed:
        return model
    ids = [ctx.device.index] if ctx.device.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)


def unwrap(model: torch.nn.Module) -> torch.nn.Module:
    """The module inside a DDP wrapper (or the model itself)."""
    return model.module if isinstance(model, torch.nn.parallel.DistributedDataParallel) else model


def all_reduce_mean(value: torch.Tensor | float) -> torch.Tensor | float:
    """Mean of a tensor (or float) over all processes; identity in a single process."""
    if not _dist_active():
        return value
    is_float = not isinstance(value, torch.Tensor)
    t = torch.tensor(float(value), dtype=torch.float64) if is_float else value.detach().clone()
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    t = t / dist.get_world_size()
    return float(t) if is_float else t


def all_reduce_sum_(tensor: torch.Tensor) -> torch.Tensor:
    """In-place sum of a tensor over all processes; identity in a single process."""
    if _dist_active():
        dist.all_reduce(tensor, op=dist.ReduceOp.SUM)
    return tensor


def all_gather_cat(tensor: torch.Tensor) -> torch.Tensor:
    """Concatenate equal-shaped tensors of all processes along dim 0, in rank order.

    With `GlobalBatchSampler` shards this rebuilds the global batch, which is what keeps
    data-dependent steps (codebook init, dead-code reset) identical to a single process.
    """
    if not _dist_active():
        return tensor
    parts = [torch.empty_like(tensor) for _ in range(dist.get_world_size())]
    dist.all_gather(parts, tensor.contiguous())
    return torch.cat(parts, dim=0)


class GlobalBatchSampler:
    """Stateless sampler of a global batch: step -> dataset indices.

    Epoch e is a permutation of range(n) drawn from a generator seeded with (seed, e); step s
    takes the global batch at positions [s * B, (s + 1) * B) of the concatenated epochs. Rank
    r of W processes takes the r-th contiguous shard of size B / W, so W processes together
    see exactly the batch one process sees, and resuming at any step needs no sampler state.
    `step_generator(step)` gives a per-step generator (identical on every rank) for
    augmentation such as random crops: draw for the whole global batch and take your shard.
    """

    def __init__(self, n: int, global_batch: int, *, seed: int = 0, rank: int = 0,
                 world_size: int = 1):
        if n < 1:
            raise ValueError("GlobalBatchSampler needs a non-empty dataset (n >= 1)")
        if global_batch < 1 or global_batch % world_size:
            raise ValueError(f"global batch {global_batch} must be a positive multiple of the "
                             f"world size {world_size}")
        self.n, self.global_batch, self.seed = n, global_batch, seed
        self.rank, self.world_size = rank, world_size

    @property
    def local_batch(self) -> int:
        return self.global_batch // self.world_size

    def _epoch(self, epoch: int) -> torch.Tensor:
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + epoch)
        return torch.randperm(self.n, generator=g)

    def global_indices(self, step: int) -> torch.Tensor:
        """(global_batch,) long dataset indices of step `step`."""
        start = step * self.global_batch
        out, pos = [], start
        while pos < start + self.global_batch:
            epoch, offset = divmod(pos, self.n)
            take = min(self.n - offset, start + self.global_batch - pos)
            out.append(self._epoch(epoch)[offset:offset + take])
            pos += take
        return torch.cat(out)

    def shard(self, values: torch.Tensor) -> torch.Tensor:
        """This rank's contiguous slice of anything laid out along the global batch."""
        b = self.local_batch
        return values[self.rank * b:(self.rank + 1) * b]

    def local_indices(self, step: int) -> torch.Tensor:
        """(global_batch / world_size,) indices this rank loads at step `step`."""
        return self.shard(self.global_indices(step))

    def step_generator(self, step: int) -> torch.Generator:
        return torch.Generator().manual_seed(self.seed * 7_919 + step + 1)


# ---------------------------------------------------------------------------------------------
# Checkpoints


@dataclass
class Checkpoint:
    """What `load_checkpoint` returns besides the states it restored in place."""

    step: int
    config: dict
    extra: dict


def save_checkpoint(path: str | Path, *, model: torch.nn.Module, step: int, config=None,
                    optimizer: torch.optim.Optimizer | None = None, scheduler=None,
                    ema: EMA | None = None,
                    generators: Mapping[str, torch.Generator] | None = None,
                    extra: Mapping | None = None) -> None:
    """Atomically write a resumable checkpoint (main process only; others return at once).

    Args:
        step: number of optimiser steps completed (resume starts at this step).
        config: a config dataclass or a JSON-ready dict, stored as a dict.
        scheduler: anything with `state_dict()` / `load_state_dict()`.
        generators: named `torch.Generator`s used by data sampling, saved with the RNG states.
        extra: more plain values or tensors (e.g. metric history).
    """
    if not is_main():
        return
    if dataclasses.is_dataclass(config):
        config = config_to_dict(config)
    state = {
        "format": "mogeflow-checkpoint-1",
        "step": int(step),
        "config": config or {},
        "model": unwrap(model).state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "scheduler": scheduler.state_dict() if scheduler is not None else None,
        "ema": ema.state_dict() if ema is not None else None,
        "rng": rng_state(generators),
        "extra": dict(extra or {}),
    }
    atomic_torch_save(state, path)


def load_checkpoint(path: str | Path, *, model: torch.nn.Module | None = None,
                    optimizer: torch.optim.Optimizer | None = None, scheduler=None,
                    ema: EMA | None = None,
                    generators: Mapping[str, torch.Generator] | None = None,
                    restore_rng: bool = True,
                    map_location: str | torch.device = "cpu") -> Checkpoint:
    """Read a checkpoint with `weights_only=True` and restore the given objects in place.

    Every process of a DDP run loads the same file, so all ranks resume in step.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist; pass a file written by "
                                f"save_checkpoint (or start without --resume)")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # a truncated or foreign file: say which and why
        raise ValueError(f"checkpoint {path} could not be read safely ({type(e).__name__}: "
                         f"{e}); it is damaged or not a mogeflow checkpoint") from None
    if not isinstance(state, dict) or state.get("format") != "mogeflow-checkpoint-1":
        raise ValueError(f"{path} is not a mogeflow checkpoint (no 'mogeflow-checkpoint-1' tag)")
    if model is not None:
        unwrap(model).load_state_dict(state["model"])
    for name, obj in (("optimizer", optimizer), ("scheduler", scheduler), ("ema", ema)):
        if obj is None:
            continue
        if state[name] is None:
            raise ValueError(f"checkpoint {path} holds no {name} state, but one was passed")
        obj.load_state_dict(state[name])
    if restore_rng:
        set_rng_state(state["rng"], generators)
    return Checkpoint(step=state["step"], config=state["config"], extra=state["extra"])


# ---------------------------------------------------------------------------------------------
# Progress


class Progress:
    """A tqdm bar over training steps (main process only) with the loss and extra stats.

    >>> bar = Progress(total=1000, initial=start_step, desc="tokenizer")
    >>> bar.step(loss=0.12, usage="97%")   # advance one step, show stats
    >>> bar.close()
    """

    def __init__(self, total: int, *, initial: int = 0, desc: str = "train",
                 disable: bool | None = None):
        if disable is None:
            disable = not is_main()
        self.bar = tqdm(total=total, initial=initial, desc=desc, disable=disable,
                        dynamic_ncols=True, file=sys.stderr)

    def step(self, n: int = 1, **stats) -> None:
        if stats:
            self.bar.set_postfix({k: _fmt(v) for k, v in stats.items()}, refresh=False)
        self.bar.update(n)

    def write(self, message: str) -> None:
        if not self.bar.disable:
            self.bar.write(message)

    def close(self) -> None:
        self.bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _fmt(value) -> str:
    if isinstance(value, torch.Tensor):
        value = value.item()
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)
