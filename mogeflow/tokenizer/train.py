"""Train a PartVQ (or ResidualVQ) tokenizer, resumably, on one process or under torchrun.

    python -m mogeflow.tokenizer.train --dataset builtin --size small --preset cpu \\
        --steps 1500 --out runs/tokenizer
    torchrun --nproc_per_node 2 -m mogeflow.tokenizer.train ... (same global batch)

The output folder holds:
    checkpoint.pt       resumable state (model, optimiser, RNG, step, config); --resume
    partition.json      the joint groups (PartVQ), plus partition_*.png plots
    metrics.jsonl       training losses and validation rows
    tokenizer/          the `FrozenTokenizer` artifact, written at the end
"""

from __future__ import annotations

import argparse
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F

from mogeflow import training as T
from mogeflow.configs import config_from_dict, config_to_dict
from mogeflow.data import WindowDataset, load_dataset
from mogeflow.data.dataset import MotionDataset
from mogeflow.data.normalization import Normalizer
from mogeflow.motion.features import FeatureSlices
from mogeflow.tokenizer.base import CodebookTokenizer
from mogeflow.tokenizer.config import PRESETS, TrainConfig, train_preset
from mogeflow.tokenizer.frozen import FrozenTokenizer, build_tokenizer
from mogeflow.tokenizer.metrics import code_statistics, mpjpe_mm
from mogeflow.tokenizer.partition import PARTITION_FILE, Partition, resolve_partition

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.jsonl"
FROZEN_DIR = "tokenizer"


@dataclass
class TrainResult:
    """What `train_tokenizer` returns (on every rank)."""

    tokenizer: FrozenTokenizer
    history: list[dict]
    out_dir: Path


def tokenizer_loss(recon: torch.Tensor, target: torch.Tensor, commit: torch.Tensor,
                   config: TrainConfig, ric: slice) -> tuple[torch.Tensor, dict]:
    """smooth-L1(recon, x) + ric_weight * smooth-L1 on the ric dims + commitment * commit."""
    rec = F.smooth_l1_loss(recon, target)
    ric_loss = F.smooth_l1_loss(recon[..., ric], target[..., ric])
    loss = rec + config.ric_weight * ric_loss + config.commitment * commit
    return loss, {"recon": rec.detach(), "ric": ric_loss.detach(), "commit": commit.detach()}


def _partition_for(config: TrainConfig, dataset: MotionDataset, out_dir: Path,
                   resume: bool) -> Partition | None:
    if config.tokenizer.kind != "partvq":
        return None
    saved = out_dir / PARTITION_FILE
    if resume and saved.exists():
        return Partition.load(saved)
    table = dataset.clips("train")
    clips = [table.clip(i) for i in range(len(table))]
    part = resolve_partition(config.partition, clips, dataset.skeleton,
                             num_groups=config.num_groups, seed=config.seed)
    if T.is_main():
        # matplotlib only where plots are written (not in every DDP worker or import)
        from mogeflow.tokenizer.plots import save_partition_plots

        part.save(saved)
        save_partition_plots(part, out_dir)
    return part


def _validation_windows(dataset: MotionDataset, config: TrainConfig) -> WindowDataset | None:
    split = "val" if "val" in dataset.splits else None
    if split is None:
        warnings.warn(f"{dataset.name} has no val split; training runs without validation",
                      stacklevel=3)
        return None
    return WindowDataset(dataset, split, window=config.window, stride=config.window)


def _batch(windows: WindowDataset, indices: torch.Tensor, device) -> torch.Tensor:
    return torch.stack([windows[int(i)]["features"] for i in indices]).to(device)


@torch.no_grad()
def validate(model: CodebookTokenizer, windows: WindowDataset, normalizer: Normalizer,
             config: TrainConfig, device) -> dict:
    """Feature L1 (normalised), MPJPE in mm (global and root-aligned) on recovered joints,
    and per-codebook usage / perplexity / dead codes over the validation windows."""
    was_training = model.training
    model.eval()
    n = min(len(windows), config.val_batches * config.batch_size)
    l1 = mp_g = mp_l = 0.0
    codes = []
    for start in range(0, n, config.batch_size):
        x = _batch(windows, torch.arange(start, min(start + config.batch_size, n)), device)
        out = model(x)
        w = x.shape[0] / n
        l1 += float((out.reconstruction - x).abs().mean()) * w
        g, loc = mpjpe_mm(normalizer.denormalize(out.reconstruction), normalizer.denormalize(x),
                          model.config.skeleton)
        mp_g, mp_l = mp_g + g * w, mp_l + loc * w
        codes.append(out.quantizer.codes.reshape(-1, model.num_codebooks))
    model.train(was_training)
    stats = code_statistics(torch.cat(codes), model.config.num_codes)
    return {"feature_l1": l1, "mpjpe_mm": mp_g, "mpjpe_root_aligned_mm": mp_l,
            "usage": stats["usage"], "perplexity": stats["perplexity"],
            "dead_codes": stats["dead_codes"]}


def train_tokenizer(dataset: MotionDataset, config: TrainConfig, out_dir: str | Path, *,
                    resume: bool = False, device: str | torch.device | None = None,
                    stop_after: int | None = None, progress: bool = True) -> TrainResult:
    """Train a tokenizer on `dataset`'s train split and freeze it into OUT/tokenizer.

    Under torchrun every process calls this with the same arguments; each loads its shard of
    the global batch of `config.batch_size` windows, so the run matches one process.
    With `resume`, training continues from OUT/checkpoint.pt to bit-identical results.
    `stop_after` ends the run (with a checkpoint) after that many steps in total, as an
    interruption would; the schedule still runs to `config.steps`.
    """
    out_dir = Path(out_dir)
    ctx = T.init_distributed(device)
    ckpt_path = out_dir / CHECKPOINT
    if resume and not ckpt_path.exists():
        raise FileNotFoundError(f"--resume given but {ckpt_path} does not exist; start without "
                                f"--resume or point --out at the run to continue")
    if not resume and ckpt_path.exists():
        raise FileExistsError(f"{ckpt_path} exists; pass --resume to continue that run or "
                              f"choose another --out")
    T.seed_everything(config.seed)
    partition = _partition_for(config, dataset, out_dir, resume)
    normalizer = dataset.normalizer("tokenizer")
    windows = WindowDataset(dataset, "train", window=config.window)
    val_windows = _validation_windows(dataset, config)
    torch.manual_seed(config.seed)
    model = T.wrap_ddp(build_tokenizer(config.tokenizer, partition), ctx)
    core: CodebookTokenizer = T.unwrap(model)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, betas=config.betas,
                            weight_decay=config.weight_decay)
    sampler = T.GlobalBatchSampler(len(windows), config.batch_size, seed=config.seed,
                                   rank=ctx.rank, world_size=ctx.world_size)
    start, history = 0, []
    if resume:
        ck = T.load_checkpoint(ckpt_path, model=model, optimizer=opt, map_location=ctx.device)
        if ck.config != config_to_dict(config):
            raise ValueError(f"{ckpt_path} was written with a different TrainConfig; resume "
                             f"with the same settings (its config: {ck.config})")
        start, history = ck.step, list(ck.extra.get("history", []))
    else:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / METRICS).unlink(missing_ok=True)
    ric = FeatureSlices.for_skeleton(dataset.skeleton).ric
    model.train()
    bar = T.Progress(total=config.steps, initial=start, desc=f"tokenizer {config.tokenizer.kind}",
                     disable=None if progress else True)
    end = config.steps if stop_after is None else min(stop_after, config.steps)
    for step in range(start, end):
        T.set_lr(opt, T.lr_at(step, base_lr=config.lr, warmup_steps=config.warmup_steps,
                              total_steps=config.steps, schedule=config.schedule,
                              min_lr_ratio=config.min_lr_ratio))
        x = _batch(windows, sampler.local_indices(step), ctx.device)
        out = model(x)
        loss, parts = tokenizer_loss(out.reconstruction, x, out.quantizer.commit_loss, config,
                                     ric)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if config.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        opt.step()
        usage = float(out.quantizer.usage.mean())
        row = {"step": step + 1, "loss": float(T.all_reduce_mean(loss.detach())),
               **{k: float(T.all_reduce_mean(v)) for k, v in parts.items()},
               "usage": usage, "lr": opt.param_groups[0]["lr"]}
        history.append(row)
        T.append_jsonl(out_dir / METRICS, row)
        bar.step(loss=row["loss"], usage=f"{usage:.0%}")
        done = step + 1
        if val_windows is not None and (done % config.val_every == 0 or done == config.steps):
            val = {"step": done, "split": "val",
                   **validate(core, val_windows, normalizer, config, ctx.device)}
            history.append(val)
            T.append_jsonl(out_dir / METRICS, val)
            bar.write(f"step {done}: val L1 {val['feature_l1']:.4f}, MPJPE "
                      f"{val['mpjpe_mm']:.1f} mm (root-aligned "
                      f"{val['mpjpe_root_aligned_mm']:.1f}), usage "
                      f"{min(val['usage']):.0%}..{max(val['usage']):.0%}")
        if done % config.ckpt_every == 0 or done == end:
            T.save_checkpoint(ckpt_path, model=model, optimizer=opt, step=done, config=config,
                              extra={"history": history})
    bar.close()
    frozen = FrozenTokenizer(build_tokenizer(config.tokenizer, partition), normalizer,
                             partition, dataset.fingerprint)
    frozen.model.load_state_dict(core.state_dict())
    frozen.to(ctx.device)
    if T.is_main():
        frozen.save(out_dir / FROZEN_DIR)
    return TrainResult(tokenizer=frozen, history=history, out_dir=out_dir)


def _parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m mogeflow.tokenizer.train",
                                description="Train and freeze a PartVQ / RVQ motion tokenizer.")
    p.add_argument("--dataset", default="builtin", help="'builtin' or a HumanML3D-layout folder")
    p.add_argument("--size", default="tiny", help="built-in corpus size (tiny/small/full)")
    p.add_argument("--preset", default="cpu", choices=PRESETS)
    p.add_argument("--kind", choices=("partvq", "rvq"), help="tokenizer kind (default partvq)")
    p.add_argument("--partition", help="'data', 'paper' or a partition JSON (default data)")
    p.add_argument("--steps", type=int, help="optimiser steps (default: the preset's)")
    p.add_argument("--batch-size", type=int, help="global batch (default: the preset's)")
    p.add_argument("--seed", type=int, help="seed (default 0)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--resume", action="store_true",
                   help="continue OUT/checkpoint.pt with its stored settings")
    p.add_argument("--stop-after", type=int, help="stop (with a checkpoint) after this step")
    p.add_argument("--device", help="cpu / cuda (default: cuda when available)")
    return p.parse_args(argv)


def main(argv=None) -> None:
    args = _parse(argv)
    overrides = {k: v for k, v in {"kind": args.kind, "partition": args.partition,
                                   "steps": args.steps, "batch_size": args.batch_size,
                                   "seed": args.seed}.items() if v is not None}
    config = train_preset(args.preset, **overrides)
    if args.resume and (Path(args.out) / CHECKPOINT).exists():
        stored = torch.load(Path(args.out) / CHECKPOINT, weights_only=True)["config"]
        config = config_from_dict(TrainConfig, stored)
    dataset = load_dataset(args.dataset, size=args.size)
    result = train_tokenizer(dataset, config, args.out, resume=args.resume, device=args.device,
                             stop_after=args.stop_after)
    T.log(f"saved {result.tokenizer} to {result.out_dir / FROZEN_DIR}")
    T.shutdown_distributed()


if __name__ == "__main__":
    main()
