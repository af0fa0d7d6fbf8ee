"""Both cpu tokenizers trained to their plateau, with curves, the plateau test and the floor.

    python bench/tokenizer_plateau.py --steps 8000                    # PartVQ and ResidualVQ
    python bench/tokenizer_plateau.py --kind rvq --steps 8000 --train-only   # one, in parallel
    python bench/tokenizer_plateau.py --steps 2000 --temporal-weight 1 --tag temporal1
    python bench/tokenizer_plateau.py --kind partvq --steps 6000 --seed 1 --tag seed1

Trains the `cpu` tokenizer preset for `--steps` (validation every `--val-every` steps) on the
small built-in corpus, the PartVQ and a ResidualVQ matched to its parameter count, into
runs/bench_plateau/ (keyed by dataset and config; an interrupted run resumes). Then, per kind:
- the plateau test of the validation root-aligned MPJPE and feature L1 over the last 20% of
  steps (`mogeflow.training.plateau`: the least-squares change within 2 standard errors of 0);
- the reconstruction rows of the protocol (test split, `--repeats` repeats) with the shipped
  evaluator, the floor of any prior trained on that tokenizer.
`--temporal-weight` sets the frame-difference loss (`TrainConfig.temporal_weight`, a departure
from the reference; the cpu preset's is 0, the reference's loss). Writes
bench/results/tokenizer_plateau[_<tag>].{json,md,png}.
Use the folders it prints with `python bench/quality.py --partvq ... --rvq ...` to compare
priors on them.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

from bench.common import RESULTS, write_result  # noqa: E402

WORK = Path(__file__).resolve().parents[1] / "runs" / "bench_plateau"
CURVES = ("val_mpjpe_root_aligned_mm", "val_feature_l1")
KINDS = ("partvq", "rvq")


def configs(dataset, steps: int, val_every: int, temporal_weight: float | None = None,
            seed: int = 0) -> dict:
    """The cpu preset at `steps` for each kind; the RVQ's width matches the PartVQ's size.
    `temporal_weight` None keeps the preset's; `seed` seeds the joint grouping, the
    initialisation and the batch order alike."""
    from mogeflow.baselines.comparison import matched_rvq_config
    from mogeflow.flow.model import count_parameters
    from mogeflow.tokenizer.config import train_preset
    from mogeflow.tokenizer.partition import resolve_partition
    from mogeflow.tokenizer.partvq import PartVQ

    loss = {} if temporal_weight is None else {"temporal_weight": temporal_weight}
    part = train_preset("cpu", steps=steps, val_every=val_every, seed=seed,
                        skeleton=dataset.skeleton, **loss)
    table = dataset.clips("train")
    partition = resolve_partition(part.partition, [table.clip(i) for i in range(len(table))],
                                  dataset.skeleton, num_groups=part.num_groups, seed=part.seed)
    rvq = matched_rvq_config(part, count_parameters(PartVQ(part.tokenizer, partition.dims)))
    return {"partvq": part, "rvq": rvq}


def curve_figure(histories: dict[str, list[dict]], plateaus: dict[str, dict]):
    """Validation curves of every kind, the plateau test's window shaded."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(CURVES), figsize=(11, 3.8))
    for ax, key in zip(axes, CURVES, strict=True):
        for kind, history in histories.items():
            rows = [r for r in history if key in r]
            ax.plot([r["step"] for r in rows], [r[key] for r in rows], "o-", markersize=3,
                    label=f"{kind} ({'flat' if plateaus[kind][key]['flat'] else 'not flat'})")
            p = plateaus[kind][key]
            ax.axvspan(p["first"], p["last"], alpha=0.08, color="grey")
        ax.set(xlabel="step", ylabel=key.removeprefix("val_"), yscale="log",
               title=f"validation {key.removeprefix('val_')}")
        ax.legend()
    fig.tight_layout()
    return fig


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python bench/tokenizer_plateau.py")
    parser.add_argument("--kind", action="append", choices=KINDS,
                        help="partvq or rvq (repeatable; default both)")
    parser.add_argument("--steps", type=int, default=8000)
    parser.add_argument("--val-every", type=int, default=250)
    parser.add_argument("--repeats", type=int, default=5, help="protocol repeats per row")
    parser.add_argument("--work-dir", default=str(WORK))
    parser.add_argument("--train-only", action="store_true",
                        help="train (or resume) and stop: no scoring, no result file")
    parser.add_argument("--temporal-weight", type=float, default=None,
                        help="frame-difference loss weight (default: the cpu preset's, "
                             "0, the reference's loss)")
    parser.add_argument("--seed", type=int, default=0,
                        help="tokenizer seed (TrainConfig.seed); 1, 2, ... replicate a setting")
    parser.add_argument("--tag", help="added to the result's name")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads (1 when two of these run side by side)")
    args = parser.parse_args(argv if argv is not None else sys.argv[1:])

    import torch

    from mogeflow.baselines.comparison import cached_tokenizer
    from mogeflow.configs import config_to_dict
    from mogeflow.data import load_dataset
    from mogeflow.eval.protocol import evaluate, tokenizer_reconstruction
    from mogeflow.pretrained import pretrained_evaluator
    from mogeflow.tokenizer.frozen import FrozenTokenizer
    from mogeflow.training import plateau, read_jsonl

    if args.threads:
        torch.set_num_threads(args.threads)
    kinds = args.kind or list(KINDS)
    dataset = load_dataset("builtin", size="small", seed=0)
    chosen = {k: c for k, c in configs(dataset, args.steps, args.val_every,
                                       args.temporal_weight, args.seed).items() if k in kinds}
    folders = {k: cached_tokenizer(dataset, c, Path(args.work_dir)) for k, c in chosen.items()}
    for kind, folder in folders.items():
        print(f"{kind}: {folder}")
    if args.train_only:
        return

    evaluator = pretrained_evaluator("builtin")
    histories = {k: read_jsonl(f.parent / "history.jsonl") for k, f in folders.items()}
    plateaus = {k: {key: {**dataclasses.asdict(p := plateau(h, key)), "flat": p.flat,
                          "relative_change": p.relative_change} for key in CURVES}
                for k, h in histories.items()}
    tokenizers = {k: FrozenTokenizer.load(f) for k, f in folders.items()}
    result = evaluate({f"{k}_reconstruction": tokenizer_reconstruction(t)
                       for k, t in tokenizers.items()}, dataset, split="test",
                      repeats=args.repeats, evaluator=evaluator, mm_prompts=0)
    rows = {row: {m: [round(iv.mean, 4), round(iv.half_width, 4)] for m, iv in metrics.items()}
            for row, metrics in result.summary().items()}
    curves = {k: [{"step": r["step"], **{key: r[key] for key in CURVES}}
                  for r in h if CURVES[0] in r] for k, h in histories.items()}
    name = "tokenizer_plateau" + (f"_{args.tag}" if args.tag else "")
    weight = chosen[kinds[0]].temporal_weight  # the kinds share it (configs)
    fig = curve_figure(histories, plateaus)
    RESULTS.mkdir(parents=True, exist_ok=True)
    fig.savefig(RESULTS / f"{name}.png", dpi=110)
    write_result(name, {
        "dataset": dataset.name, "dataset_fingerprint": dataset.fingerprint,
        "evaluator": evaluator.fingerprint, "steps": args.steps, "repeats": args.repeats,
        "temporal_weight": weight, "seed": args.seed,
        "tokenizers": {k: {"folder": str(folders[k]), "fingerprint": t.fingerprint,
                           "config": config_to_dict(chosen[k])} for k, t in tokenizers.items()},
        "plateau": plateaus, "protocol": rows, "curves": curves})
    (RESULTS / f"{name}.md").write_text(markdown(args, weight, plateaus, rows, tokenizers, name))


def markdown(args, temporal_weight: float, plateaus: dict, rows: dict, tokenizers: dict,
             name: str) -> str:
    loss = (f", frame-difference loss weight {temporal_weight:g}"
            + (f", seed {args.seed}" if args.seed else ""))
    lines = [f"# Tokenizers trained to their plateau ({args.steps} steps, cpu preset{loss})", "",
             "Plateau test over the last 20% of steps: the least-squares change of the "
             "validation curve against its standard error (flat when within 2 of them).", "",
             "| tokenizer | curve | window | change | 2 x s.e. | relative | flat |",
             "|---|---|---|---|---|---|---|"]
    for kind, by_key in plateaus.items():
        for key, p in by_key.items():
            lines.append(f"| {kind} {tokenizers[kind].fingerprint[:12]} | {key} | "
                         f"{p['first']}..{p['last']} | {p['change']:+.4g} | "
                         f"{2 * p['noise']:.3g} | {100 * p['relative_change']:+.1f}% | "
                         f"{'yes' if p['flat'] else 'no'} |")
    lines += ["", f"Protocol rows (test split, {args.repeats} repeats, shipped evaluator):", "",
              "| row | R@3 | FID | MM-Dist | jerk / real |", "|---|---|---|---|---|"]
    for row, m in rows.items():
        cells = [f"{m[k][0]:.3f} ± {m[k][1]:.3f}" if k in m else "-"
                 for k in ("R@3", "FID", "MM-Dist", "jerk_ratio")]
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    lines += ["", f"![validation curves]({name}.png)"]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
