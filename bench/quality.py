"""Paper Table 5 on the built-in corpus: MoGeFlow against the categorical prior and RVQ + flow.

    python -m bench quality                    # the `cpu` preset (small corpus; hours)
    python bench/quality.py --preset tiny      # minutes, plumbing only
    python bench/quality.py --no-rvq --guidance 2   # PartVQ rows only, another guidance

Trains or reuses (keyed by fingerprints, under runs/bench_quality/) the PartVQ and a
parameter-matched ResidualVQ, the evaluator, MoGeFlow on each and the masked categorical prior
on the PartVQ, all priors with the same steps, batch, optimiser and body size, and scores every
row through `mogeflow.eval.protocol.evaluate` (with the shipped evaluator on the small corpus,
unless `--evaluator` says otherwise). Writes bench/results/quality_<preset>.json and
quality_<preset>.md (test split; real subset for the reconstruction rows). A variant
(`--no-rvq`, `--guidance`, `--repeats`, `--tag`) gets its own result name and reuses the
preset's artifacts; `--flow-steps` trains new priors, and so do tokenizers given with
`--partvq`/`--rvq` (e.g. those of bench/tokenizer_plateau.py, named with `--tag plateau`).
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
from mogeflow.baselines.comparison import (  # noqa: E402
    budget_pairs,
    comparison_table,
    get_preset,
    run_comparison,
)
from mogeflow.pretrained import EVALUATOR, pretrained_folder  # noqa: E402

WORK = Path(__file__).resolve().parents[1] / "runs" / "bench_quality"


def markdown(result: dict) -> str:
    p = result["parameters"]
    budget = budget_pairs(result)
    parts = [f"# Quality comparison, preset `{result['preset']['name']}` "
             f"({result['dataset']['name']})", "",
             "Test split (mean ± 95% half-width over "
             f"{result['preset']['repeats']} repeats):", "", comparison_table(result, "test"), "",
             f"Parameters: flow field (PartVQ) {p['flow_field_partvq']:,}, "
             + (f"flow field (RVQ) {p['flow_field_rvq']:,}, " if "flow_field_rvq" in p else "")
             + f"masked transformer {p['masked_transformer']:,} "
             f"({100 * p['masked_vs_flow']:+.1f}% vs flow); length predictor "
             f"{p['flow_length_predictor']:,} (not used: lengths are given). Budget: "
             f"{budget['steps'][0]} steps, batch {budget['batch_size'][0]}, AdamW at peak lr "
             f"{budget['lr'][0]:g} for the flows and {budget['lr'][1]:g} for the categorical "
             f"prior, residual dropout {budget['dropout'][0]:g} and {budget['dropout'][1]:g} "
             "(each its own tuned one). "
             f"Sampling: {result['sampling']['steps']} steps, guidance "
             f"{result['sampling']['guidance']}."]
    if "real" in result["splits"]:
        parts += ["", "Real subset (motion capture, never trained on; reconstruction rows):", "",
                  comparison_table(result, "real")]
    notes = [n for split in result["splits"].values() for n in split.get("notes", [])]
    if notes:
        parts += ["", "Notes:", *[f"- {n}" for n in notes]]
    return "\n".join(parts) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python bench/quality.py")
    parser.add_argument("--preset", default="cpu", help="tiny, small_tiny_prior or cpu")
    parser.add_argument("--work-dir", default=str(WORK))
    for kind in ("partvq", "rvq"):
        parser.add_argument(f"--{kind}", help=f"a frozen {kind} tokenizer folder to use "
                                             "instead of training one (e.g. runs/bench_"
                                             f"tokenizer/{kind}/tokenizer)")
    parser.add_argument("--flow-steps", type=int, help="override the preset's prior steps")
    parser.add_argument("--repeats", type=int, help="override the preset's repeats")
    parser.add_argument("--guidance", type=float, help="override the preset's guidance scale")
    parser.add_argument("--no-rvq", action="store_true",
                        help="the PartVQ rows only (no ResidualVQ, no RVQ + flow)")
    parser.add_argument("--tag", help="added to the result's name, e.g. what the given "
                                      "tokenizers are (--partvq ... --tag plateau)")
    parser.add_argument("--evaluator", help="a frozen evaluator folder to score with (default: "
                                            "the shipped one for the small-corpus presets, the "
                                            "preset's own for tiny), or 'train' for the "
                                            "preset's own")
    args = parser.parse_args(argv if argv is not None else [])
    preset = get_preset(args.preset)
    changed = {k: v for k, v in (("flow_steps", args.flow_steps), ("repeats", args.repeats),
                                 ("guidance", args.guidance)) if v is not None}
    # a variant gets its own name, so it never overwrites the preset's results; its
    # artifacts are the preset's (same folder, same keys): only the scoring differs
    suffix = "_".join([f"{k.split('_')[0]}{v:g}" for k, v in changed.items()]
                      + (["partvq_only"] if args.no_rvq else [])
                      + ([args.tag] if args.tag else []))
    if suffix:
        preset = dataclasses.replace(preset, name=f"{preset.name}_{suffix}", **changed)
    given = {k: getattr(args, k) for k in ("partvq", "rvq") if getattr(args, k)}
    evaluator = args.evaluator
    if evaluator is None and preset.size == "small" and preset.evaluator_steps is None:
        evaluator = str(pretrained_folder("builtin") / EVALUATOR)
    result = run_comparison(preset, work_dir=args.work_dir, tokenizer_dirs=given,
                            include_rvq=not args.no_rvq,
                            evaluator_dir=None if evaluator in (None, "train") else evaluator)
    result["table"] = comparison_table(result)
    write_result(f"quality_{preset.name}", result)
    (RESULTS / f"quality_{preset.name}.md").write_text(markdown(result))


if __name__ == "__main__":
    main(sys.argv[1:])
