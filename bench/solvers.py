"""Solver budget: 10 Heun or midpoint steps (20 field evaluations) against 96 Euler steps.

    python -m bench solvers                      # the pretrained builtin pipeline, 10 repeats
    python bench/solvers.py --prior PIPELINE_OR_PRIOR --repeats 5 --rows euler10 heun10

The paper samples with 96 Euler steps. Every row samples the same prior (default: the
pretrained "builtin" pipeline and its evaluator, small built-in corpus) on the test split with
the standard protocol (`--repeats` repeats, 95% intervals, no MultiModality), at the pipeline's
guidance and terminal. A row "agrees" with the reference (96 Euler steps) when its R@3 and FID
means lie inside the reference's 95% interval. Results: bench/results/solvers.{json,md}.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from functools import partial
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

from bench.common import RESULTS, write_result  # noqa: E402

# name -> (solver, steps); field evaluations per step: euler 1, midpoint and heun 2
ROWS = {"euler10": ("euler", 10), "midpoint10": ("midpoint", 10), "heun10": ("heun", 10),
        "euler20": ("euler", 20), "euler96": ("euler", 96)}
EVALUATIONS_PER_STEP = {"euler": 1, "midpoint": 2, "heun": 2}
REFERENCE = "euler96"
METRICS = ("R@3", "FID", "MM-Dist", "Diversity")


def agreement(row: dict, reference: dict, metrics=("R@3", "FID")) -> dict[str, bool]:
    """Per metric: is the row's mean inside the reference's 95% interval?"""
    return {m: abs(row[m][0] - reference[m][0]) <= reference[m][1] for m in metrics}


def load_scored_prior(prior: str, evaluator_dir: str | None, tokenizer_dir: str | None = None):
    """(pipeline, frozen evaluator, dataset, corpus) for a pretrained name or a folder (a
    trainer's prior folder that records no tokenizer takes `tokenizer_dir`)."""
    from mogeflow.data import load_dataset
    from mogeflow.eval.evaluator import TextMotionEvaluator
    from mogeflow.pipeline import MoGeFlowPipeline
    from mogeflow.pretrained import is_pretrained_name, pretrained_evaluator, provenance

    pipe = MoGeFlowPipeline.from_pretrained(prior, tokenizer_dir=tokenizer_dir)
    if evaluator_dir is not None:
        evaluator = TextMotionEvaluator.load(evaluator_dir)
    elif is_pretrained_name(prior):
        evaluator = pretrained_evaluator(prior)
    else:
        raise SystemExit("--evaluator is needed for a prior that is not a pretrained name")
    corpus = (provenance(prior)["corpus"] if is_pretrained_name(prior)
              else {"size": "small", "seed": 0})
    dataset = load_dataset("builtin", size=corpus["size"], seed=corpus["seed"])
    return pipe, evaluator, dataset, {"size": corpus["size"], "seed": corpus["seed"]}


def score_settings(pipe, evaluator, dataset, rows: dict[str, dict], repeats: int,
                   metrics=METRICS) -> tuple[dict, dict]:
    """Per row name: the protocol's [mean, 95% half-width] of `metrics` for the pipeline
    sampled with that row's settings (test split, same draws for every row), and seconds."""
    from mogeflow.eval.protocol import evaluate

    measured, seconds = {}, {}
    for name, settings in rows.items():
        began = time.perf_counter()
        result = evaluate({name: partial(pipe.generate_fn, **settings)}, dataset, split="test",
                          repeats=repeats, evaluator=evaluator, mm_prompts=0,
                          include_real=False)
        seconds[name] = round(time.perf_counter() - began, 1)
        measured[name] = {m: [round(iv.mean, 4), round(iv.half_width, 4)]
                          for m, iv in result.summary()[name].items() if m in metrics}
    return measured, seconds


def run(prior: str, evaluator_dir: str | None, rows: list[str], repeats: int,
        guidance: float | None) -> dict:
    pipe, evaluator, dataset, corpus = load_scored_prior(prior, evaluator_dir)
    scale = pipe.defaults.guidance if guidance is None else guidance
    measured, seconds = score_settings(
        pipe, evaluator, dataset, {name: {"solver": ROWS[name][0], "steps": ROWS[name][1],
                                          "guidance": scale} for name in rows}, repeats)
    reference = measured.get(REFERENCE)
    table = {name: {"solver": ROWS[name][0], "steps": ROWS[name][1],
                    "field_evaluations": ROWS[name][1] * EVALUATIONS_PER_STEP[ROWS[name][0]],
                    "seconds": seconds[name], "metrics": measured[name],
                    **({"agrees_with_" + REFERENCE: agreement(measured[name], reference)}
                       if reference is not None and name != REFERENCE else {})}
             for name in rows}
    return {"prior": str(prior), "evaluator": evaluator.fingerprint[:12],
            "tokenizer": pipe.tokenizer.fingerprint[:12], "corpus": corpus, "split": "test",
            "repeats": repeats, "guidance": scale, "terminal": pipe.defaults.terminal,
            "reference": REFERENCE, "rows": table}


def markdown(result: dict) -> str:
    lines = [f"# Solver budget against {REFERENCE} ({result['repeats']} repeats, test split, "
             f"guidance {result['guidance']}, prior {result['prior']}, tokenizer "
             f"{result['tokenizer']}, evaluator {result['evaluator']})", "",
             "| row | field evaluations | " + " | ".join(METRICS) + f" | inside {REFERENCE}'s "
             "interval (R@3, FID) |", "|---" * (len(METRICS) + 3) + "|"]
    for name, row in result["rows"].items():
        cells = [f"{row['metrics'][m][0]:.3f} ± {row['metrics'][m][1]:.3f}" for m in METRICS]
        agree = row.get("agrees_with_" + REFERENCE)
        verdict = ("reference" if name == REFERENCE else "not measured" if agree is None
                   else ", ".join("yes" if agree[m] else "no" for m in ("R@3", "FID")))
        lines.append(f"| {name} | {row['field_evaluations']} | " + " | ".join(cells)
                     + f" | {verdict} |")
    return "\n".join(lines) + "\n"


def scoring_parser(prog: str, rows, repeats: int) -> argparse.ArgumentParser:
    """--prior, --evaluator, --rows (of `rows`) and --repeats, as the sampling benches take."""
    parser = argparse.ArgumentParser(prog=prog)
    parser.add_argument("--prior", default="builtin",
                        help="a pipeline or prior folder, or a pretrained name (default builtin)")
    parser.add_argument("--evaluator", default=None,
                        help="an evaluator folder (default: the pretrained prior's own)")
    parser.add_argument("--rows", nargs="+", default=list(rows), choices=list(rows))
    parser.add_argument("--repeats", type=int, default=repeats)
    return parser


def main(argv: list[str] | None = None) -> None:
    parser = scoring_parser("python bench/solvers.py", ROWS, repeats=10)
    parser.add_argument("--guidance", type=float, default=None,
                        help="guidance scale (default: the pipeline's own)")
    args = parser.parse_args(argv if argv is not None else [])
    result = run(args.prior, args.evaluator, args.rows, args.repeats, args.guidance)
    write_result("solvers", result)
    (RESULTS / "solvers.md").write_text(markdown(result))


if __name__ == "__main__":
    main(sys.argv[1:])
