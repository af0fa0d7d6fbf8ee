"""Geometry diagnostics on the `cpu`-preset tokenizers of the built-in `small` corpus.

Targets (issue 6): mean rho over groups >= 0.6 (paper: 0.821 on HumanML3D), shuffled mean
within +-0.05 of 0, replacement changes near < mid < far with non-overlapping 95% intervals
in the body, group and window columns, on the test split and on the `real` subset. Also the
untrained-architecture control and the ResidualVQ layer by layer.
Needs the tokenizers of `python -m bench tokenizer` (runs/bench_tokenizer/{partvq,rvq}).
"""

from __future__ import annotations

from pathlib import Path

from bench.common import write_result
from bench.tokenizer import RUNS
from mogeflow.data import load_dataset
from mogeflow.diagnostics.report import diagnose
from mogeflow.tokenizer.frozen import FrozenTokenizer

OUT = Path(__file__).resolve().parents[1] / "runs" / "bench_geometry"


def targets(report) -> dict:
    d = report.to_dict()
    return {"mean_rho>=0.6": d["mean_rho"] >= 0.6,
            "abs(mean_shuffled_rho)<=0.05": abs(d["mean_shuffled_rho"]) <= 0.05,
            **{f"monotone_separated_{k}": v for k, v in d["replacement_monotone"].items()}}


def main() -> None:
    dataset = load_dataset("builtin", size="small")
    result = {"dataset": dataset.name, "n_min": 20, "n_perm": 1000, "n_boot": 1000,
              "n_replacements": 400}
    for kind in ("partvq", "rvq"):
        folder = RUNS / kind / "tokenizer"
        if not folder.is_dir():
            raise FileNotFoundError(f"no tokenizer at {folder}; run `python -m bench tokenizer`")
        tokenizer = FrozenTokenizer.load(folder)
        for split in ("test", "real"):
            n_min = 20 if split == "test" else 5
            report = diagnose(tokenizer, dataset, split, n_min=n_min, n_perm=1000, n_boot=1000,
                              n_replacements=400, untrained_control=kind == "partvq", seed=0)
            report.save(OUT, name=f"{kind}_{split}")
            result[f"{kind}_{split}"] = {**report.to_dict(), "targets": targets(report)}
            print(report.to_markdown())
    write_result("geometry", result)


if __name__ == "__main__":
    main()
