"""Guidance scale and guidance interval on the protocol, one prior, the same draws.

    python -m bench guidance                      # the pretrained builtin pipeline, 5 repeats
    python bench/guidance.py --prior PIPELINE --evaluator EVALUATOR --repeats 10

Rows change one sampling setting of the pipeline's defaults (10 Euler steps): the guidance
scale s (s = 1 is the conditional field alone; s < 1 leans towards the unconditional one) and
the flow-time interval where guidance applies (t = 0 noise, t = 1 data; outside it the
conditional field runs alone). R@3 above real motion's with a higher FID is the sign of too
much guidance. Results: bench/results/guidance.{json,md} (guidance_TAG.* with --tag).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import RESULTS, write_result  # noqa: E402
from bench.solvers import load_scored_prior, score_settings, scoring_parser  # noqa: E402

# name -> (guidance scale, guidance interval)
ROWS = {"s0.5": (0.5, (0.0, 1.0)), "s0.75": (0.75, (0.0, 1.0)), "s1": (1.0, (0.0, 1.0)),
        "s1.5": (1.5, (0.0, 1.0)), "s2": (2.0, (0.0, 1.0)), "s3": (3.0, (0.0, 1.0)),
        "s2_from0.2": (2.0, (0.2, 1.0)), "s3_from0.2": (3.0, (0.2, 1.0)),
        "s3_0.2to0.8": (3.0, (0.2, 0.8)), "s2.5_to0.8": (2.5, (0.0, 0.8))}
METRICS = ("R@3", "FID", "MM-Dist", "Diversity", "jerk_ratio", "yaw_travel_ratio")


def run(prior: str, evaluator_dir: str | None, rows: list[str], repeats: int) -> dict:
    pipe, evaluator, dataset, corpus = load_scored_prior(prior, evaluator_dir)
    settings = {name: {"guidance": ROWS[name][0], "guidance_interval": ROWS[name][1]}
                for name in rows}
    measured, seconds = score_settings(pipe, evaluator, dataset, settings, repeats, METRICS)
    return {"prior": str(prior), "evaluator": evaluator.fingerprint[:12],
            "tokenizer": pipe.tokenizer.fingerprint[:12], "corpus": corpus, "split": "test",
            "repeats": repeats, "steps": pipe.defaults.steps, "solver": pipe.defaults.solver,
            "rows": {name: {"guidance": ROWS[name][0], "guidance_interval": ROWS[name][1],
                            "seconds": seconds[name], "metrics": measured[name]}
                     for name in rows}}


def markdown(result: dict) -> str:
    lines = [f"# Guidance scale and interval ({result['repeats']} repeats, test split, "
             f"{result['steps']} {result['solver']} steps, prior {result['prior']}, tokenizer "
             f"{result['tokenizer']}, evaluator {result['evaluator']})", "",
             "| row | s | guided t | " + " | ".join(METRICS) + " |",
             "|---" * (len(METRICS) + 3) + "|"]
    for name, row in result["rows"].items():
        cells = [f"{row['metrics'][m][0]:.3f} ± {row['metrics'][m][1]:.3f}"
                 if m in row["metrics"] else "-" for m in METRICS]
        lo, hi = row["guidance_interval"]
        lines.append(f"| {name} | {row['guidance']} | {lo}..{hi} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = scoring_parser("python bench/guidance.py", ROWS, repeats=5)
    parser.add_argument("--tag", default=None,
                        help="write guidance_TAG.{json,md} instead of guidance.{json,md}")
    args = parser.parse_args(argv if argv is not None else [])
    result = run(args.prior, args.evaluator, args.rows, args.repeats)
    name = "guidance" if args.tag is None else f"guidance_{args.tag}"
    write_result(name, result)
    (RESULTS / f"{name}.md").write_text(markdown(result))


if __name__ == "__main__":
    main(sys.argv[1:])
