"""Skipped items are reported, never dropped silently: `SkipReport` collects them and warns once.

The warning gives the count and a few names per reason, so a log stays readable when hundreds
of clips are left out; the full list stays with whoever owns the report (it names where).
"""

from __future__ import annotations

import warnings
from collections import defaultdict
from dataclasses import dataclass, field

EXAMPLES = 5  # names a warning shows per reason


class DataWarning(UserWarning):
    """Some clips, captions or spans of a dataset were skipped; the message counts them per
    reason, names a few, and says where the full list is."""


@dataclass(frozen=True)
class Skipped:
    """One skipped item: a clip name (or `name:line` for a caption line) and why."""

    item: str
    reason: str


@dataclass
class SkipReport:
    """Collects skipped items of one kind ("clips", "caption lines") from one source.

    `full_list` says where a reader finds every item (e.g. "MotionDataset.skipped('train')").
    """

    what: str
    source: str
    items: list[Skipped] = field(default_factory=list)
    full_list: str = ""

    def add(self, item: str, reason: str) -> None:
        self.items.append(Skipped(item, reason))

    def extend(self, skipped: list[Skipped]) -> None:
        self.items.extend(skipped)

    def __len__(self) -> int:
        return len(self.items)

    def message(self, total: int | None = None) -> str:
        """The skipped items grouped by reason: counts, the first `EXAMPLES` names of each
        reason, and where the full list is when some were left out of the message."""
        by_reason: dict[str, list[str]] = defaultdict(list)
        for s in self.items:
            by_reason[s.reason].append(s.item)
        of_total = f" of {total}" if total is not None else ""
        lines = [f"skipped {len(self.items)}{of_total} {self.what} in {self.source}:"]
        for reason, names in sorted(by_reason.items(), key=lambda kv: (-len(kv[1]), kv[0])):
            more = len(names) - EXAMPLES
            shown = ", ".join(names[:EXAMPLES]) + (f", ... ({more} more)" if more > 0 else "")
            lines.append(f"  {len(names)} x {reason}: {shown}")
        if self.full_list and any(len(names) > EXAMPLES for names in by_reason.values()):
            lines.append(f"  full list: {self.full_list}")
        return "\n".join(lines)

    def warn(self, total: int | None = None, stacklevel: int = 3) -> None:
        """Emit one `DataWarning` with `message` (nothing when none was skipped)."""
        if self.items:
            warnings.warn(self.message(total), DataWarning, stacklevel=stacklevel)
