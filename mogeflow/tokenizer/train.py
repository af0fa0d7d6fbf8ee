"""Train a PartVQ (or ResidualVQ) tokenizer, resumably, on one process or under torchrun.

    python -m mogeflow.tokenizer.train --dataset builtin --size small --preset cpu \\
        --steps 1500 --out runs/tokenizer
    torchrun --nproc_per_node 2 -m mogeflow.tokenizer.train ... (same global batch)

Training runs through the one loop, `mogeflow.training.fit`. The output folder holds:
    checkpoint.pt       resumable state (model, optimiser, RNG, step, config, history)
    partition.json      the joint groups (PartVQ), plus partition_*.png plots
    history.jsonl       training losses and validation rows (`val_*`)
    skipped_clips.json  the training clips shorter than the window (not trained on), if any
    tokenizer/          the `FrozenTokenizer` artifact, written at the end
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F

from mogeflow import training as T
from mogeflow.configs import config_from_dict
from mogeflow.data import WindowDataset, load_dataset
from mogeflow.data.dataset import MotionDataset
from mogeflow.fingerprint import short
from mogeflow.motion.features import FeatureSlices, Normalizer
from mogeflow.tokenizer.base import CodebookTokenizer
from mogeflow.tokenizer.config import PRESETS, TrainConfig, train_preset
from mogeflow.tokenizer.frozen import FrozenTokenizer, build_tokenizer
from mogeflow.tokenizer.metrics import code_statistics, mpjpe_mm
from mogeflow.tokenizer.partition import PARTITION_FILE, Partition, resolve_partition
from mogeflow.training import CHECKPOINT, StepOutput, TrainTask
from mogeflow.training.history import Panel

FROZEN_DIR = "tokenizer"
SKIPPED_CLIPS = "skipped_clips.json"


# the figure `mogeflow.training.plots.history_figure` draws of a tokenizer run
HISTORY_PANELS = (Panel("training", ("loss", "recon"), "smooth-L1", log=True),
                  Panel("validation", ("val_mpjpe_mm", "val_mpjpe_root_aligned_mm"), "MPJPE (mm)"))


@dataclass
class TrainResult:
    """What `train_tokenizer` returns (on every rank); `tokenizer` is None when stopped early."""

    tokenizer: FrozenTokenizer | None
    history: list[dict]
    out_dir: Path


def tokenizer_loss(recon: torch.Tensor, target: torch.Tensor, commit: torch.Tensor,
                   config: TrainConfig, ric: slice) -> tuple[torch.Tensor, dict]:
    """smooth-L1(recon, x) + ric_weight * smooth-L1 on the ric dims + commitment * commit
    (+ temporal_weight * smooth-L1 of the frame differences); recon, target (B, T, F)."""
    rec = F.smooth_l1_loss(recon, target)
    ric_loss = F.smooth_l1_loss(recon[..., ric], target[..., ric])
    loss = rec + config.ric_weight * ric_loss + config.commitment * commit
    parts = {"recon": rec.detach(), "ric": ric_loss.detach(), "commit": commit.detach()}
    if config.temporal_weight > 0:
        temporal = F.smooth_l1_loss(recon.diff(dim=1), target.diff(dim=1))
        loss = loss + config.temporal_weight * temporal
        parts["temporal"] = temporal.detach()
    return loss, parts


def _partition_for(config: TrainConfig, dataset: MotionDataset, out_dir: Path,
                   resuming: bool) -> Partition | None:
    if config.tokenizer.kind != "partvq":
        return None
    saved = out_dir / PARTITION_FILE
    if resuming and saved.exists():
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


class TokenizerTask(TrainTask):
    """The tokenizer's part of a training run: motion windows, reconstruction loss, validation."""

    def __init__(self, model: CodebookTokenizer, config: TrainConfig, windows: WindowDataset,
                 val_windows: WindowDataset | None, normalizer: Normalizer, ric: slice,
                 dataset_fingerprint: str, device: torch.device):
        self.name = f"tokenizer {config.tokenizer.kind}"
        self.model, self.config, self.num_samples = model, config, len(windows)
        self.windows, self.val_windows, self.normalizer = windows, val_windows, normalizer
        self.ric, self.device = ric, device
        self._partners = {"dataset_fingerprint": dataset_fingerprint}

    def loss(self, model, step, sampler) -> StepOutput:
        x = _batch(self.windows, sampler.local_indices(step), self.device)
        out = model(x)
        loss, parts = tokenizer_loss(out.reconstruction, x, out.quantizer.commit_loss,
                                     self.config, self.ric)
        usage = float(out.quantizer.usage.mean())
        return StepOutput(loss, {"loss": loss.detach(), **parts, "usage": usage},
                          bar={"loss": loss.detach(), "usage": f"{usage:.0%}"})

    def validate(self, model, step) -> dict:
        if self.val_windows is None:
            return {}
        return validate(model, self.val_windows, self.normalizer, self.config, self.device)

    def partners(self) -> dict[str, str]:
        return self._partners


def train_tokenizer(dataset: MotionDataset, config: TrainConfig, out_dir: str | Path, *,
                    resume: bool = True, device: str | torch.device | None = None,
                    stop_at: int | None = None, progress: bool = True) -> TrainResult:
    """Train a tokenizer on `dataset`'s train split and freeze it into OUT/tokenizer.

    Under torchrun every process calls this with the same arguments; each loads its shard of
    the global batch of `config.batch_size` windows, so the run matches one process.
    `resume` continues from OUT/checkpoint.pt (when it exists) to bit-identical results;
    False starts over. `stop_at` ends the run (with a checkpoint) after that many steps in
    total, as an interruption would; the schedule still runs to `config.steps`, and the
    returned `tokenizer` is then None.
    """
    out_dir = Path(out_dir)
    ctx = T.init_distributed(device)
    resuming = resume and (out_dir / CHECKPOINT).exists()
    T.seed_everything(config.seed)
    partition = _partition_for(config, dataset, out_dir, resuming)
    normalizer = dataset.normalizer("tokenizer")
    windows = WindowDataset(dataset, "train", window=config.window)
    if T.is_main() and windows.skipped:
        # the warning names a few; the run folder keeps them all
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / SKIPPED_CLIPS).write_text(json.dumps(
            [dataclasses.asdict(s) for s in windows.skipped], indent=1) + "\n")
    torch.manual_seed(config.seed)
    model = build_tokenizer(config.tokenizer, partition).to(ctx.device)
    task = TokenizerTask(model, config, windows, _validation_windows(dataset, config),
                         normalizer, FeatureSlices.for_skeleton(dataset.skeleton).ric,
                         dataset.fingerprint, ctx.device)
    result = T.fit(task, T.LoopConfig.of(config), out_dir, ctx=ctx, resume=resume,
                   stop_at=stop_at, progress=progress)
    if not result.finished:
        return TrainResult(tokenizer=None, history=result.history, out_dir=out_dir)
    frozen = FrozenTokenizer(build_tokenizer(config.tokenizer, partition), normalizer,
                             partition, dataset.fingerprint)
    frozen.model.load_state_dict(result.model.state_dict())
    frozen.to(ctx.device)
    if T.is_main():
        frozen.save(out_dir / FROZEN_DIR)
    return TrainResult(tokenizer=frozen, history=result.history, out_dir=out_dir)


def tokenizer_for(dataset: MotionDataset, pretrained: str | None, config: TrainConfig,
                  out_dir: str | Path, *, device: str | torch.device | None = None,
                  progress: bool = True) -> TrainResult:
    """The tokenizer of the pretrained pipeline `pretrained` ("builtin"), copied into
    OUT/tokenizer, when it was trained on `dataset` (the same corpus fingerprint) and is the
    model `config` describes (`config.tokenizer`); else `train_tokenizer(dataset, config,
    out_dir)`, saying why.

    The shipped one was trained for 6000 steps, which a short preset cannot afford, and a
    prior trained on it compares with the committed benchmark's rows (the same tokenizer).
    Its `history` is the validation rows of that training run. On any other corpus,
    a user's HumanML3D folder included, the tokenizer is trained here.
    """
    if pretrained is not None:
        from mogeflow.pretrained import pretrained_tokenizer_folder, pretrained_tokenizer_history

        source = pretrained_tokenizer_folder(pretrained)
        shipped = FrozenTokenizer.load(source)
        theirs, ours = shipped.model.config, config.tokenizer
        if shipped.dataset_fingerprint != dataset.fingerprint:
            why = (f"was trained on corpus {short(shipped.dataset_fingerprint)}, not on "
                   f"{dataset.name} ({short(dataset.fingerprint)})")
        elif theirs != ours:
            why = "is another model than the configured one (" + ", ".join(
                f"{f.name} {getattr(theirs, f.name)!r} against {getattr(ours, f.name)!r}"
                for f in dataclasses.fields(ours)
                if getattr(theirs, f.name) != getattr(ours, f.name)) + ")"
        else:
            target = Path(out_dir) / FROZEN_DIR
            target.parent.mkdir(parents=True, exist_ok=True)
            # the copy is verified when it is next loaded (01 loads it to export codes)
            shutil.copytree(source, target, dirs_exist_ok=True)
            history = pretrained_tokenizer_history(pretrained)
            print(f"tokenizer: the pretrained {pretrained!r} {ours.kind} "
                  f"({short(shipped.fingerprint)}), trained for {history[-1]['step']} steps on "
                  f"this corpus ({short(dataset.fingerprint)}), instead of a "
                  f"{config.steps}-step run here")
            return TrainResult(tokenizer=shipped.to(device or "cpu"), history=history,
                               out_dir=Path(out_dir))
        print(f"tokenizer: the pretrained {pretrained!r} one {why}; training this dataset's "
              f"own ({config.steps} steps)")
    return train_tokenizer(dataset, config, out_dir, device=device, progress=progress)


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
    p.add_argument("--temporal-weight", type=float,
                   help="weight of the frame-difference loss (default 0, the reference's)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--no-resume", action="store_true",
                   help="start over even when OUT holds a checkpoint (default: continue it "
                        "with its stored settings)")
    p.add_argument("--stop-at", type=int, help="stop (with a checkpoint) after this step")
    p.add_argument("--device", help="cpu / cuda (default: cuda when available)")
    return p.parse_args(argv)


def main(argv=None) -> None:
    args = _parse(argv)
    overrides = {k: v for k, v in {"kind": args.kind, "partition": args.partition,
                                   "steps": args.steps, "batch_size": args.batch_size,
                                   "seed": args.seed, "temporal_weight": args.temporal_weight
                                   }.items() if v is not None}
    config = train_preset(args.preset, **overrides)
    if not args.no_resume and (Path(args.out) / CHECKPOINT).exists():
        stored = torch.load(Path(args.out) / CHECKPOINT, weights_only=True)["config"]
        config = config_from_dict(TrainConfig, stored)
    dataset = load_dataset(args.dataset, size=args.size)
    result = train_tokenizer(dataset, config, args.out, resume=not args.no_resume,
                             device=args.device, stop_at=args.stop_at)
    if result.tokenizer is None:
        T.log(f"stopped at step {args.stop_at}; run again to continue from {args.out}")
    else:
        T.log(f"saved {result.tokenizer} to {result.out_dir / FROZEN_DIR}")
    T.shutdown_distributed()


if __name__ == "__main__":
    main()
