"""Two-process DDP (gloo, CPU) trains the same prior as one process."""

import os
import socket
import sys
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from mogeflow.flow.train import FlowTrainConfig, train_flow
from mogeflow.training import CHECKPOINT

HERE = Path(__file__).resolve().parent


def _config():
    return FlowTrainConfig.for_preset("tiny", steps=3, batch_size=8, val_every=3,
                                      val_batches=1, checkpoint_every=3)


def _worker(rank: int, world: int, port: int, out: str, cache: str) -> None:
    sys.path.insert(0, str(HERE))
    from ddp_group import leave_group
    from flow_fakes import FakeTextEncoder, FakeTokenizer, code_caption_set

    torch.set_num_threads(1)
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    tok = FakeTokenizer()
    try:
        train_flow(tok, code_caption_set(tok, 24), code_caption_set(tok, 8, seed=1), _config(),
                   out, text_encoder=FakeTextEncoder(), cache_dir=cache, device="cpu",
                   progress=False)
        leave_group()
    finally:
        from mogeflow.training import shutdown_distributed
        shutdown_distributed()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_process_ddp_matches_one_process(tmp_path):
    cache = str(tmp_path / "cache")
    threads = torch.get_num_threads()
    try:
        _worker(0, 1, _free_port(), str(tmp_path / "one"), cache)
    finally:
        torch.set_num_threads(threads)
        for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
            os.environ.pop(key, None)
    # fork: the workers inherit the loaded modules instead of importing them again
    mp.start_processes(_worker, args=(2, _free_port(), str(tmp_path / "two"), cache), nprocs=2,
                       start_method="fork")
    one = torch.load(tmp_path / "one" / CHECKPOINT, weights_only=True)
    two = torch.load(tmp_path / "two" / CHECKPOINT, weights_only=True)
    assert one["step"] == two["step"] == 3
    for name, value in one["model"].items():
        torch.testing.assert_close(two["model"][name], value, atol=1e-5, rtol=1e-4)
    # the comparison is not vacuous: the zero-initialised output heads have moved
    heads = [k for k in one["model"] if "group_out" in k]
    assert heads and all(one["model"][k].abs().sum() > 0 for k in heads)
