"""Quality of the evaluator trained on the built-in `small` corpus (issue 5's bar).

Bar: real test motions reach R@3 >= 0.80 against their own captions (20 repeats of the
protocol's real-motion row); FID(test, train) is reported. The evaluator comes from
`load_evaluator` (trained with the default settings on first use, ~20 min on 2 busy cores,
then cached). Writes bench/results/eval_quality.json and eval_protocol_small.json.
"""

from __future__ import annotations

import time

from bench.common import RESULTS, write_result
from mogeflow.data import load_dataset
from mogeflow.eval.metrics import fid
from mogeflow.eval.protocol import REAL_ROW, evaluate
from mogeflow.eval.train_evaluator import load_evaluator

R3_BAR = 0.80


def main() -> None:
    start = time.perf_counter()
    dataset = load_dataset("builtin", size="small")
    evaluator = load_evaluator(dataset)
    trained = time.perf_counter()
    result = evaluate(None, dataset, split="test", repeats=20, seed=0, evaluator=evaluator,
                      progress=False)
    result.save(RESULTS / "eval_protocol_small.json")
    embeddings = {split: evaluator.encode_motions([s.features for s in dataset.split(split)])
                  for split in ("train", "val", "test")}
    real = result.summary()[REAL_ROW]
    write_result("eval_quality", {
        "dataset": {"name": dataset.name, "fingerprint": dataset.fingerprint,
                    "samples": {k: len(v) for k, v in embeddings.items()}},
        "evaluator": {"fingerprint": evaluator.fingerprint,
                      "config": evaluator.training_report["training"],
                      "own_retrieval": {"train": evaluator.training_report["train_retrieval"],
                                        "val": evaluator.training_report["val"]},
                      "missing_words": evaluator.training_report["missing_words"]},
        "real_test_row": {m: {"mean": iv.mean, "half_width": iv.half_width}
                          for m, iv in real.items()},
        "fid_test_train": fid(embeddings["train"], embeddings["test"]),
        "fid_val_train": fid(embeddings["train"], embeddings["val"]),
        "r3_bar": R3_BAR, "meets_r3_bar": real["R@3"].mean >= R3_BAR,
        "seconds": {"evaluator_load_or_train": trained - start,
                    "protocol_and_fid": time.perf_counter() - trained},
        "table": result.table(),
    })


if __name__ == "__main__":
    main()
