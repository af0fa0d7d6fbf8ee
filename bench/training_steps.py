"""Quality against optimiser steps: MoGeFlow and the categorical prior on one compute axis.

    python bench/training_steps.py --steps 1500 3000 6000 \
        --tokenizer runs/bench_plateau/tokenizer-partvq-<key>/tokenizer --root runs/bench_quality

Each step count is a complete run (warm-up, then the cosine decay to that count), not a
snapshot of a longer one: a snapshot halfway down a longer schedule is taken at a higher
learning rate and says little about a run of that length. Both priors use their cpu recipe
(`bench/flow_recipe.py`'s `endpoint_code_ce` lever: the flow at the cpu preset,
`MaskedTrainConfig.matching` of it for the categorical prior, at its own tuned lr), one frozen
PartVQ, the shipped evaluator, the small built-in corpus. Priors are cached under `--root`
with flow_recipe's keys, so both benches reuse each other's runs, and `--train-only` lets the
runs train in separate processes side by side (`--only`); `--only` without `--train-only`
scores that one prior's step axis, with no verdict against the other. Scored on the test
split (`--repeats`, 95% intervals, no MultiModality), 10 Euler / 10 decoding steps at guidance
`--guidance`.
Results: bench/results/training_steps[_<tag>].{json,md,png}, the figure with each run's
validation curve (flow loss; cross-entropy).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

from bench.common import RESULTS, shipped_evaluator, write_result  # noqa: E402
from bench.flow_recipe import (  # noqa: E402
    cached_flow,
    cached_masked,
    flow_sampler,
    lever_config,
    masked_lever_config,
    masked_sampler,
)

RECIPE = "endpoint_code_ce"
PRIORS = {"MoGeFlow": "val_flow", "categorical": "val_ce"}
METRICS = ("R@3", "FID", "MM-Dist", "Diversity", "jerk_ratio")

parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
parser.add_argument("--steps", type=int, nargs="+", default=[1500, 3000, 6000],
                    help="optimiser steps of each run (one complete run per count)")
parser.add_argument("--tokenizer", help="a frozen PartVQ folder (default: train the cpu preset "
                    "for --tokenizer-steps into --root)")
parser.add_argument("--tokenizer-steps", type=int, default=1000)
parser.add_argument("--repeats", type=int, default=5)
parser.add_argument("--guidance", type=float, default=2.0)
parser.add_argument("--root", default=None,
                    help="artifact cache (default $MOGEFLOW_CACHE/bench/flow_recipe, shared "
                    "with bench/flow_recipe.py)")
parser.add_argument("--only", choices=list(PRIORS), help="one prior only: with --train-only "
                    "to train the two side by side, or to score one prior's step axis (no "
                    "verdict against the other)")
parser.add_argument("--train-only", action="store_true",
                    help="train (or find) the runs and stop before scoring")
parser.add_argument("--tag", help="added to the result's name")
parser.add_argument("--threads", type=int, default=1)


def row_name(prior: str, steps: int) -> str:
    return f"{prior} {steps}"


def validation_curve(prior_folder: Path, key: str) -> list[tuple[int, float]]:
    """(step, value) of validation metric `key` from the run's history.jsonl (beside the
    prior folder)."""
    from mogeflow.training import read_jsonl
    from mogeflow.training.loop import HISTORY

    history = prior_folder.parent / HISTORY
    if not history.is_file():
        raise FileNotFoundError(f"{history}: the run's training history is missing; retrain "
                                f"the run (delete {prior_folder.parent}) to record it")
    return [(r["step"], r[key]) for r in read_jsonl(history) if key in r]


def steps_figure(summary: dict, steps: list[int], curves: dict, priors: list[str]):
    """FID and R@3 against steps (95% intervals; the tokenizer's FID and real motion's R@3
    interval shaded), and every run's validation curve, for each of `priors`."""
    import matplotlib.pyplot as plt

    colours = dict(zip(PRIORS, ("tab:blue", "tab:orange"), strict=True))
    fig, axes = plt.subplots(1, 2 + len(priors), figsize=(4 * (2 + len(priors)), 3.8))
    for prior in priors:
        colour = colours[prior]
        for ax, metric in zip(axes[:2], ("FID", "R@3"), strict=True):
            cells = [summary[row_name(prior, s)][metric] for s in steps]
            ax.errorbar(steps, [c["mean"] for c in cells], [c["half_width"] for c in cells],
                        fmt="o-", capsize=3, color=colour, label=prior)
    floor = summary["tokenizer reconstruction"]["FID"]
    axes[0].axhline(floor["mean"], color="grey", ls="--", label="tokenizer floor")
    real = summary["real motion"]["R@3"]
    axes[1].axhspan(real["mean"] - real["half_width"], real["mean"] + real["half_width"],
                    color="grey", alpha=0.25, label="real motion")
    for ax, metric in zip(axes[:2], ("FID", "R@3"), strict=True):
        ax.set(xlabel="optimiser steps", ylabel=metric, xscale="log", xticks=steps,
               xticklabels=[str(s) for s in steps], title=f"{metric} (test, 95% intervals)")
        ax.minorticks_off()
        ax.legend()
    for ax, prior in zip(axes[2:], priors, strict=True):
        key = PRIORS[prior]
        for s in steps:
            points = curves[row_name(prior, s)]
            ax.plot([p[0] for p in points], [p[1] for p in points], "o-", markersize=2,
                    label=f"{s}-step run")
        ax.set(xlabel="step", ylabel=key, title=f"{prior}: validation {key.removeprefix('val_')}")
        ax.legend()
    fig.tight_layout()
    return fig


def markdown(summary: dict, steps: list[int], curves: dict, header: str, name: str,
             priors: list[str]) -> str:
    from mogeflow.baselines.comparison import interval_cell
    from mogeflow.eval.protocol import Interval

    floor = summary["tokenizer reconstruction"]["FID"]["mean"]
    lines = [header, "", "| row | " + " | ".join(METRICS) + " | FID / reconstruction FID | "
             "validation loss: last (lowest at step) |", "|---" * (len(METRICS) + 3) + "|"]
    for row, values in summary.items():
        cells = " | ".join(interval_cell(values.get(m)) for m in METRICS)
        ratio = f"{values['FID']['mean'] / floor:.2f}" if "FID" in values else "-"
        curve = curves.get(row)
        if curve:
            low = min(curve, key=lambda p: p[1])
            val = f"{curve[-1][1]:.3f} ({low[1]:.3f} at {low[0]})"
        else:
            val = "-"
        lines.append(f"| {row} | {cells} | {ratio} | {val} |")
    if len(priors) < 2:
        lines += ["", f"{priors[0]} only: no verdict against the other prior."]
    else:
        lines += ["", "Verdict per step count (FID, 95% intervals):", ""]
        for s in steps:
            flow = Interval(**summary[row_name("MoGeFlow", s)]["FID"])
            cat = Interval(**summary[row_name("categorical", s)]["FID"])
            verdict = ("MoGeFlow lower, intervals apart" if flow.below(cat) else
                       "categorical lower, intervals apart" if cat.below(flow) else
                       "level (intervals overlap)")
            lines.append(f"- {s} steps: MoGeFlow {flow} against categorical {cat}: {verdict}")
    lines += ["", f"![quality against steps]({name}.png)"]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    args = parser.parse_args(argv if argv is not None else [])

    import torch

    from mogeflow.baselines.comparison import cached_tokenizer
    from mogeflow.data import load_dataset
    from mogeflow.data.split_cache import cache_root
    from mogeflow.eval.protocol import evaluate, tokenizer_reconstruction
    from mogeflow.fingerprint import short
    from mogeflow.flow.code_captions import code_caption_sets
    from mogeflow.tokenizer.config import train_preset
    from mogeflow.tokenizer.frozen import FrozenTokenizer

    if any(s < 1 for s in args.steps):
        raise SystemExit(f"--steps must be positive, got {args.steps}")
    steps = sorted(set(args.steps))
    torch.set_num_threads(args.threads)
    root = Path(args.root) if args.root else cache_root() / "bench" / "flow_recipe"
    dataset = load_dataset("builtin", size="small")
    evaluator = shipped_evaluator(dataset)
    tok_dir = (Path(args.tokenizer) if args.tokenizer else
               cached_tokenizer(dataset, train_preset("cpu", steps=args.tokenizer_steps), root))
    tokenizer = FrozenTokenizer.load(tok_dir)
    sets = code_caption_sets(tokenizer, dataset, root / f"codes-{short(tokenizer.fingerprint)}")

    folders, seconds = {}, {}
    for s in steps:
        if args.only in (None, "MoGeFlow"):
            began = time.perf_counter()
            folders[row_name("MoGeFlow", s)] = cached_flow(
                RECIPE, lever_config(RECIPE, s), tokenizer, tok_dir, sets, root)
            seconds[f"train MoGeFlow {s}"] = time.perf_counter() - began
        if args.only in (None, "categorical"):
            began = time.perf_counter()
            folders[row_name("categorical", s)] = cached_masked(
                masked_lever_config(RECIPE, s), tokenizer, sets, root)
            seconds[f"train categorical {s}"] = time.perf_counter() - began
    if args.train_only:
        print("trained:", ", ".join(f"{row} -> {folder}" for row, folder in folders.items()))
        return

    rows, parameters, curves = {}, {}, {}
    for row, folder in folders.items():
        prior = row.split(" ")[0]
        curves[row] = validation_curve(folder, PRIORS[prior])
        sampler, parameters[row] = (flow_sampler if prior == "MoGeFlow" else
                                    masked_sampler)(folder, tokenizer)
        rows[row] = sampler(args.guidance)
    rows["tokenizer reconstruction"] = tokenizer_reconstruction(tokenizer)
    began = time.perf_counter()
    result = evaluate(rows, dataset, split="test", repeats=args.repeats, mm_prompts=0,
                      evaluator=evaluator)
    seconds["scoring"] = time.perf_counter() - began
    table = result.to_dict()
    summary = table["summary"]
    name = "training_steps" + (f"_{args.tag}" if args.tag else "")
    write_result(name, {"steps": steps, "recipe": RECIPE, "guidance": args.guidance,
                        "repeats": args.repeats, "tokenizer": str(tok_dir),
                        "tokenizer_fingerprint": tokenizer.fingerprint,
                        "evaluator_fingerprint": evaluator.fingerprint,
                        "priors": {row: str(folder) for row, folder in folders.items()},
                        "parameters": parameters, "validation_curves": curves,
                        "table": table, "seconds": seconds})
    header = (f"# Quality against optimiser steps (test split, {args.repeats} repeats, small "
              f"corpus; tokenizer {short(tokenizer.fingerprint)}, shipped evaluator "
              f"{short(evaluator.fingerprint)}; 10 sampling steps, guidance {args.guidance:g}; "
              "each step count a complete run)")
    priors = [args.only] if args.only else list(PRIORS)
    (RESULTS / f"{name}.md").write_text(markdown(summary, steps, curves, header, name, priors))
    steps_figure(summary, steps, curves, priors).savefig(RESULTS / f"{name}.png", dpi=110)


if __name__ == "__main__":
    main(sys.argv[1:])
