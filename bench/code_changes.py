"""Why MoGeFlow's samples are jerkier than the categorical prior's on the same tokenizer: how
often each one's codes change between latent frames, and how much jerk a change brings.

    python bench/code_changes.py --tokenizer TOK_DIR --flow FLOW_PRIOR_DIR \
        --masked MASKED_PRIOR_DIR [--samples 256] [--tag T]

On the first `--samples` clips of the test split (first caption, the clip's length rounded down
to 4 frames; seed 0, the protocol's 10 steps and s = 2), per row (the tokenizer's codes of the
real clips and their reconstruction, MoGeFlow's nearest-code samples, the categorical prior's):
- the code change rate per group (`mogeflow.eval.smoothness.code_change_rate`), and over all
  groups;
- mean joint jerk (m/s^3) and its ratio to the real clips'; the all-group rate and the jerk with
  95% clip-bootstrap intervals;
- mean jerk at latent boundaries binned by how many groups change code there (0, 1, 2, 3+): the
  jerk centred between the last frame of one latent step and the first of the next. If code
  changes bring the jerk, it rises with the count, and a prior that changes more codes is
  jerkier through the same decoder.
Writes bench/results/code_changes[_<tag>].{json,md}.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

from bench.common import RESULTS, write_result  # noqa: E402
from mogeflow.eval.smoothness import frame_jerk  # noqa: E402

BINS = ("0", "1", "2", "3+")


def boundary_jerk(jerk: np.ndarray, codes: np.ndarray, unit: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(T-3, J) `frame_jerk`, (T/unit, G) codes -> (changes per boundary, mean jerk there),
    each (K,).

    Boundary k (1 <= k < T/unit) lies between frames unit*k - 1 and unit*k; the jerk centred
    there is the third difference over frames unit*k - 2 .. unit*k + 1.
    """
    k = np.arange(1, len(codes))
    k = k[unit * k - 2 < len(jerk)]
    changes = (codes[k] != codes[k - 1]).sum(axis=1)
    return changes, jerk[unit * k - 2].mean(axis=1)


def pooled_interval(numerators: np.ndarray, denominators: np.ndarray,
                    reference: tuple[np.ndarray, np.ndarray] | None = None, seed: int = 0,
                    draws: int = 2000) -> tuple[float, float]:
    """sum(num) / sum(den) over clips, divided by the same of `reference` (paired, the same
    clips) when given, and the half-width of its 95% clip-bootstrap interval."""
    def pooled(idx):
        value = numerators[idx].sum(-1) / denominators[idx].sum(-1)
        if reference is not None:
            value = value / (reference[0][idx].sum(-1) / reference[1][idx].sum(-1))
        return value

    idx = np.random.default_rng(seed).integers(0, len(numerators), (draws, len(numerators)))
    lo, hi = np.percentile(pooled(idx), [2.5, 97.5])
    return float(pooled(np.arange(len(numerators)))), float(hi - lo) / 2


def jerk_sums(jerks: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per clip `frame_jerk` -> (sum of jerk magnitudes, their count), each (N,)."""
    return (np.array([j.sum() for j in jerks]), np.array([j.size for j in jerks], np.float64))


def row_measures(features: list[np.ndarray], codes: list[np.ndarray],
                 real: tuple[np.ndarray, np.ndarray], skeleton, unit: int) -> dict:
    """One row's measures; `real` is `jerk_sums` of the real clips the row was made for."""
    from mogeflow.eval.smoothness import code_change_rate

    per_group = code_change_rate(codes)
    changed = np.array([(np.diff(c, axis=0) != 0).sum() for c in codes], np.float64)
    steps = np.array([(len(c) - 1) * c.shape[1] for c in codes], np.float64)
    rate, rate_hw = pooled_interval(changed, steps)
    jerks = [frame_jerk(f, skeleton) for f in features]
    sums = jerk_sums(jerks)
    jerk, jerk_hw = pooled_interval(*sums)
    ratio, ratio_hw = pooled_interval(*sums, reference=real)
    pairs = [boundary_jerk(j, c, unit) for j, c in zip(jerks, codes, strict=True)]
    changes = np.concatenate([p[0] for p in pairs])
    at = np.concatenate([p[1] for p in pairs])
    binned = np.minimum(changes, len(BINS) - 1)
    by_changes = {name: {"boundaries": int((binned == i).sum()),
                         "jerk": float(at[binned == i].mean()) if (binned == i).any() else None}
                  for i, name in enumerate(BINS)}
    return {"code_change_rate": [round(float(x), 4) for x in per_group],
            "mean_change_rate": [round(rate, 4), round(rate_hw, 4)],
            "jerk": [round(jerk, 3), round(jerk_hw, 3)],
            "jerk_ratio": [round(ratio, 3), round(ratio_hw, 3)],
            "jerk_by_changes": by_changes}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python bench/code_changes.py")
    parser.add_argument("--tokenizer", required=True, help="the frozen PartVQ both priors use")
    parser.add_argument("--flow", required=True, help="a MoGeFlow prior folder on it")
    parser.add_argument("--masked", required=True, help="a categorical prior folder on it")
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--guidance", type=float, default=2.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tag", help="added to the result's name")
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args(argv if argv is not None else sys.argv[1:])
    if args.samples < 2:
        raise SystemExit(f"--samples must be at least 2, got {args.samples}")

    import torch

    from mogeflow.baselines.masked import MaskedPriorPipeline
    from mogeflow.data import load_dataset
    from mogeflow.diagnostics.report import encode_samples
    from mogeflow.eval.protocol import tokenizer_reconstruction
    from mogeflow.pipeline import MoGeFlowPipeline
    from mogeflow.tokenizer.frozen import FrozenTokenizer

    if args.threads:
        torch.set_num_threads(args.threads)
    tokenizer = FrozenTokenizer.load(args.tokenizer)
    dataset = load_dataset("builtin", size="small", seed=0)
    if tokenizer.dataset_fingerprint != dataset.fingerprint:
        raise SystemExit(f"--tokenizer {args.tokenizer} was trained on dataset "
                         f"{tokenizer.dataset_fingerprint[:12]}, not the small built-in corpus "
                         f"{dataset.fingerprint[:12]} this bench samples")
    samples = dataset.split("test")
    if args.samples > len(samples):
        raise SystemExit(f"--samples {args.samples}: the test split has {len(samples)}")
    samples = samples[:args.samples]
    unit, skeleton = tokenizer.downsample, tokenizer.skeleton
    lengths = [s.length // unit * unit for s in samples]
    captions = [s.captions[0].text for s in samples]
    real = [s.features[:n].astype(np.float32) for s, n in zip(samples, lengths, strict=True)]
    real_sums = jerk_sums([frame_jerk(f, skeleton) for f in real])
    _, data_codes = encode_samples(tokenizer, samples, progress=False)

    rows = {"real motion (its codes)": row_measures(real, data_codes, real_sums, skeleton, unit),
            "reconstruction": row_measures(
                tokenizer_reconstruction(tokenizer)(captions, np.array(lengths), 0,
                                                    motions=real),
                data_codes, real_sums, skeleton, unit)}
    sampling = {"steps": args.steps, "guidance": args.guidance}
    pipelines = {
        "MoGeFlow nearest": (MoGeFlowPipeline.from_pretrained(args.flow, tokenizer=tokenizer),
                             {"terminal": "nearest", **sampling}),
        "categorical prior": (MaskedPriorPipeline.from_pretrained(args.masked, tokenizer),
                              sampling)}
    for row, (pipeline, settings) in pipelines.items():
        motions = pipeline(captions, lengths, seed=args.seed, **settings)
        rows[row] = row_measures([m.features.astype(np.float32) for m in motions],
                                 [np.asarray(m.codes) for m in motions], real_sums, skeleton, unit)
        print(row, rows[row]["mean_change_rate"], rows[row]["jerk_ratio"], flush=True)

    name = "code_changes" + (f"_{args.tag}" if args.tag else "")
    result = {"dataset": dataset.name, "tokenizer": tokenizer.fingerprint,
              "flow": str(args.flow), "masked": str(args.masked), "samples": args.samples,
              "sampling": {**sampling, "seed": args.seed}, "groups": tokenizer.partition.names,
              "rows": rows}
    write_result(name, result)
    (RESULTS / f"{name}.md").write_text(markdown(result))


def markdown(result: dict) -> str:
    groups = result["groups"]
    lines = [f"# Code changes and jerk (tokenizer {result['tokenizer'][:12]}, "
             f"{result['samples']} test clips, s = {result['sampling']['guidance']:g}, "
             f"{result['sampling']['steps']} steps)", "",
             "Fraction of consecutive latent frames whose code changes, per group; over all "
             "groups and the jerk ratio with 95% clip-bootstrap intervals (paired: the same "
             "clips' real motion):", "",
             "| row | " + " | ".join(groups) + " | all | jerk / real |",
             "|---|" + "---|" * (len(groups) + 2)]
    for row, m in result["rows"].items():
        lines.append(f"| {row} | " + " | ".join(f"{x:.3f}" for x in m["code_change_rate"])
                     + " | {:.3f} ± {:.3f} | {:.2f} ± {:.2f} |".format(
                         *m["mean_change_rate"], *m["jerk_ratio"]))
    lines += ["", "Mean jerk (m/s^3) at latent boundaries, by how many groups change code there "
              "(boundaries in brackets):", "",
              "| row | " + " | ".join(f"{b} changed" for b in BINS) + " |",
              "|---|" + "---|" * len(BINS)]
    for row, m in result["rows"].items():
        cells = [f"{c['jerk']:.1f} ({c['boundaries']})" if c["jerk"] is not None else "-"
                 for c in m["jerk_by_changes"].values()]
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
