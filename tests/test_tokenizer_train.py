"""Tokenizer training: losses fall, resume is bit-identical, 2 DDP processes match 1, CLI."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch
import torch.multiprocessing as mp
from ddp_group import join_group, leave_group
from tokenizer_data import make_folder

from mogeflow.data import load_dataset
from mogeflow.tokenizer import train as tok_train
from mogeflow.tokenizer.config import train_preset
from mogeflow.tokenizer.frozen import FrozenTokenizer
from mogeflow.tokenizer.train import train_tokenizer
from mogeflow.training import read_jsonl


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return make_folder(tmp_path_factory.mktemp("tok_train") / "data")


def _dataset(folder, cache):
    return load_dataset(folder, cache_dir=cache, progress=False)


def test_resume_is_bit_identical(folder, tmp_path):
    ds = _dataset(folder, tmp_path / "cache")
    cfg = train_preset("tiny")
    straight = train_tokenizer(ds, cfg, tmp_path / "a", progress=False)
    stopped = train_tokenizer(ds, cfg, tmp_path / "b", stop_at=10, progress=False)
    assert stopped.tokenizer is None and stopped.history[-1]["step"] == 10
    resumed = train_tokenizer(ds, cfg, tmp_path / "b", resume=True, progress=False)
    a, b = straight.tokenizer.model.state_dict(), resumed.tokenizer.model.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert straight.tokenizer.fingerprint == resumed.tokenizer.fingerprint
    losses = [r["loss"] for r in straight.history if "loss" in r]
    assert losses == [r["loss"] for r in resumed.history if "loss" in r]
    assert len(losses) == cfg.steps
    assert read_jsonl(tmp_path / "b" / "history.jsonl") == resumed.history
    val = [r for r in read_jsonl(tmp_path / "a" / "history.jsonl") if "val_mpjpe_mm" in r]
    assert [r["step"] for r in val] == [10, 20]
    assert val[-1]["val_mpjpe_mm"] > val[-1]["val_mpjpe_root_aligned_mm"] > 0
    assert len(val[-1]["val_usage"]) == 6 and len(val[-1]["val_dead_codes"]) == 6
    assert (tmp_path / "a" / "partition.json").exists()
    FrozenTokenizer.load(tmp_path / "a" / "tokenizer")
    # a finished run called again trains nothing more and freezes the same tokenizer
    again = train_tokenizer(ds, cfg, tmp_path / "a", progress=False)
    assert again.tokenizer.fingerprint == straight.tokenizer.fingerprint
    assert again.history == straight.history
    with pytest.raises(ValueError, match=r"other TrainConfig settings \(differing: \['lr'\]"):
        train_tokenizer(ds, dataclasses.replace(cfg, lr=0.5), tmp_path / "b", resume=True,
                        progress=False)


def _ddp_worker(rank: int, world: int, rendezvous: str, folder: str, cache: str, out: str,
                cfg) -> None:
    join_group(rank, world, rendezvous)
    torch.set_num_threads(1)
    train_tokenizer(load_dataset(folder, cache_dir=cache, progress=False), cfg, out,
                    device="cpu", progress=False)
    leave_group()


def test_ddp_two_processes_match_one(folder, tmp_path):
    cfg = dataclasses.replace(train_preset("tiny"), steps=6, val_every=6, checkpoint_every=6)
    one = train_tokenizer(_dataset(folder, tmp_path / "cache"), cfg, tmp_path / "one",
                          device="cpu", progress=False)
    # fork: the workers inherit the loaded modules instead of importing them again
    mp.start_processes(_ddp_worker, nprocs=2, start_method="fork",
                       args=(2, str(tmp_path / "rendezvous"), str(folder),
                             str(tmp_path / "cache"), str(tmp_path / "two"), cfg))
    two = FrozenTokenizer.load(tmp_path / "two" / "tokenizer")
    a, b = one.tokenizer.model.state_dict(), two.model.state_dict()
    for k in a:
        assert torch.allclose(a[k].float(), b[k].float(), atol=1e-4, rtol=1e-4), k
    la = [r["loss"] for r in read_jsonl(tmp_path / "one" / "history.jsonl") if "loss" in r]
    lb = [r["loss"] for r in read_jsonl(tmp_path / "two" / "history.jsonl") if "loss" in r]
    assert la == pytest.approx(lb, rel=1e-4)


def test_cli_trains_and_freezes(folder, tmp_path, monkeypatch):
    monkeypatch.setenv("MOGEFLOW_CACHE", str(tmp_path / "cache"))
    tok_train.main(["--dataset", str(folder), "--preset", "tiny", "--steps", "4",
                    "--partition", "paper", "--out", str(tmp_path / "run")])
    tok = FrozenTokenizer.load(tmp_path / "run" / "tokenizer")
    assert tok.group_names[0] == "root+spine1"
    cfg = json.loads((tmp_path / "run" / "tokenizer" / "config.json").read_text())
    assert cfg["config"]["kind"] == "partvq"
    with pytest.raises(SystemExit):
        tok_train.main(["--preset", "huge", "--out", str(tmp_path / "x")])


def test_clips_shorter_than_the_window_are_listed_in_the_run_folder(builtin_tiny, tmp_path):
    cfg = dataclasses.replace(train_preset("tiny"), window=64, steps=1, val_every=1,
                              checkpoint_every=1)
    with pytest.warns(UserWarning, match="shorter than the 64-frame window"):
        train_tokenizer(builtin_tiny, cfg, tmp_path, progress=False)
    listed = json.loads((tmp_path / tok_train.SKIPPED_CLIPS).read_text())
    short = [n for n, length in zip(builtin_tiny.clips("train").names,
                                    builtin_tiny.clips("train").lengths, strict=True)
             if length < 64]
    assert short and sorted(r["item"] for r in listed) == sorted(short)
    assert all("64-frame window" in r["reason"] for r in listed)


def test_the_frame_difference_loss_sees_jitter_the_per_frame_loss_barely_sees():
    from mogeflow.tokenizer.train import tokenizer_loss

    g = torch.Generator().manual_seed(0)
    target = torch.cumsum(0.05 * torch.randn(4, 64, 12, generator=g), dim=1)  # smooth walks
    sign = torch.tensor([1.0, -1.0]).repeat(32)[None, :, None]
    jitter = target + 0.05 * sign  # +-0.05 alternating frame to frame
    offset = target + 0.05  # the same per-frame error, no jitter
    ric, commit = slice(0, 6), torch.zeros(())
    plain = train_preset("tiny")
    smooth = dataclasses.replace(plain, temporal_weight=1.0)
    # per frame, the two errors are the same size ...
    for recon in (jitter, offset):
        loss, parts = tokenizer_loss(recon, target, commit, plain, ric)
        assert "temporal" not in parts
        torch.testing.assert_close(loss, parts["recon"] + 0.5 * parts["ric"])
    # ... but only the jitter changes the frame differences: smooth-L1 of +-0.1 steps
    _, parts = tokenizer_loss(jitter, target, commit, smooth, ric)
    torch.testing.assert_close(parts["temporal"], torch.tensor(0.5 * 0.1 ** 2))
    _, parts = tokenizer_loss(offset, target, commit, smooth, ric)
    assert float(parts["temporal"]) < 1e-12
    with pytest.raises(ValueError, match="temporal_weight must be >= 0"):
        dataclasses.replace(plain, temporal_weight=-1.0)


def test_cli_takes_the_frame_difference_weight(folder, tmp_path, monkeypatch):
    monkeypatch.setenv("MOGEFLOW_CACHE", str(tmp_path / "cache"))
    tok_train.main(["--dataset", str(folder), "--preset", "tiny", "--steps", "2",
                    "--temporal-weight", "0.5", "--out", str(tmp_path / "run")])
    stored = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)["config"]
    assert stored["temporal_weight"] == 0.5
    history = read_jsonl(tmp_path / "run" / "history.jsonl")
    assert any("temporal" in row for row in history), "the term is logged"
