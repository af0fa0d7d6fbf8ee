"""Flow-recipe levers, one factor at a time, against the categorical prior at the same budget.

    python -m bench flow_recipe                   # demo-size: 1000-step tokenizer, 800 steps
    python bench/flow_recipe.py --steps 3000 --repeats 10 --levers paper code_ce

Every row shares one frozen PartVQ (cpu preset, `--tokenizer-steps`), one frozen evaluator
(`--evaluator-steps`), the small built-in corpus and `--steps` optimiser steps through the one
training loop; each lever changes one `FlowTrainConfig` field from the cpu preset (the paper's
recipe: t ~ U(0, 1), velocity MSE, no code loss). The masked categorical prior is trained with
`MaskedTrainConfig.matching` of the same flow config. Scored on the test split with the
standard protocol (`--repeats` repeats, 95% intervals, no MultiModality), 10 Euler steps for
the flows and 10 decoding steps for the masked prior, at each `--guidance`.

Artifacts are cached under `--root` (keyed by config), so a rerun scores without retraining.
Results: bench/results/flow_recipe_<steps>.{json,md}.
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

from bench.common import RESULTS, write_result  # noqa: E402

# one factor each, relative to the cpu preset (the paper's recipe)
LEVERS = {
    "paper": {},
    "logit_normal": {"time_sampling": "logit_normal"},
    "logit_normal_late": {"time_sampling": "logit_normal", "time_loc": 1.0},
    "endpoint": {"loss_weighting": "endpoint"},
    "code_ce": {"code_ce_weight": 1.0},
    "endpoint_code_ce": {"loss_weighting": "endpoint", "code_ce_weight": 1.0},
}
DEPARTS = {"code_ce", "endpoint_code_ce"}  # add a loss the paper does not have


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=800, help="optimiser steps per prior")
    parser.add_argument("--tokenizer-steps", type=int, default=1000)
    parser.add_argument("--evaluator-steps", type=int, default=800)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--guidance", type=float, nargs="+", default=[2.0, 4.0])
    parser.add_argument("--levers", nargs="+", default=list(LEVERS), choices=list(LEVERS))
    parser.add_argument("--no-masked", action="store_true", help="skip the categorical row")
    parser.add_argument("--root", default=None,
                        help="artifact cache (default $MOGEFLOW_CACHE/bench/flow_recipe)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv if argv is not None else [])

    import torch

    from mogeflow.baselines.comparison import cached_tokenizer, interval_cell
    from mogeflow.baselines.masked import MaskedPriorPipeline, MaskedTrainConfig, train_masked
    from mogeflow.configs import config_to_dict
    from mogeflow.data import load_dataset
    from mogeflow.data.split_cache import cache_root
    from mogeflow.eval.protocol import evaluate, tokenizer_reconstruction
    from mogeflow.eval.train_evaluator import EvaluatorTrainConfig, load_evaluator
    from mogeflow.fingerprint import fingerprint_json, short
    from mogeflow.flow.code_captions import code_caption_sets
    from mogeflow.flow.train import FlowTrainConfig, train_flow
    from mogeflow.pipeline import MoGeFlowPipeline
    from mogeflow.tokenizer.config import train_preset
    from mogeflow.tokenizer.frozen import FrozenTokenizer

    torch.set_num_threads(args.threads)
    root = Path(args.root) if args.root else cache_root() / "bench" / "flow_recipe"
    seconds: dict[str, float] = {}
    start = time.perf_counter()
    dataset = load_dataset("builtin", size="small")
    tok_dir = cached_tokenizer(dataset, train_preset("cpu", steps=args.tokenizer_steps), root)
    tokenizer = FrozenTokenizer.load(tok_dir)
    evaluator = load_evaluator(dataset, cache_dir=root / "evaluators",
                               config=EvaluatorTrainConfig(steps=args.evaluator_steps))
    sets = code_caption_sets(tokenizer, dataset, root / f"codes-{short(tokenizer.fingerprint)}")
    seconds["tokenizer_evaluator"] = time.perf_counter() - start

    rows, configs = {}, {}
    for name in args.levers:
        config = FlowTrainConfig.for_preset("cpu", steps=args.steps, **LEVERS[name])
        key = short(fingerprint_json({"tokenizer": tokenizer.fingerprint,
                                      "config": config_to_dict(config)}))
        run = root / f"flow-{name}-{key}"
        began = time.perf_counter()
        prior = (run / "prior" if (run / "prior" / "config.json").is_file() else
                 train_flow(tokenizer, *sets, config, run, cache_dir=root / "text_cache",
                            tokenizer_dir=tok_dir))
        seconds[f"train_{name}"] = time.perf_counter() - began
        pipe = MoGeFlowPipeline.from_pretrained(prior, tokenizer=tokenizer)
        configs[name] = LEVERS[name]
        for s in args.guidance:
            rows[f"{name} s={s:g}"] = (lambda c, n, seed, pipe=pipe, s=s: pipe.generate_fn(
                c, n, seed, steps=10, guidance=s, terminal="nearest"))
    if not args.no_masked:
        config = MaskedTrainConfig.matching(FlowTrainConfig.for_preset("cpu", steps=args.steps))
        key = short(fingerprint_json({"tokenizer": tokenizer.fingerprint,
                                      "config": config_to_dict(config)}))
        run = root / f"masked-{key}"
        began = time.perf_counter()
        folder = (run / "prior" if (run / "prior" / "config.json").is_file() else
                  train_masked(tokenizer, *sets, config, run, cache_dir=root / "text_cache"))
        seconds["train_masked"] = time.perf_counter() - began
        masked = MaskedPriorPipeline.from_pretrained(folder, tokenizer)
        for s in args.guidance:
            rows[f"categorical s={s:g}"] = (lambda c, n, seed, s=s: masked.generate_fn(
                c, n, seed, steps=10, guidance=s))
    rows["tokenizer reconstruction"] = tokenizer_reconstruction(tokenizer)

    began = time.perf_counter()
    result = evaluate(rows, dataset, split="test", repeats=args.repeats, mm_prompts=0,
                      evaluator=evaluator)
    seconds["scoring"] = time.perf_counter() - began
    print(result.table())
    table = result.to_dict()
    name = f"flow_recipe_{args.steps}"
    write_result(name, {"steps": args.steps, "tokenizer_steps": args.tokenizer_steps,
                        "evaluator_steps": args.evaluator_steps, "repeats": args.repeats,
                        "tokenizer": str(tok_dir), "tokenizer_fingerprint": tokenizer.fingerprint,
                        "evaluator_fingerprint": evaluator.fingerprint, "levers": configs,
                        "departs_from_paper": sorted(DEPARTS & set(configs)),
                        "table": table, "seconds": seconds})
    summary = table["summary"]
    floor = summary["tokenizer reconstruction"]["FID"]["mean"]
    metrics = ("R@3", "FID", "MM-Dist", "Diversity")
    lines = [f"# Flow recipe levers: {args.steps} steps, {args.repeats} repeats (test split, "
             f"small corpus; tokenizer {args.tokenizer_steps} steps, fingerprint "
             f"{short(tokenizer.fingerprint)}; evaluator {args.evaluator_steps} steps, "
             f"{short(evaluator.fingerprint)})", "",
             "Rows marked * add a loss the paper does not have.", "",
             "| row | " + " | ".join(metrics) + " | FID / reconstruction FID |",
             "|---" * (len(metrics) + 2) + "|"]
    for row, values in summary.items():
        mark = "*" if row.split(" ")[0] in DEPARTS else ""
        lines.append(f"| {row}{mark} | " + " | ".join(interval_cell(values.get(m))
                                                      for m in metrics)
                     + f" | {values['FID']['mean'] / floor:.2f} |")
    (RESULTS / f"{name}.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
