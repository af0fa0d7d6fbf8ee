"""Joining and leaving a two-process gloo group in the DDP tests.

Leaving is the part that went wrong: a DDP module keeps a reference to the process group, so
`destroy_process_group` alone left the group's C++ object (and its gloo threads and sockets)
alive until the interpreter tore the module down, and a rank that got there while its peer was
still connected aborted with "terminate called without an active exception" (about 1 run in 3
on a loaded machine). `leave_group` waits for every rank, drops the caller's last references to
the DDP modules, collects them, and only then destroys the group.
"""

from __future__ import annotations

import gc
import os


def join_group(rank: int, world: int, rendezvous: str) -> None:
    """torchrun's environment plus a file rendezvous (no TCP port that another test could
    take between choosing and binding it); init_distributed then finds the group joined."""
    import torch.distributed as dist

    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank))
    dist.init_process_group("gloo", init_method=f"file://{rendezvous}", rank=rank,
                            world_size=world)


def leave_group() -> None:
    """Barrier, free the group's last users, destroy it (the caller `del`s its DDP modules)."""
    import torch.distributed as dist

    if not dist.is_initialized():
        return
    dist.barrier()
    gc.collect()
    dist.destroy_process_group()
