"""The codebook head's softmax temperature at sampling, on the protocol, one prior, one scoring
run (the same draws for every row, so FID differences are paired repeat by repeat).

    python -m bench head_temperature                 # the pretrained builtin pipeline
    python bench/head_temperature.py --prior PIPELINE_OR_PRIOR --evaluator EVALUATOR \
        [--tokenizer TOKENIZER] [--steps 10] [--guidance 2] [--rows T0.7 T1 ...] [--tag TAG]

The head's endpoint estimate is the softmax mixture of a group's codebook entries
(`FlowField.velocity_and_logits`); T < 1 leans it towards the likeliest codes, T > 1 towards
the codebook mean. Training is untouched: the head was trained at T = 1. T1 is the baseline.
Results: bench/results/head_temperature[_TAG].{json,md}.
"""

from __future__ import annotations

import sys
import time
from functools import partial
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import RESULTS, write_result  # noqa: E402
from bench.recipe_table import paired_fid as recipe_paired_fid  # noqa: E402
from bench.solvers import load_scored_prior, scoring_parser  # noqa: E402

ROWS = {"T0.5": 0.5, "T0.7": 0.7, "T0.85": 0.85, "T1": 1.0, "T1.25": 1.25, "T1.5": 1.5}
BASELINE = "T1"
METRICS = ("R@3", "FID", "MM-Dist", "Diversity", "jerk_ratio", "yaw_travel_ratio")


# each row's FID minus T1's, repeat by repeat (the rows of one run share their draws)
paired_fid = partial(recipe_paired_fid, baseline=BASELINE)


def run(prior: str, evaluator_dir: str | None, tokenizer_dir: str | None, rows: list[str],
        repeats: int, guidance: float | None, steps: int | None = None) -> dict:
    from mogeflow.eval.protocol import evaluate

    rows = rows if BASELINE in rows else [BASELINE, *rows]
    pipe, evaluator, dataset, corpus = load_scored_prior(prior, evaluator_dir, tokenizer_dir)
    scale = pipe.defaults.guidance if guidance is None else guidance
    steps = pipe.defaults.steps if steps is None else steps
    fns = {name: partial(pipe.generate_fn, steps=steps, guidance=scale,
                         head_temperature=ROWS[name]) for name in rows}
    began = time.perf_counter()
    result = evaluate(fns, dataset, split="test", repeats=repeats, evaluator=evaluator,
                      mm_prompts=0, include_real=False)
    seconds = round(time.perf_counter() - began, 1)
    summary = result.summary()
    per_repeat = {name: {"FID": result.rows[name]["FID"]} for name in rows}
    return {"prior": str(prior), "evaluator": evaluator.fingerprint[:12],
            "tokenizer": pipe.tokenizer.fingerprint[:12], "corpus": corpus, "split": "test",
            "repeats": repeats, "steps": steps, "solver": pipe.defaults.solver,
            "guidance": scale, "seconds": seconds, "baseline": BASELINE,
            "rows": {name: {"head_temperature": ROWS[name],
                            "metrics": {m: [round(iv.mean, 4), round(iv.half_width, 4)]
                                        for m, iv in summary[name].items() if m in METRICS}}
                     for name in rows},
            "per_repeat": per_repeat, "paired_fid": paired_fid(per_repeat)}


def markdown(result: dict) -> str:
    lines = [f"# Codebook-head temperature at sampling ({result['repeats']} repeats, test split, "
             f"{result['steps']} {result['solver']} steps, guidance {result['guidance']:g}, "
             f"prior {result['prior']}, tokenizer {result['tokenizer']}, evaluator "
             f"{result['evaluator']})", "",
             "| row | T | " + " | ".join(METRICS) + f" | FID - {BASELINE}, paired |",
             "|---" * (len(METRICS) + 3) + "|"]
    for name, row in result["rows"].items():
        cells = [f"{row['metrics'][m][0]:.3f} ± {row['metrics'][m][1]:.3f}"
                 if m in row["metrics"] else "-" for m in METRICS]
        paired = result["paired_fid"].get(name)
        lines.append(f"| {name} | {row['head_temperature']:g} | " + " | ".join(cells) + " | "
                     + (f"{paired[0]:+.3f} ± {paired[1]:.3f}" if paired else "baseline")
                     + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = scoring_parser("python bench/head_temperature.py", ROWS, repeats=10)
    parser.add_argument("--tokenizer", default=None,
                        help="the tokenizer folder of a prior folder that records none")
    parser.add_argument("--guidance", type=float, default=None,
                        help="guidance scale (default: the pipeline's own)")
    parser.add_argument("--steps", type=int, default=None,
                        help="ODE steps (default: the pipeline's own; a prior folder's is 50, "
                             "the benchmark's 10)")
    parser.add_argument("--tag", default=None,
                        help="write head_temperature_TAG.* instead of head_temperature.*")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads (default: torch's own)")
    args = parser.parse_args(argv if argv is not None else [])
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    result = run(args.prior, args.evaluator, args.tokenizer, args.rows, args.repeats,
                 args.guidance, args.steps)
    name = "head_temperature" + (f"_{args.tag}" if args.tag else "")
    write_result(name, result)
    (RESULTS / f"{name}.md").write_text(markdown(result))


if __name__ == "__main__":
    main(sys.argv[1:])
