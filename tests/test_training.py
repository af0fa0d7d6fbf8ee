"""The shared training utilities: configs, checkpoints, resume, EMA, lr, sampler, DDP."""

from __future__ import annotations

import random
from dataclasses import dataclass, field

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp
from ddp_group import join_group, leave_group

from mogeflow import training as T
from mogeflow.configs import config_from_dict, load_config, save_config


@dataclass
class _Inner:
    width: int = 8
    kernels: tuple[int, ...] = (3, 4)


@dataclass
class _Config:
    name: str = "x"
    lr: float = 1e-3
    inner: _Inner = field(default_factory=_Inner)
    groups: list[list[int]] = field(default_factory=lambda: [[0, 1], [2]])
    note: str | None = None


def test_config_json_round_trip(tmp_path):
    cfg = _Config(name="y", inner=_Inner(width=16, kernels=(5,)), note="n")
    save_config(cfg, tmp_path / "c.json")
    back = load_config(_Config, tmp_path / "c.json")
    assert back == cfg and isinstance(back.inner, _Inner) and back.inner.kernels == (5,)


def test_config_unknown_key_is_an_error():
    with pytest.raises(ValueError, match="unknown _Config settings \\['typo'\\]"):
        config_from_dict(_Config, {"typo": 1})


def test_lr_warmup_then_cosine():
    kw = dict(base_lr=1.0, warmup_steps=4, total_steps=14)
    assert T.lr_at(0, **kw) == pytest.approx(0.25)
    assert T.lr_at(3, **kw) == pytest.approx(1.0)
    assert T.lr_at(9, **kw) == pytest.approx(0.5)
    assert T.lr_at(14, **kw) == pytest.approx(0.0)
    assert T.lr_at(100, base_lr=1.0, warmup_steps=4, schedule="constant") == 1.0
    with pytest.raises(ValueError, match="unknown lr schedule"):
        T.lr_at(0, base_lr=1.0, schedule="linear")


def test_ema_tracks_average():
    model = torch.nn.Linear(2, 1, bias=False)
    torch.nn.init.zeros_(model.weight)
    ema = T.EMA(model, decay=0.5)
    with torch.no_grad():
        model.weight.fill_(1.0)
    ema.update(model)
    ema.update(model)
    assert torch.allclose(ema.shadow["weight"], torch.full((1, 2), 0.75))
    target = torch.nn.Linear(2, 1, bias=False)
    ema.copy_to(target)
    assert torch.allclose(target.weight, torch.full((1, 2), 0.75))


def test_sampler_shards_rebuild_global_batch_and_cover_epochs():
    one = T.GlobalBatchSampler(10, 4, seed=3)
    shards = [T.GlobalBatchSampler(10, 4, seed=3, rank=r, world_size=2) for r in range(2)]
    for step in range(6):
        g = one.global_indices(step)
        assert torch.equal(torch.cat([s.local_indices(step) for s in shards]), g)
    first_epoch = torch.cat([one.global_indices(s) for s in range(5)])[:10]
    assert sorted(first_epoch.tolist()) == list(range(10))
    with pytest.raises(ValueError, match="multiple of the world size"):
        T.GlobalBatchSampler(10, 5, world_size=2)


def _train_linear(steps: int, ckpt=None, resume=False, sampler_rank=0, world=1):
    """A tiny run that draws from every RNG the utilities save (python, numpy, torch, gen)."""
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.ReLU(), torch.nn.Linear(8, 1))
    opt = torch.optim.AdamW(model.parameters(), lr=1e-2)
    ema = T.EMA(model, decay=0.9)
    noise = torch.Generator().manual_seed(5)
    data_x = torch.linspace(-1, 1, 60).reshape(20, 3)
    data_y = data_x.sum(1, keepdim=True) ** 2
    sampler = T.GlobalBatchSampler(20, 4, seed=1, rank=sampler_rank, world_size=world)
    start = 0
    if resume:
        start = T.load_checkpoint(ckpt, model=model, optimizer=opt, ema=ema,
                                  generators={"noise": noise}).step
    for step in range(start, steps):
        idx = sampler.local_indices(step)
        jitter = random.random() * 1e-3 + float(np.random.rand()) * 1e-3
        x = data_x[idx] + torch.randn(idx.shape[0], 3, generator=noise) * 0.01 + jitter
        loss = torch.nn.functional.mse_loss(model(x), data_y[idx]) + torch.rand(()) * 0
        opt.zero_grad()
        loss.backward()
        T.set_lr(opt, T.lr_at(step, base_lr=1e-2, warmup_steps=3, total_steps=20))
        opt.step()
        ema.update(model)
    if ckpt is not None and not resume:
        T.save_checkpoint(ckpt, model=model, optimizer=opt, ema=ema, step=steps,
                          config=_Config(), generators={"noise": noise})
    return model, ema


def test_resume_is_bit_identical(tmp_path):
    ckpt = tmp_path / "ck" / "last.pt"
    T.seed_everything(0)
    straight, straight_ema = _train_linear(20)
    T.seed_everything(0)
    _train_linear(10, ckpt=ckpt)
    T.seed_everything(123)  # the resume must restore every RNG, whatever ran in between
    resumed, resumed_ema = _train_linear(20, ckpt=ckpt, resume=True)
    for a, b in zip(straight.state_dict().values(), resumed.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    for k in straight_ema.shadow:
        assert torch.equal(straight_ema.shadow[k], resumed_ema.shadow[k])
    assert not list(ckpt.parent.glob(".*tmp*")), "the atomic write left a temp file behind"
    state = torch.load(ckpt, weights_only=True)
    assert state["step"] == 10 and state["config"]["inner"]["width"] == 8


def test_load_checkpoint_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        T.load_checkpoint(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="could not be read safely"):
        T.load_checkpoint(bad)
    model = torch.nn.Linear(1, 1)
    T.save_checkpoint(tmp_path / "ok.pt", model=model, step=1)
    with pytest.raises(ValueError, match="holds no optimizer state"):
        T.load_checkpoint(tmp_path / "ok.pt", model=model,
                          optimizer=torch.optim.SGD(model.parameters(), lr=1.0))


def _ddp_worker(rank: int, world: int, rendezvous: str, out) -> None:
    join_group(rank, world, rendezvous)
    torch.set_num_threads(1)
    ctx = T.init_distributed("cpu")
    torch.manual_seed(0)
    model = T.wrap_ddp(torch.nn.Linear(3, 1), ctx)
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    sampler = T.GlobalBatchSampler(20, 4, seed=1, rank=ctx.rank, world_size=ctx.world_size)
    data_x = torch.linspace(-1, 1, 60).reshape(20, 3)
    for step in range(5):
        idx = sampler.local_indices(step)
        loss = (model(data_x[idx]) - 1.0).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    mean_loss = T.all_reduce_mean(loss.item())
    gathered = T.all_gather_cat(torch.full((1,), float(ctx.rank)))
    if ctx.is_main:
        torch.save({"w": T.unwrap(model).weight.detach().clone(), "loss": mean_loss,
                    "gathered": gathered}, out)
    del model, opt, loss
    leave_group()


def test_ddp_two_processes_match_one(tmp_path):
    torch.manual_seed(0)
    model = torch.nn.Linear(3, 1)
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    sampler = T.GlobalBatchSampler(20, 4, seed=1)
    data_x = torch.linspace(-1, 1, 60).reshape(20, 3)
    for step in range(5):
        idx = sampler.global_indices(step)
        loss = (model(data_x[idx]) - 1.0).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    out = tmp_path / "ddp.pt"
    # fork: the workers inherit the loaded modules instead of importing them again
    mp.start_processes(_ddp_worker, args=(2, str(tmp_path / "rendezvous"), str(out)), nprocs=2,
                       start_method="fork")
    got = torch.load(out, weights_only=True)
    assert torch.allclose(got["w"], model.weight.detach(), atol=1e-6)
    assert torch.equal(got["gathered"], torch.tensor([0.0, 1.0]))
    assert got["loss"] == pytest.approx(loss.item(), rel=1e-5)
