"""Does the flow prior use the codebook's geometry? The headline MoGeFlow recipe trained on the
shipped PartVQ with each group's code embeddings shuffled among its codes.

    python bench/geometry_control.py --root runs/bench_quality             # train + score
    python bench/geometry_control.py --root runs/bench_quality --seed 1 --train-only --threads 1

`ShuffledCodebook` keeps every code's meaning to the decoder and its usage, and the set of
entries (so the flow space's statistics); only which motion lies next to which in the space the
flow integrates through is scrambled. The shuffled prior is trained with the headline's config
(the cpu preset, `flow_recipe`'s lever `clip_position`, 3000 steps, training `--seed`; another
`--lever`, e.g. `linear_head`, for both MoGeFlow rows; `size_S` or `size_S_linear_head` with
`--device cuda` for the paper's field size, and then a categorical prior of the same body) and
scored on the headline's draws (test
split, 10 repeats, guidance 2, 10 Euler steps, nearest-code terminal) beside the MoGeFlow prior
of the same config on the real codebook and the headline's categorical prior of the same seed,
which `bench/flow_recipe.py` trains and caches under the same `--root` (trained here when
missing). A categorical prior reads code indices only, so shuffling cannot change it. Result:
bench/results/geometry_control[_<lever>][_seed<N>].{json,md}, with each row's FID minus the
MoGeFlow row's, repeat by repeat, and geometry_control.png over all of them (`--plot-only`).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import RESULTS, check_device, shipped_evaluator, write_result  # noqa: E402

HEADLINE = "clip_position"
SHIPPED_TOKENIZER = "mogeflow/pretrained/builtin/pipeline/tokenizer"


def figure(records: list[dict]):
    """FID on the real and the shuffled codebook per result (log scale: the regression head's
    shuffled FID is 60x the others), with the categorical prior and the reconstruction floor of
    each result's draws as ticks."""
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(1.9 * len(records) + 2, 3.8))
    x = np.arange(len(records))
    for offset, row, colour in ((-0.2, "MoGeFlow", "tab:blue"),
                                (0.2, "MoGeFlow, shuffled codebook", "tab:orange")):
        cells = [r["table"]["summary"][row]["FID"] for r in records]
        ax.bar(x + offset, [c["mean"] for c in cells], 0.38, yerr=[c["half_width"] for c in cells],
               capsize=3, color=colour, label=f"{row.replace('MoGeFlow', 'flow')}"
               + ("" if "shuffled" in row else ", real codebook"))
    for row, colour, label in (("categorical", "black", "categorical prior"),
                               ("tokenizer reconstruction", "green", "reconstruction (floor)")):
        ax.hlines([r["table"]["summary"][row]["FID"]["mean"] for r in records], x - 0.42,
                  x + 0.42, colors=colour, linestyles="--", label=label)
    ax.set_xticks(x, [f"{r['lever'].replace('clip_position', 'headline')}\nseed {r['seed']}, "
                      f"{r['repeats']} repeats" for r in records])
    ax.set(yscale="log", ylabel="FID (test)", title="does the flow use the codebook's geometry?")
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return fig


def plot_all() -> None:
    """bench/results/geometry_control.png from every geometry_control result."""
    import json

    records = sorted((json.loads(p.read_text()) for p in RESULTS.glob("geometry_control*.json")),
                     key=lambda r: (r["lever"] != HEADLINE, r["lever"], r["seed"]))
    if records:
        figure(records).savefig(RESULTS / "geometry_control.png", dpi=110)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", default=None,
                        help="the artifact cache bench/flow_recipe.py uses (default "
                             "$MOGEFLOW_CACHE/bench/flow_recipe, as flow_recipe's)")
    parser.add_argument("--tokenizer", default=SHIPPED_TOKENIZER)
    parser.add_argument("--lever", default=HEADLINE,
                        help="the flow_recipe lever both MoGeFlow rows train with (default the "
                             "headline's, clip_position; e.g. linear_head for the paper's head)")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0, help="training seed of every prior")
    parser.add_argument("--shuffle-seed", type=int, default=0,
                        help="seed of the per-group permutation of code embeddings")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--guidance", type=float, default=2.0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu",
                        help="train and sample the priors here (e.g. cuda for --lever size_S)")
    parser.add_argument("--train-only", action="store_true",
                        help="train (or find) the shuffled prior and stop before scoring")
    parser.add_argument("--plot-only", action="store_true",
                        help="redraw geometry_control.png from the committed results and stop")
    args = parser.parse_args(argv if argv is not None else [])
    if args.plot_only:
        plot_all()
        return
    from bench.flow_recipe import LEVERS

    if args.lever not in LEVERS:
        raise SystemExit(f"--lever {args.lever!r} is not a flow_recipe lever; choose from "
                         f"{sorted(LEVERS)}")

    import numpy as np
    import torch

    from bench.flow_recipe import (
        cached_flow,
        cached_masked,
        flow_sampler,
        lever_config,
        masked_lever_config,
        masked_sampler,
    )
    from bench.recipe_table import paired_fid
    from mogeflow.baselines.comparison import interval_cell
    from mogeflow.data import load_dataset
    from mogeflow.data.split_cache import cache_root
    from mogeflow.diagnostics.shuffled_codebook import ShuffledCodebook
    from mogeflow.eval.protocol import evaluate, tokenizer_reconstruction
    from mogeflow.fingerprint import short
    from mogeflow.flow.code_captions import code_caption_sets
    from mogeflow.tokenizer.frozen import FrozenTokenizer

    check_device(args.device)
    torch.set_num_threads(args.threads)
    root = Path(args.root) if args.root else cache_root() / "bench" / "flow_recipe"
    tok_dir = Path(args.tokenizer)
    dataset = load_dataset("builtin", size="small")
    tokenizer = FrozenTokenizer.load(tok_dir)
    shuffled = ShuffledCodebook(tokenizer, args.shuffle_seed)
    # code indices are the real tokenizer's either way: one export serves both
    sets = code_caption_sets(tokenizer, dataset, root / f"codes-{short(tokenizer.fingerprint)}")
    config = lever_config(args.lever, args.steps, args.seed)
    seconds: dict[str, float] = {}
    began = time.perf_counter()
    shuffled_prior = cached_flow(f"shuffled{args.shuffle_seed}-{args.lever}", config, shuffled,
                                 None, sets, root, args.device)
    seconds["train_shuffled"] = time.perf_counter() - began
    if args.train_only:
        print(f"trained: {shuffled_prior}")
        return
    began = time.perf_counter()
    headline = cached_flow(args.lever, config, tokenizer, tok_dir, sets, root, args.device)
    # the headline's categorical prior (it reads code indices only, so no lever of the flow's
    # loss or head changes it), or one of the lever's body where the lever sizes the field
    preset = LEVERS[args.lever].get("field_preset")
    categorical_lever = f"size_{preset}" if preset else HEADLINE
    categorical = cached_masked(masked_lever_config(categorical_lever, args.steps, args.seed),
                                tokenizer, sets, root, args.device)
    seconds["train_headline"] = time.perf_counter() - began

    samplers, parameters = {}, {}
    for name, make in (("MoGeFlow", lambda: flow_sampler(headline, tokenizer, args.device)),
                       ("MoGeFlow, shuffled codebook",
                        lambda: flow_sampler(shuffled_prior, shuffled, args.device)),
                       ("categorical", lambda: masked_sampler(categorical, tokenizer,
                                                              args.device))):
        at, parameters[name] = make()
        samplers[name] = at(args.guidance)
    samplers["tokenizer reconstruction"] = tokenizer_reconstruction(tokenizer)
    began = time.perf_counter()
    result = evaluate(samplers, dataset, split="test", repeats=args.repeats, mm_prompts=0,
                      evaluator=shipped_evaluator(dataset))
    seconds["scoring"] = time.perf_counter() - began
    print(result.table())
    table = result.to_dict()
    per_repeat = table["per_repeat"]
    base = np.asarray(per_repeat["MoGeFlow"]["FID"])
    paired = {row: {"mean": mean, "half_width": half,
                    "lower_in": int((np.asarray(per_repeat[row]["FID"]) < base).sum())}
              for row, (mean, half) in paired_fid(per_repeat, "MoGeFlow").items()
              if row != "real motion"}
    name = ("geometry_control" + (f"_{args.lever}" if args.lever != HEADLINE else "")
            + (f"_seed{args.seed}" if args.seed else ""))
    write_result(name, {"lever": args.lever, "steps": args.steps, "seed": args.seed,
                        "shuffle_seed": args.shuffle_seed, "repeats": args.repeats,
                        "guidance": args.guidance, "tokenizer": str(tok_dir),
                        "tokenizer_fingerprint": tokenizer.fingerprint,
                        "shuffled_fingerprint": shuffled.fingerprint,
                        "evaluator_fingerprint": table["protocol"]["evaluator"]["fingerprint"],
                        "priors": {"MoGeFlow": str(headline),
                                   "MoGeFlow, shuffled codebook": str(shuffled_prior),
                                   "categorical": str(categorical)},
                        "parameters": parameters, "paired_fid_vs_mogeflow": paired,
                        "table": table, "seconds": seconds})
    summary = table["summary"]
    floor = summary["tokenizer reconstruction"]["FID"]["mean"]
    metrics = ("R@3", "FID", "Diversity", "jerk_ratio")
    lines = [f"# Does the flow use the codebook's geometry? (lever {args.lever}, {args.steps} "
             f"steps, training seed "
             f"{args.seed}, shuffle seed {args.shuffle_seed}, {args.repeats} repeats, guidance "
             f"{args.guidance:g}; test split, small corpus; tokenizer "
             f"{short(tokenizer.fingerprint)}, the shipped evaluator)", "",
             "| row | " + " | ".join(metrics) + " | FID / reconstruction FID "
             "| FID - MoGeFlow's, paired | lower in | parameters |",
             "|---" * (len(metrics) + 5) + "|"]
    for row, values in summary.items():
        d = paired.get(row)
        cells = [interval_cell(values.get(m)) for m in metrics]
        cells.append(f"{values['FID']['mean'] / floor:.2f}")
        cells += ([f"{d['mean']:+.3f} ± {d['half_width']:.3f}", f"{d['lower_in']}/{args.repeats}"]
                  if d else ["-", "-"])
        cells.append(f"{parameters[row]:,}" if row in parameters else "-")
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    (RESULTS / f"{name}.md").write_text("\n".join(lines) + "\n")
    plot_all()


if __name__ == "__main__":
    main(sys.argv[1:])
