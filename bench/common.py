"""Shared helpers for the benchmarks: timing and result files."""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import torch

RESULTS = Path(__file__).resolve().parent / "results"


def repo_path(path: str | Path) -> str:
    """`path` relative to the repository when it lies inside it, so that a result names its
    input files the same in every checkout; otherwise as given."""
    root, resolved = RESULTS.parents[1], Path(path).resolve()
    return str(resolved.relative_to(root)) if resolved.is_relative_to(root) else str(path)


def best_of(fn, repeats: int = 5, warmup: int = 1) -> float:
    """Best wall time of `fn()` in seconds over `repeats` runs, after `warmup` runs."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def machine() -> dict:
    return {"cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
            "torch": torch.__version__, "python": platform.python_version(),
            "processor": platform.processor() or platform.machine(),
            "load_average_1min": os.getloadavg()[0]}


def check_device(device: str) -> None:
    """Refuse a CUDA `--device` where torch sees none, before any work starts."""
    import torch

    if device.startswith("cuda") and not torch.cuda.is_available():
        raise SystemExit(f"--device {device} asked for, but torch sees no CUDA device")


def shipped_evaluator(dataset):
    """The evaluator shipped with the `builtin` artifacts, refused unless `dataset` is the corpus
    it was trained on. Benches on the small corpus score with it, not with one retrained on
    first use: a retraining on another machine gives other weights, and other numbers."""
    from mogeflow.pretrained import pretrained_evaluator

    evaluator = pretrained_evaluator("builtin")
    evaluator.check_dataset(dataset.fingerprint, source=f"dataset {dataset.path}")
    return evaluator


def write_result(name: str, result: dict) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    result = {"benchmark": name, "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
              "machine": machine(), **result}
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return path
