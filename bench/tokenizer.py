"""PartVQ on the built-in `small` corpus with the `cpu` preset, the generic RVQ beside it.

Targets (issue 4): test-split MPJPE <= 35 mm (root-aligned, the usual tokenizer
reconstruction MPJPE; the global one, with the integrated root path, is reported beside it);
>= 90% of the 128 codes of every group used on the test split; training <= 15 min on 2
cores; the `real` subset (never trained on) and a ResidualVQ with a matched parameter count
reported beside it.
Run: `nice -n 10 python -m bench tokenizer` (runs go to runs/bench_tokenizer/).
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import torch

from bench.common import write_result
from mogeflow.baselines.comparison import matched_rvq_config
from mogeflow.configs import config_to_dict
from mogeflow.data import load_dataset
from mogeflow.tokenizer.config import train_preset
from mogeflow.tokenizer.frozen import FrozenTokenizer
from mogeflow.tokenizer.metrics import reconstruction_report
from mogeflow.tokenizer.partition import Partition
from mogeflow.tokenizer.partvq import PartVQ
from mogeflow.tokenizer.train import train_tokenizer

RUNS = Path(__file__).resolve().parents[1] / "runs" / "bench_tokenizer"


def param_count(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def train_or_reuse(dataset, config, name: str) -> tuple[FrozenTokenizer, dict]:
    """Train into runs/bench_tokenizer/NAME, or reuse a finished run of the same config and
    dataset (its recorded training times included), so re-scoring needs no retraining."""
    out = RUNS / name
    record_path = out / "bench_train.json"
    if record_path.exists() and (out / "tokenizer").exists():
        record = json.loads(record_path.read_text())
        tok = FrozenTokenizer.load(out / "tokenizer")
        if record["config"] == config_to_dict(config) and \
                tok.dataset_fingerprint == dataset.fingerprint:
            return tok, record
    shutil.rmtree(out, ignore_errors=True)
    wall, cpu = time.perf_counter(), time.process_time()
    result = train_tokenizer(dataset, config, out)
    record = {"train_wall_seconds": time.perf_counter() - wall,
              "train_cpu_seconds": time.process_time() - cpu, "config": config_to_dict(config)}
    record_path.write_text(json.dumps(record, indent=2) + "\n")
    return result.tokenizer, record


def run(dataset, config, name: str) -> dict:
    tok, record = train_or_reuse(dataset, config, name)
    row = {"kind": config.tokenizer.kind, "width": config.tokenizer.width,
           "parameters": param_count(tok.model), "steps": config.steps,
           "train_wall_seconds": record["train_wall_seconds"],
           "train_cpu_seconds": record["train_cpu_seconds"], "groups": tok.group_names,
           "tokenizer_fingerprint": tok.fingerprint}
    real = set(dataset.real_names)
    test = dataset.split("test")
    subsets = {"test": test, "test_builtin": [s for s in test if s.clip not in real],
               "real": dataset.split("real")}
    for split, samples in subsets.items():
        report = reconstruction_report(tok, [s.features for s in samples])
        report.pop("histogram")
        row[split] = report
    return row


def main() -> None:
    # One thread: on a shared machine two OpenMP threads spin-wait and cost ~10x the CPU.
    torch.set_num_threads(1)
    dataset = load_dataset("builtin", size="small")
    config = train_preset("cpu")
    partvq = run(dataset, config, "partvq")
    part = Partition.load(RUNS / "partvq" / "partition.json")
    rvq_config = matched_rvq_config(config, param_count(PartVQ(config.tokenizer, part.dims)))
    rvq = run(dataset, rvq_config, "rvq")
    test = partvq["test"]
    write_result("tokenizer", {
        "dataset": dataset.name, "dataset_fingerprint": dataset.fingerprint,
        "preset": "cpu", "partvq": partvq, "rvq_matched": rvq,
        "targets": {
            "test_mpjpe_root_aligned_mm<=35": test["mpjpe_root_aligned_mm"] <= 35.0,
            "test_mpjpe_global_mm<=35": test["mpjpe_mm"] <= 35.0,
            "test_usage_every_group>=0.9": min(test["usage"]) >= 0.9,
            "train_wall_seconds<=900": partvq["train_wall_seconds"] <= 900.0,
            "train_cpu_seconds<=900": partvq["train_cpu_seconds"] <= 900.0,
        },
        "note": "wall time on a machine shared by several engineers; train_cpu_seconds is "
                "this process's CPU time (1 torch thread). 'test' includes the real clips; "
                "'test_builtin' is the test split without them; 'real' is the real subset",
    })


if __name__ == "__main__":
    main()
