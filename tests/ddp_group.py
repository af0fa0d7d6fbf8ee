"""Joining and leaving a two-process gloo group in the DDP tests.

What went wrong: workers started by `mp.spawn` aborted now and then (2 of 8 runs of
test_training's DDP test on the loaded 2-core machine) with "terminate called without an
active exception", after their work was done. A spawned worker leaves through `sys.exit`, so
interpreter finalisation and the C++ static destructors run while gloo's threads and
connections may still be live (the DDP module still held the group when
`destroy_process_group` ran, and the peer could still be connected); a joinable std::thread
destroyed there calls std::terminate. A forked worker leaves through `os._exit`, with no such
teardown, as tests/test_flow_ddp.py's workers always did. So the workers are forked and
leave the group with `leave_group`: wait for every rank, let the caller's DDP modules go,
collect, then destroy the group.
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
    """Barrier, free the group's last users, destroy it (the caller `del`s its DDP modules
    first, so that none of them still holds the group)."""
    import torch.distributed as dist

    if not dist.is_initialized():
        return
    dist.barrier()
    gc.collect()
    dist.destroy_process_group()
