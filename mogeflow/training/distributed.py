"""DDP under torchrun: process context, collectives and the global-batch sampler.

N processes together see exactly the global batch one process sees, so a sharded run trains what
a single process trains.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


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
