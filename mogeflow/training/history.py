"""A run's metric history as JSON lines (one record per logged step), the panels a trainer
asks `mogeflow.training.plots.history_figure` to draw of it, and the test of whether a curve in
it has reached its plateau."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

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


@dataclass(frozen=True)
class Plateau:
    """How much `key` still moved over the last part of a run, against its own noise.

    `change` is the least-squares line's change over the window (steps `first`..`last`);
    `noise` is that change's standard error from the residuals about the line. The run is flat
    when the change is within two standard errors of zero.
    """

    key: str
    first: int
    last: int
    points: int
    change: float
    noise: float
    mean: float

    @property
    def flat(self) -> bool:
        return bool(abs(self.change) <= 2 * self.noise)

    @property
    def relative_change(self) -> float:
        return self.change / self.mean if self.mean else float("nan")


def plateau(history: list[dict], key: str, last: float = 0.2) -> Plateau:
    """The `Plateau` of `key` over the last `last` fraction of the run's steps.

    Raises ValueError when the window holds fewer than 4 records of `key` (a line through
    fewer points has no noise estimate): validate more often or widen `last`.
    """
    rows = [(r["step"], float(r[key])) for r in history if isinstance(r.get(key), int | float)]
    if not rows:
        raise ValueError(f"no record of {key!r} in the history")
    end = max(s for s, _ in rows)
    window = [(s, v) for s, v in rows if s >= (1 - last) * end]
    if len(window) < 4:
        raise ValueError(f"{len(window)} records of {key!r} in the last {last:.0%} of the run "
                         f"(steps >= {(1 - last) * end:.0f}); a plateau test needs 4: validate "
                         "more often or widen `last`")
    steps, values = (np.array(c, dtype=float) for c in zip(*window, strict=True))
    slope, intercept = np.polyfit(steps, values, 1)
    residuals = values - (slope * steps + intercept)
    spread = ((steps - steps.mean()) ** 2).sum()
    slope_se = float(np.sqrt((residuals ** 2).sum() / (len(steps) - 2) / spread))
    span = steps[-1] - steps[0]
    return Plateau(key=key, first=int(steps[0]), last=int(steps[-1]), points=len(steps),
                   change=float(slope * span), noise=float(slope_se * span),
                   mean=float(values.mean()))
