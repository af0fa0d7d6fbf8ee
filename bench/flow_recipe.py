"""Flow-recipe levers, one factor at a time, against the categorical prior at the same budget.

    python -m bench flow_recipe                   # demo-size: 1000-step tokenizer, 800 steps
    python bench/flow_recipe.py --steps 3000 --repeats 10 --levers paper code_ce
    python bench/flow_recipe.py --steps 3000 --repeats 5 --default-evaluator \
        --tokenizer runs/bench_plateau/tokenizer-partvq-<key>/tokenizer \
        --root runs/bench_quality --levers endpoint_code_ce ema0.9995 --tag plateau

Every row shares one frozen PartVQ (cpu preset, `--tokenizer-steps`, or a given `--tokenizer`
folder), one frozen evaluator (`--evaluator-steps`, or the shipped one with
`--default-evaluator`, as bench/quality.py uses), the small built-in corpus and `--steps`
optimiser steps through the one training loop. Each lever names a whole set of
`FlowTrainConfig` overrides of the cpu preset: the first group rebuilds the paper's recipe
(t ~ U(0, 1), velocity MSE, no code loss, no clip positions) and changes one thing of it;
`endpoint_code_ce` is the cpu preset itself, and the second group changes one thing of that.
The cpu preset reads clip positions since 2026-12-24 (`no_clip_position` is the preset before):
rows of the second group in results written before then ran without them. The masked categorical
prior is trained with `MaskedTrainConfig.matching` of the cpu preset, and with `--masked-levers`
also with `matching` of those levers (an optimiser lever such as lr2e-3 then changes both priors
alike, and so does a lever of the shared transformer body, `BODY_FIELDS`, such as dropout0.1; a
lever of the flow's loss or its input/output has no categorical counterpart). Scored on
the test split with the standard protocol (`--repeats` repeats, 95% intervals, no
MultiModality), 10 Euler steps for the flows and 10 decoding steps for the masked prior, at
each `--guidance`.

Artifacts are cached under `--root` (keyed by tokenizer and config), so a rerun scores without
retraining, and `--train-only` lets levers train in separate processes side by side. Results:
bench/results/flow_recipe_<steps>[_<tag>].{json,md}.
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

from bench.common import RESULTS, check_device, shipped_evaluator, write_result  # noqa: E402

# the paper's recipe, spelled out: the cpu preset departs from it (endpoint weighting + code CE,
# and the frames' clip positions)
PAPER = {"loss_weighting": "velocity", "code_ce_weight": 0.0, "field": {"clip_position": False}}
LEVERS = {
    # one factor each relative to the paper's recipe
    "paper": PAPER,
    "logit_normal": {**PAPER, "time_sampling": "logit_normal"},
    "logit_normal_late": {**PAPER, "time_sampling": "logit_normal", "time_loc": 1.0},
    "endpoint": {**PAPER, "loss_weighting": "endpoint"},
    "code_ce": {**PAPER, "code_ce_weight": 1.0},
    # the cpu preset itself
    "endpoint_code_ce": {},
    # one factor each relative to the cpu preset
    "ema0.9995": {"ema_decay": 0.9995},
    "lr5e-4": {"lr": 5e-4},
    "lr1e-3": {"lr": 1e-3},
    "lr2e-3": {"lr": 2e-3},
    "lr4e-3": {"lr": 4e-3},
    "cpu_logit_normal": {"time_sampling": "logit_normal"},
    "code_ce3": {"code_ce_weight": 3.0},
    # the code cross-entropy's target spread over near codes by codebook geometry (tau 0.03:
    # on the shipped PartVQ the true code keeps 65% of the target on average; nearest
    # neighbours lie at d^2 ~0.05, code pairs at a median 1.3): a near miss decodes alike, so
    # it costs less
    "code_ce_geometric": {"code_ce_smoothing": 0.03},
    "self_cond": {"field": {"self_condition": True}},
    # depth against width at the cpu preset's parameter count (within 10%: +1% and +7%)
    "deep6": {"field": {"depth": 6, "hidden": 120}},
    "wide2": {"field": {"depth": 2, "hidden": 204, "heads": 6}},
    # residual-branch dropout: both priors' validation losses rise after ~2000 of 6000 steps
    "dropout0.1": {"field": {"dropout": 0.1}},
    # the categorical prior as it trained before its tuned dropout became its default (every
    # categorical row measured before then); for the flow, the cpu preset itself
    "dropout0": {"field": {"dropout": 0.0}},
    "dropout0.2": {"field": {"dropout": 0.2}},
    # each frame reads how far into its clip it is: the priors miss the captions' counts and
    # distances (bench/results/attribute_breakdown.md), which spread over the clip's length.
    # The cpu preset's default since 2026-12-24, so this lever is the preset itself (same
    # config and cache key), kept under its name for the results measured as a lever
    "clip_position": {"field": {"clip_position": True}},
    # the cpu preset as it was before: every cpu row measured before 2026-12-24
    "no_clip_position": {"field": {"clip_position": False}},
    # on top of the positions, the conditioning vector reads the clip's number of latent frames:
    # a fraction i / (n - 1) says where a frame is but not how long the clip is, which the
    # captions' counts (punch repetitions, jumps) and distances depend on
    "clip_length": {"field": {"clip_length": True}},
    # the paper's regression head (and so its flow-only loss: the code cross-entropy needs the
    # codebook head's logits) on the cpu preset's field, clip positions included
    "linear_head": {"loss_weighting": "velocity", "code_ce_weight": 0.0,
                    "field": {"velocity_head": "linear"}},
    # the paper's S field (756 wide, 12 deep, 14 heads) for a GPU (`--device cuda`), with the
    # cpu preset's recipe and clip positions; the categorical prior takes the same body through
    # `matching`. The cpu preset's lr 2e-3 is for a 1M-parameter field: 3e-4 after 500 warm-up
    # steps is an untuned start between it and the paper's 1e-4 after 2000
    "size_S": {"field_preset": "S", "field": {"velocity_head": "codebook", "clip_position": True},
               "lr": 3e-4, "warmup_steps": 500},
    # the same S field with the paper's regression head and flow-only loss (as linear_head)
    "size_S_linear_head": {"loss_weighting": "velocity", "code_ce_weight": 0.0,
                           "field_preset": "S", "field": {"clip_position": True}, "lr": 3e-4,
                           "warmup_steps": 500},
}


def lever_config(name: str, steps: int, seed: int = 0):
    """The `FlowTrainConfig` of lever `name` at `steps`, trained from `seed`: the cpu preset's
    recipe, with the field of preset "field_preset" (default the cpu preset's) and the
    lever's "field" overrides of it."""
    from mogeflow.flow.model import preset_config
    from mogeflow.flow.train import FlowTrainConfig

    overrides = dict(LEVERS[name])
    preset, field = overrides.pop("field_preset", "cpu"), overrides.pop("field", None)
    if preset != "cpu" or field is not None:
        overrides["field_config"] = preset_config(preset, **(field or {}))
    return FlowTrainConfig.for_preset("cpu", steps=steps, seed=seed, **overrides)


def masked_lever_config(name: str, steps: int, seed: int = 0):
    """The categorical prior's `MaskedTrainConfig` matching lever `name`'s budget, optimiser,
    seed and transformer body (`BODY_FIELDS` only); refuses a lever that changes nothing the
    two priors share."""
    from dataclasses import fields, replace

    from mogeflow.baselines.masked import MaskedTrainConfig
    from mogeflow.baselines.masked_model import BODY_FIELDS

    lever = dict(LEVERS[name])
    body = lever.pop("field", {})
    if lever.pop("field_preset", None):
        # a size lever: the body's size follows the flow's field through `matching`, and the
        # head it names is the flow's output, not part of the body
        body = {k: v for k, v in body.items() if k != "velocity_head"}
    shared = {f.name for f in fields(MaskedTrainConfig)}
    foreign = sorted(set(lever) - shared) + sorted(f"field.{k}"
                                                   for k in set(body) - set(BODY_FIELDS))
    if foreign:
        raise SystemExit(f"--masked-levers {name}: the lever sets {', '.join(foreign)}, which the "
                         "categorical prior does not have; give an optimiser lever (lr, EMA, "
                         "batch), a body lever (" + ", ".join(BODY_FIELDS) + ", or the "
                         "field's preset) or endpoint_code_ce")
    flow = lever_config(name, steps, seed)
    # an lr or dropout lever sets the categorical prior's too; otherwise it keeps its own tuned
    # one (TUNED_LR, TUNED_DROPOUT); `matching` takes the rest of the body from the flow's field
    config = MaskedTrainConfig.matching(flow, **({"lr": flow.lr} if "lr" in lever else {}))
    if "dropout" in body:
        config = replace(config, model=replace(config.model, dropout=body["dropout"]))
    return config


def _run_folder(root: Path, prefix: str, tokenizer, config) -> Path:
    from mogeflow.configs import config_to_dict
    from mogeflow.fingerprint import fingerprint_json, short

    key = short(fingerprint_json({"tokenizer": tokenizer.fingerprint,
                                  "config": config_to_dict(config)}))
    return root / f"{prefix}-{key}"


def cached_flow(name: str, config, tokenizer, tok_dir: Path, sets, root: Path,
                device: str = "cpu") -> Path:
    """The prior folder of flow lever `name` trained with `config` on `tokenizer` (on `device`),
    trained into `root` on first use (keyed by tokenizer and config, so other benches reuse
    it)."""
    from mogeflow.flow.train import train_flow

    run = _run_folder(root, f"flow-{name}", tokenizer, config)
    if (run / "prior" / "config.json").is_file():
        return run / "prior"
    return train_flow(tokenizer, *sets, config, run, cache_dir=root / "text_cache",
                      tokenizer_dir=tok_dir, device=device)


def cached_masked(config, tokenizer, sets, root: Path, device: str = "cpu") -> Path:
    """The categorical prior folder trained with `config` on `tokenizer`, as `cached_flow`."""
    from mogeflow.baselines.masked import train_masked

    run = _run_folder(root, "masked", tokenizer, config)
    if (run / "prior" / "config.json").is_file():
        return run / "prior"
    return train_masked(tokenizer, *sets, config, run, cache_dir=root / "text_cache",
                        device=device)


def flow_sampler(folder: Path, tokenizer, device: str = "cpu"):
    """(guidance s -> `GenerateFn` at 10 Euler steps with the nearest-code terminal, the field's
    parameter count) of a trained flow prior folder, sampled on `device` (the tokenizer moves
    there with it)."""
    from mogeflow.flow.model import count_parameters
    from mogeflow.pipeline import MoGeFlowPipeline

    pipe = MoGeFlowPipeline.from_pretrained(folder, tokenizer=tokenizer, device=device)

    def at(s: float):
        return lambda c, n, seed: pipe.generate_fn(c, n, seed, steps=10, guidance=s,
                                                   terminal="nearest")
    return at, count_parameters(pipe.prior.field)


def masked_sampler(folder: Path, tokenizer, device: str = "cpu"):
    """(guidance s -> `GenerateFn` at 10 decoding steps, the transformer's parameter count) of a
    trained categorical prior folder, sampled on `device`."""
    from mogeflow.baselines.masked import MaskedPriorPipeline
    from mogeflow.flow.model import count_parameters

    masked = MaskedPriorPipeline.from_pretrained(folder, tokenizer, device=device)

    def at(s: float):
        return lambda c, n, seed: masked.generate_fn(c, n, seed, steps=10, guidance=s)
    return at, count_parameters(masked.model)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=800, help="optimiser steps per prior")
    parser.add_argument("--tokenizer-steps", type=int, default=1000)
    parser.add_argument("--tokenizer", help="a frozen PartVQ folder to use instead of training "
                                            "one (e.g. bench/tokenizer_plateau.py's)")
    parser.add_argument("--evaluator-steps", type=int, default=800)
    parser.add_argument("--default-evaluator", action="store_true",
                        help="score with the shipped evaluator (bench/quality.py's) instead of "
                             "one trained for --evaluator-steps")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--guidance", type=float, nargs="+", default=[2.0, 4.0])
    parser.add_argument("--levers", nargs="*", default=list(LEVERS), choices=list(LEVERS))
    parser.add_argument("--no-masked", action="store_true", help="skip the categorical row")
    parser.add_argument("--masked-levers", nargs="+", default=["endpoint_code_ce"],
                        choices=list(LEVERS), help="train the categorical prior with "
                        "MaskedTrainConfig.matching of each of these levers' configs")
    parser.add_argument("--root", default=None,
                        help="artifact cache (default $MOGEFLOW_CACHE/bench/flow_recipe)")
    parser.add_argument("--train-only", action="store_true",
                        help="train (or find) the levers' priors and stop before scoring")
    parser.add_argument("--tag", help="added to the result's name")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cpu",
                        help="train and sample the priors here (e.g. cuda for the size_S levers)")
    parser.add_argument("--seed", type=int, default=0,
                        help="training seed of every prior (the sampling draws stay the same, "
                             "so rows of two seeds pair by repeat); a seed other than 0 is "
                             "added to the result's name")
    args = parser.parse_args(argv if argv is not None else [])

    import torch

    from mogeflow.baselines.comparison import cached_tokenizer, interval_cell
    from mogeflow.data import load_dataset
    from mogeflow.data.split_cache import cache_root
    from mogeflow.eval.protocol import evaluate, tokenizer_reconstruction
    from mogeflow.eval.train_evaluator import EvaluatorTrainConfig, load_evaluator
    from mogeflow.fingerprint import short
    from mogeflow.flow.code_captions import code_caption_sets
    from mogeflow.tokenizer.config import train_preset
    from mogeflow.tokenizer.frozen import FrozenTokenizer

    check_device(args.device)
    torch.set_num_threads(args.threads)
    root = Path(args.root) if args.root else cache_root() / "bench" / "flow_recipe"
    seconds: dict[str, float] = {}
    start = time.perf_counter()
    dataset = load_dataset("builtin", size="small")
    tok_dir = (Path(args.tokenizer) if args.tokenizer else
               cached_tokenizer(dataset, train_preset("cpu", steps=args.tokenizer_steps), root))
    tokenizer = FrozenTokenizer.load(tok_dir)
    evaluator = (shipped_evaluator(dataset) if args.default_evaluator else
                 load_evaluator(dataset, cache_dir=root / "evaluators",
                                config=EvaluatorTrainConfig(steps=args.evaluator_steps)))
    sets = code_caption_sets(tokenizer, dataset, root / f"codes-{short(tokenizer.fingerprint)}")
    seconds["tokenizer_evaluator"] = time.perf_counter() - start

    rows, configs, parameters, departs = {}, {}, {}, []
    for name in args.levers:
        config = lever_config(name, args.steps, args.seed)
        began = time.perf_counter()
        prior = cached_flow(name, config, tokenizer, tok_dir, sets, root, args.device)
        seconds[f"train_{name}"] = time.perf_counter() - began
        configs[name] = LEVERS[name]
        if config.code_ce_weight > 0:
            departs.append(name)
        sampler, parameters[name] = flow_sampler(prior, tokenizer, args.device)
        for s in args.guidance:
            rows[f"{name} s={s:g}"] = sampler(s)
    for name in ([] if args.no_masked else args.masked_levers):
        config = masked_lever_config(name, args.steps, args.seed)
        began = time.perf_counter()
        folder = cached_masked(config, tokenizer, sets, root, args.device)
        row = "categorical" if name == "endpoint_code_ce" else f"categorical_{name}"
        seconds[f"train_{row}"] = time.perf_counter() - began
        sampler, parameters[row] = masked_sampler(folder, tokenizer, args.device)
        for s in args.guidance:
            rows[f"{row} s={s:g}"] = sampler(s)
    if args.train_only:
        print(f"trained: {', '.join(configs)} under {root}")
        return
    rows["tokenizer reconstruction"] = tokenizer_reconstruction(tokenizer)

    began = time.perf_counter()
    result = evaluate(rows, dataset, split="test", repeats=args.repeats, mm_prompts=0,
                      evaluator=evaluator)
    seconds["scoring"] = time.perf_counter() - began
    print(result.table())
    table = result.to_dict()
    name = (f"flow_recipe_{args.steps}" + (f"_{args.tag}" if args.tag else "")
            + (f"_seed{args.seed}" if args.seed else ""))
    tokenizer_text = (f"tokenizer {tok_dir}" if args.tokenizer else
                      f"tokenizer {args.tokenizer_steps} steps")
    evaluator_text = ("the shipped evaluator" if args.default_evaluator else
                      f"evaluator {args.evaluator_steps} steps")
    write_result(name, {"steps": args.steps, "seed": args.seed,
                        "tokenizer_steps": None if args.tokenizer else args.tokenizer_steps,
                        "evaluator_steps": None if args.default_evaluator else
                        args.evaluator_steps, "repeats": args.repeats,
                        "tokenizer": str(tok_dir), "tokenizer_fingerprint": tokenizer.fingerprint,
                        "evaluator_fingerprint": evaluator.fingerprint, "levers": configs,
                        "departs_from_paper": departs, "parameters": parameters,
                        "table": table, "seconds": seconds})
    summary = table["summary"]
    floor = summary["tokenizer reconstruction"]["FID"]["mean"]
    metrics = ("R@3", "FID", "MM-Dist", "Diversity", "jerk_ratio")
    lines = [f"# Flow recipe levers: {args.steps} steps, training seed {args.seed}, "
             f"{args.repeats} repeats (test split, "
             f"small corpus; {tokenizer_text}, fingerprint {short(tokenizer.fingerprint)}; "
             f"{evaluator_text}, {short(evaluator.fingerprint)})", "",
             "Rows marked * add a loss the paper does not have (the code cross-entropy).", "",
             "| row | " + " | ".join(metrics) + " | FID / reconstruction FID | parameters |",
             "|---" * (len(metrics) + 3) + "|"]
    for row, values in summary.items():
        lever = row.split(" ")[0]
        mark = "*" if lever in departs else ""
        count = f"{parameters[lever]:,}" if lever in parameters else "-"
        lines.append(f"| {row}{mark} | " + " | ".join(interval_cell(values.get(m))
                                                      for m in metrics)
                     + f" | {values['FID']['mean'] / floor:.2f} | {count} |")
    (RESULTS / f"{name}.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
