"""Which attributes each row of a quality comparison gets wrong: the attribute accuracy of
`bench/quality.py`, split by attribute.

    python bench/attribute_breakdown.py [--quality bench/results/quality_cpu.json] \
        [--prior NAME=PRIOR_DIR ...] [--categorical NAME=PRIOR_DIR ...] [--tag TAG]

The rows are the quality result's own (real motion, each tokenizer's reconstruction, MoGeFlow,
the categorical prior, RVQ + flow), rebuilt from the folders it records and sampled with its
settings and seed, so each row's overall accuracy must equal the result's attribute cell: the
JSON records both and the bench refuses to write a table where they differ. `--prior` adds a
MoGeFlow prior trained on the same PartVQ (e.g. a `bench/flow_recipe.py` lever's), and
`--categorical` a categorical prior on it (a `--masked-levers` one), each paired against the
quality result's prior of its kind and against each other.

Per attribute: accuracy with its 95% binomial half-width, and the paired difference of two
rows over the same checks (MoGeFlow against the categorical prior, and each prior against its
tokenizer's reconstruction), with its 95% half-width; for the numeric attributes (distance,
angle, counts), how far measured values fall from the expected ones. Writes
bench/results/attribute_breakdown[_<tag>].{json,md,png}.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from functools import partial
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from bench.common import RESULTS, repo_path, write_result  # noqa: E402

REAL, PARTVQ, RVQ = "real motion", "PartVQ reconstruction", "RVQ reconstruction"
MOGEFLOW, CATEGORICAL, RVQ_FLOW = "MoGeFlow nearest", "categorical prior", "RVQ + flow"
PAIRS = ((MOGEFLOW, CATEGORICAL), (MOGEFLOW, PARTVQ), (CATEGORICAL, PARTVQ), (RVQ_FLOW, RVQ))
TOLERANCE = 1e-9


def per_attribute(checks: dict[tuple, bool]) -> dict[str, dict]:
    """(clip, segment, attribute) -> ok, to attribute -> {mean, half_width, checks}."""
    by: dict[str, list[bool]] = {}
    for (_, _, attribute), ok in checks.items():
        by.setdefault(attribute, []).append(ok)
    return {a: binomial_cell(v) for a, v in sorted(by.items())}


def binomial_cell(oks: list[bool]) -> dict:
    from mogeflow.eval.attributes import accuracy_cell

    return accuracy_cell(float(np.mean(oks)), len(oks))


def paired_difference(a: dict[tuple, bool], b: dict[tuple, bool]) -> dict[str, dict]:
    """Per attribute (and "overall"), mean of ok_a - ok_b over the checks both rows made, with
    the 95% half-width of that mean (the rows check the same clips, so the pairing removes
    the clips' own difficulty)."""
    if a.keys() != b.keys():
        raise ValueError(f"the rows made different checks: {len(a.keys() ^ b.keys())} of "
                         f"{len(a.keys() | b.keys())} are in one row only")
    by: dict[str, list[int]] = {"overall": []}
    for key in a:
        d = int(a[key]) - int(b[key])
        by.setdefault(key[2], []).append(d)
        by["overall"].append(d)
    out = {}
    for attribute, d in by.items():
        x = np.asarray(d, float)
        half = 1.96 * x.std(ddof=1) / math.sqrt(len(x)) if len(x) > 1 else float("nan")
        out[attribute] = {"mean": float(x.mean()), "half_width": float(half), "checks": len(x)}
    return out


def numeric_errors(checks) -> dict[str, dict]:
    """Per attribute whose expected and measured values are numbers (distances, angles,
    counts): the median and quartiles of measured / expected, the mean of measured - expected
    over its checks, and the share of checks that fall short (measured < expected). A prior
    that averages towards the mean motion walks too short (median < 1); one that misses in
    both directions has a median near 1 and wide quartiles."""
    by: dict[str, list[tuple[float, float]]] = {}
    for c in checks:
        if all(isinstance(v, (int, float)) and not isinstance(v, bool)
               for v in (c.expected, c.measured)):
            by.setdefault(c.attribute, []).append((float(c.expected), float(c.measured)))
    out = {}
    for attribute, pairs in sorted(by.items()):
        e, m = np.asarray(pairs).T
        ratio = m[e > 0] / e[e > 0]
        q25, q50, q75 = (np.quantile(ratio, [0.25, 0.5, 0.75]) if len(ratio)
                         else (np.nan, np.nan, np.nan))
        out[attribute] = {"checks": len(e),
                          "median_ratio": float(q50) if len(ratio) else None,
                          "ratio_quartiles": [float(q25), float(q75)],
                          "mean_difference": float(np.mean(m - e)),
                          "short_share": float(np.mean(m < e))}
    return out


def check_against_quality(overall: dict[str, float], quality_cells: dict[str, dict]) -> None:
    """Refuse a breakdown whose rows do not reproduce the quality result's attribute cells
    (other folders, seeds or settings than the result's)."""
    off = {row: (p, quality_cells[row]["mean"]) for row, p in overall.items()
           if row in quality_cells and abs(p - quality_cells[row]["mean"]) > TOLERANCE}
    if off:
        lines = "; ".join(f"{row}: {p:.4f} here, {q:.4f} in the result" for row, (p, q)
                          in off.items())
        raise SystemExit(f"the rebuilt rows do not reproduce the quality result's attribute "
                         f"accuracy ({lines}): its folders or settings changed since it ran")


def markdown(result: dict) -> str:
    rows, attributes = result["rows"], result["attributes"]
    head = ["attribute", "checks", *rows]
    lines = [f"# Attribute accuracy by attribute ({result['quality']})", "",
             f"Test split, seed {result['seed']}, one sample per clip ({result['sampling']}); "
             "accuracy ± 95% binomial half-width. Each row's overall equals the quality "
             "result's attribute cell (checked).", "",
             "| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for a in [*attributes, "overall"]:
        n = rows[REAL]["per_attribute"][a]["checks"] if a != "overall" else rows[REAL]["checks"]
        cells = []
        for r in rows.values():
            c = r["per_attribute"].get(a) if a != "overall" else r["overall"]
            cells.append(f"{c['mean']:.3f} ± {c['half_width']:.3f}" if c else "-")
        lines.append(f"| {'**overall**' if a == 'overall' else a} | {n} | "
                     + " | ".join(cells) + " |")
    lines += ["", "Paired differences over the same checks (mean of ok_a - ok_b ± 95% "
              "half-width; negative: the first row fails more):", "",
              "| attribute | " + " | ".join(result["paired"]) + " |",
              "|---" * (len(result["paired"]) + 1) + "|"]
    for a in [*attributes, "overall"]:
        cells = [f"{d[a]['mean']:+.3f} ± {d[a]['half_width']:.3f}"
                 for d in result["paired"].values()]
        lines.append(f"| {'**overall**' if a == 'overall' else a} | " + " | ".join(cells) + " |")
    numeric = sorted({a for r in rows.values() for a in r["numeric"]})
    lines += ["", "Numeric attributes: median [quartiles] of measured / expected, and the share "
              "of checks that fall short (measured < expected):", "",
              "| attribute | " + " | ".join(rows) + " |", "|---" * (len(rows) + 1) + "|"]
    for a in numeric:
        cells = []
        for r in rows.values():
            c = r["numeric"].get(a)
            cells.append(f"{c['median_ratio']:.2f} [{c['ratio_quartiles'][0]:.2f}, "
                         f"{c['ratio_quartiles'][1]:.2f}], {c['short_share']:.0%} short"
                         if c and c["median_ratio"] is not None else "-")
        lines.append(f"| {a} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def figure(result: dict):
    """Grouped bars: accuracy per attribute, one bar per row, with the binomial interval."""
    import matplotlib.pyplot as plt

    attributes, rows = result["attributes"], result["rows"]
    fig, ax = plt.subplots(figsize=(max(8, 0.7 * len(attributes)), 4))
    width = 0.8 / len(rows)
    x = np.arange(len(attributes))
    for i, (name, r) in enumerate(rows.items()):
        cells = [r["per_attribute"].get(a, {"mean": np.nan, "half_width": 0.0})
                 for a in attributes]
        ax.bar(x + (i - (len(rows) - 1) / 2) * width, [c["mean"] for c in cells], width,
               yerr=[c["half_width"] for c in cells], capsize=2, label=name)
    ax.set_xticks(x, attributes, rotation=45, ha="right")
    ax.set(ylabel="accuracy", ylim=(0, 1.05), title="attribute accuracy by attribute (test)")
    ax.legend(fontsize=7, ncol=len(rows), loc="upper center", bbox_to_anchor=(0.5, -0.42))
    fig.tight_layout()
    return fig


def row_generators(quality: dict, extra: dict[str, Path], dataset, device: str = "cpu",
                   extra_categorical: dict[str, Path] | None = None):
    """Row name -> generate_fn (None: real motion; a `Reconstruction`; else a sampler), built
    from the folders and sampling settings `quality` records; `extra` adds MoGeFlow priors and
    `extra_categorical` categorical ones on the same PartVQ, sampled with the same settings."""
    from mogeflow.baselines.masked import MaskedPriorPipeline
    from mogeflow.baselines.rvq_flow import rvq_flow_pipeline
    from mogeflow.eval.protocol import tokenizer_reconstruction
    from mogeflow.fingerprint import check_fingerprint
    from mogeflow.pipeline import MoGeFlowPipeline
    from mogeflow.tokenizer.frozen import FrozenTokenizer

    artifacts, sampling = quality["artifacts"], quality["sampling"]
    flow_settings = {"steps": sampling["steps"], "guidance": sampling["guidance"],
                     "solver": sampling["flow_solver"]}
    masked_settings = {"steps": sampling["steps"], "guidance": sampling["guidance"],
                       "temperature": sampling["masked_temperature"]}
    given = artifacts.get("given_tokenizers") or {}
    needed = ("partvq", "rvq") if "flow_rvq" in artifacts else ("partvq",)
    missing = [k for k in needed if k not in given]
    if missing:
        raise SystemExit(f"the quality result records no folder for its {', '.join(missing)} "
                         "tokenizer (run bench/quality.py with --partvq / --rvq folders)")
    partvq = FrozenTokenizer.load(given["partvq"])
    check_fingerprint(artifacts["partvq"]["fingerprint"], partvq.fingerprint, what="tokenizer",
                      expected_from="the quality result", actual_from=given["partvq"])
    flow = MoGeFlowPipeline.from_pretrained(artifacts["flow_partvq"], tokenizer=partvq,
                                            device=device)
    masked = MaskedPriorPipeline.from_pretrained(artifacts["masked"], partvq, device=device)
    rows = {REAL: None, PARTVQ: tokenizer_reconstruction(partvq),
            MOGEFLOW: lambda c, n, s: flow.generate_fn(c, n, s, terminal="nearest",
                                                       **flow_settings),
            CATEGORICAL: lambda c, n, s: masked.generate_fn(c, n, s, **masked_settings)}
    if "flow_rvq" in artifacts:
        rvq = FrozenTokenizer.load(given["rvq"])
        check_fingerprint(artifacts["rvq"]["fingerprint"], rvq.fingerprint, what="tokenizer",
                          expected_from="the quality result", actual_from=given["rvq"])
        rvq_flow = rvq_flow_pipeline(artifacts["flow_rvq"], rvq, device=device)
        rows[RVQ] = tokenizer_reconstruction(rvq)
        rows[RVQ_FLOW] = lambda c, n, s: rvq_flow.generate_fn(c, n, s, terminal="nearest",
                                                              **flow_settings)
    for name, folder in extra.items():
        pipe = MoGeFlowPipeline.from_pretrained(folder, tokenizer=partvq, device=device)
        rows[name] = partial(pipe.generate_fn, terminal="nearest", **flow_settings)
    for name, folder in (extra_categorical or {}).items():
        pipe = MaskedPriorPipeline.from_pretrained(folder, partvq, device=device)
        rows[name] = partial(pipe.generate_fn, **masked_settings)
    return rows


def parse_priors(items: list[str], parser, option: str = "--prior") -> dict[str, Path]:
    out = {}
    for item in items:
        name, sep, folder = item.partition("=")
        if not sep or not name or not folder:
            parser.error(f"{option} {item!r}: expected NAME=PRIOR_DIR")
        if not (Path(folder) / "config.json").is_file():
            parser.error(f"{option} {item!r}: {folder} has no config.json (not a prior folder)")
        out[name] = Path(folder)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python bench/attribute_breakdown.py",
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quality", default=str(RESULTS / "quality_cpu.json"),
                        help="a bench/quality.py result")
    parser.add_argument("--prior", nargs="*", default=[],
                        help="NAME=PRIOR_DIR: another MoGeFlow prior on the same PartVQ")
    parser.add_argument("--categorical", nargs="*", default=[],
                        help="NAME=PRIOR_DIR: another categorical prior on the same PartVQ")
    parser.add_argument("--tag", help="added to the result's name")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv if argv is not None else [])
    quality_path = Path(args.quality)
    if not quality_path.is_file():
        parser.error(f"--quality {quality_path}: no such file")
    extra = parse_priors(args.prior, parser)
    extra_categorical = parse_priors(args.categorical, parser, "--categorical")
    clash = sorted(set(extra) & set(extra_categorical))
    if clash:
        parser.error(f"--prior and --categorical both name {', '.join(clash)}: give each row "
                     "its own name")

    import torch

    from mogeflow.data import load_dataset
    from mogeflow.eval.attributes import dataset_attribute_report
    from mogeflow.fingerprint import check_fingerprint

    torch.set_num_threads(args.threads)
    quality = json.loads(quality_path.read_text())
    seed = 0  # bench/quality.py's: its corpus, draws and attribute samples all use seed 0
    dataset = load_dataset("builtin", size=quality["preset"]["size"], seed=seed)
    check_fingerprint(quality["dataset"]["fingerprint"], dataset.fingerprint, what="dataset",
                      expected_from="the quality result", actual_from="the built-in corpus")
    rows, numeric = {}, {}
    for name, fn in row_generators(quality, extra, dataset,
                                   extra_categorical=extra_categorical).items():
        print(f"checking {name} ...", flush=True)
        report = dataset_attribute_report(dataset, "test", fn, seed=seed)
        rows[name] = {(c.clip, c.segment, c.attribute): c.ok for c in report.checks}
        numeric[name] = numeric_errors(report.checks)
    overall = {name: float(np.mean(list(c.values()))) for name, c in rows.items()}
    check_against_quality(overall, quality["splits"]["test"]["attributes"])

    result = {"quality": repo_path(quality_path), "seed": seed,
              "sampling": ", ".join(f"{k} {v}" for k, v in quality["sampling"].items()),
              "extra_priors": {k: str(v) for k, v in {**extra, **extra_categorical}.items()},
              "attributes": sorted({k[2] for c in rows.values() for k in c}),
              "rows": {name: {"overall": binomial_cell(list(c.values())), "checks": len(c),
                              "per_attribute": per_attribute(c),
                              "numeric": numeric[name]} for name, c in rows.items()},
              "paired": {f"{a} - {b}": paired_difference(rows[a], rows[b])
                         for a, b in [*PAIRS, *((e, MOGEFLOW) for e in extra),
                                      *((e, CATEGORICAL) for e in extra_categorical),
                                      *((e, c) for e in extra for c in extra_categorical)]
                         if a in rows and b in rows}}
    name = "attribute_breakdown" + (f"_{args.tag}" if args.tag else "")
    write_result(name, result)
    (RESULTS / f"{name}.md").write_text(markdown(result))
    figure(result).savefig(RESULTS / f"{name}.png", dpi=110)


if __name__ == "__main__":
    main(sys.argv[1:])
