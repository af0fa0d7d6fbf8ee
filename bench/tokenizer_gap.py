"""Why RVQ + flow and MoGeFlow (PartVQ + flow) differ: each tokenizer's code space as a flow
target, measured on the same clips.

    python bench/tokenizer_gap.py --partvq PARTVQ_DIR --rvq RVQ_DIR \
        [--quality bench/results/quality_cpu.json] [--tag TAG]

For each frozen tokenizer, on the test split of its corpus (the frame states are what the
flow learns: `CodeSpace.endpoints`, each codebook at unit scale):
- geometry: Spearman rho between code distances and motion-prototype distances per codebook
  (the paper's metric alignment, `mogeflow.diagnostics.diagnose`), and how much the decoded
  motion changes when one codebook's code is replaced by a random one (whole body, normalised
  features): how much each codebook matters to the decoder;
- smoothness of the target: the mean squared step between consecutive latent frames over the
  mean squared distance between random frames (0: constant, 1: as far as two random frames),
  and the fraction of consecutive latent frames whose code changes, per codebook;
- the floor and the prior from `--quality` (a `bench/quality.py` result): reconstruction FID,
  flow FID and their ratio.
Writes bench/results/tokenizer_gap[_<tag>].{json,md}.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from bench.common import RESULTS, repo_path, write_result  # noqa: E402

ROWS = {"partvq": ("PartVQ reconstruction", "MoGeFlow nearest"),
        "rvq": ("RVQ reconstruction", "RVQ + flow")}


def target_smoothness(tokenizer, codes: list[np.ndarray], seed: int = 0) -> dict:
    """Consecutive-step and random-pair squared distances of the flow's frame states, and the
    per-codebook code change rate, over clips' code sequences (T_i/4, G)."""
    from mogeflow.eval.smoothness import code_change_rate
    from mogeflow.flow.codespace import CodeSpace

    space = CodeSpace.from_tokenizer(tokenizer)
    states = [space.endpoints(tokenizer, torch.as_tensor(c)[None].long())[0].flatten(1).numpy()
              for c in codes]
    steps = np.concatenate([np.sum(np.diff(s, axis=0) ** 2, axis=1) for s in states])
    frames = np.concatenate(states)
    rng = np.random.default_rng(seed)
    a, b = rng.integers(0, len(frames), (2, 20000))
    pairs = np.sum((frames[a] - frames[b]) ** 2, axis=1)
    changes = code_change_rate(codes)
    return {"step_over_random_pair": float(steps.mean() / pairs.mean()),
            "code_change_rate": [round(float(x), 4) for x in changes]}


def measure(tokenizer, dataset, n_replacements: int, seed: int) -> dict:
    from mogeflow.diagnostics.report import diagnose, encode_samples

    report = diagnose(tokenizer, dataset, "test", n_perm=200, n_boot=200,
                      n_replacements=n_replacements, untrained_control=False, seed=seed)
    _, codes = encode_samples(tokenizer, dataset.split("test"), progress=False)
    random_change = {g: next(r.body_change for r in rows if r.replacement == "random")
                     for g, rows in report.replacement.per_group.items()}
    return {"kind": tokenizer.kind, "fingerprint": tokenizer.fingerprint[:12],
            "codebooks": len(report.alignment.rows),
            "rho": {r.group: round(r.rho, 3) for r in report.alignment.rows},
            "mean_rho": round(report.alignment.mean_rho, 3),
            "random_replacement_body_change": {g: round(v, 4) for g, v in random_change.items()},
            **target_smoothness(tokenizer, codes, seed)}


def with_quality(rows: dict, quality: Path) -> dict:
    """`rows` with each tokenizer's floor, prior FID and their ratio from `quality`'s test
    summary (a `bench/quality.py` result); a row the result lacks stays without them."""
    table = json.loads(quality.read_text())["splits"]["test"]["summary"]
    for key, (floor, prior) in ROWS.items():
        if key in rows and floor in table and prior in table:
            f, p = table[floor]["FID"]["mean"], table[prior]["FID"]["mean"]
            rows[key].update(reconstruction_fid=round(f, 3), prior_fid=round(p, 3),
                             prior_over_floor=round(p / f, 2))
    return rows


def markdown(result: dict) -> str:
    lines = ["# PartVQ + flow against RVQ + flow: each tokenizer's code space as a flow target",
             "", f"Test split of builtin-{result['corpus']}; quality rows from "
             f"`{result['quality']}`.", "",
             "| tokenizer | codebooks | mean rho | random-code body change (min..max over "
             "codebooks) | step / random pair | code change rate (mean) | reconstruction FID "
             "| prior FID | prior / floor |", "|---" * 9 + "|"]
    for key, r in result["tokenizers"].items():
        change = list(r["random_replacement_body_change"].values())
        lines.append(
            f"| {key} ({r['fingerprint']}) | {r['codebooks']} | {r['mean_rho']:.3f} | "
            f"{min(change):.4f}..{max(change):.4f} | {r['step_over_random_pair']:.3f} | "
            f"{np.mean(r['code_change_rate']):.3f} | {r.get('reconstruction_fid', '-')} | "
            f"{r.get('prior_fid', '-')} | {r.get('prior_over_floor', '-')} |")
    lines += ["", "Per codebook:", ""]
    for key, r in result["tokenizers"].items():
        lines.append(f"- {key}: rho {r['rho']}; random-code body change "
                     f"{r['random_replacement_body_change']}; code change rate "
                     f"{r['code_change_rate']}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    from mogeflow.data import load_dataset
    from mogeflow.tokenizer.frozen import FrozenTokenizer

    parser = argparse.ArgumentParser(prog="python bench/tokenizer_gap.py")
    parser.add_argument("--partvq", required=True, help="a frozen PartVQ folder")
    parser.add_argument("--rvq", required=True, help="a frozen ResidualVQ folder")
    parser.add_argument("--quality", default=str(RESULTS / "quality_cpu.json"))
    parser.add_argument("--size", default="small")
    parser.add_argument("--replacements", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tag", help="added to the result's name, e.g. which ResidualVQ")
    args = parser.parse_args(argv if argv is not None else [])
    quality = Path(args.quality).resolve()
    # checked before the minutes of measuring, not after
    if not quality.is_file():
        parser.error(f"--quality {args.quality}: no such file; give a bench/quality.py result "
                     "(e.g. bench/results/quality_cpu.json)")
    dataset = load_dataset("builtin", size=args.size, seed=0)
    rows = {key: measure(FrozenTokenizer.load(path), dataset, args.replacements, args.seed)
            for key, path in (("partvq", args.partvq), ("rvq", args.rvq))}
    result = {"corpus": f"{args.size}-0", "quality": repo_path(quality),
              "tokenizers": with_quality(rows, quality)}
    name = "tokenizer_gap" + (f"_{args.tag}" if args.tag else "")
    write_result(name, result)
    (RESULTS / f"{name}.md").write_text(markdown(result))


if __name__ == "__main__":
    main(sys.argv[1:])
