"""A run's metric history as JSON lines (one record per logged step), and the panels a trainer
asks `mogeflow.training.plots.history_figure` to draw of it."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from mogeflow.training.distributed import is_main


def append_jsonl(path: str | Path, record: Mapping) -> None:
    """Append one JSON line of metrics (main process only): the run's history for plots."""
    if not is_main():
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(json.dumps(dict(record)) + "\n")


def read_jsonl(path: str | Path) -> list[dict]:
    """All records written by `append_jsonl`."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


@dataclass(frozen=True)
class Panel:
    """One axes of a history figure: these history keys against the step."""

    title: str
    keys: tuple[str, ...]
    ylabel: str = ""
    log: bool = False
