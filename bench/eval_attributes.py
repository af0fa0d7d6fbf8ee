"""Attribute checks on the real (ground-truth) motions of the built-in `small` corpus.

The thresholds in `mogeflow.eval.attributes` are calibrated so that the overall score on the
test split is >= 0.95; this records the score per attribute, a few failures of each, and the
physical metrics, for the test and val splits. Writes bench/results/eval_attributes.json.
"""

from __future__ import annotations

import time
from collections import defaultdict

from bench.common import write_result
from mogeflow.data import load_dataset
from mogeflow.eval.attributes import dataset_attribute_report

SCORE_BAR = 0.95


def main() -> None:
    dataset = load_dataset("builtin", size="small")
    out = {"dataset": {"name": dataset.name, "fingerprint": dataset.fingerprint},
           "score_bar": SCORE_BAR}
    for split in ("test", "val"):
        start = time.perf_counter()
        report = dataset_attribute_report(dataset, split)
        failures = defaultdict(list)
        for c in report.failures():
            failures[c.attribute].append([c.clip, c.expected, c.measured])
        out[split] = {**report.to_dict(), "seconds": time.perf_counter() - start,
                      "meets_bar": report.overall >= SCORE_BAR,
                      "failures": {k: v[:10] for k, v in failures.items()}}
    write_result("eval_attributes", out)


if __name__ == "__main__":
    main()
