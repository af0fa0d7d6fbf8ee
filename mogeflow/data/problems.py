"""Skipped items are reported, never dropped silently: `SkipReport` collects them and warns once."""

from __future__ import annotations

import warnings
from collections import defaultdict
from dataclasses import dataclass, field


class DataWarning(UserWarning):
    """Some clips, captions or spans of a dataset were skipped; the message lists each one."""


@dataclass(frozen=True)
class Skipped:
    """One skipped item: a clip name (or `name:line` for a caption line) and why."""

    item: str
    reason: str


@dataclass
class SkipReport:
    """Collects skipped items of one kind ("clips", "caption lines") from one source."""

    what: str
    source: str
    items: list[Skipped] = field(default_factory=list)

    def add(self, item: str, reason: str) -> None:
        self.items.append(Skipped(item, reason))

    def extend(self, skipped: list[Skipped]) -> None:
        self.items.extend(skipped)

    def __len__(self) -> int:
        return len(self.items)

    def message(self, total: int | None = None) -> str:
        """Every skipped item grouped by reason, with counts."""
        by_reason: dict[str, list[str]] = defaultdict(list)
        for s in self.items:
            by_reason[s.reason].append(s.item)
        of_total = f" of {total}" if total is not None else ""
        lines = [f"skipped {len(self.items)}{of_total} {self.what} in {self.source}:"]
        for reason, names in sorted(by_reason.items(), key=lambda kv: (-len(kv[1]), kv[0])):
            lines.append(f"  {len(names)} x {reason}: {', '.join(names)}")
        return "\n".join(lines)

    def warn(self, total: int | None = None, stacklevel: int = 3) -> None:
        """Emit one `DataWarning` listing every skipped item (nothing when none was skipped)."""
        if self.items:
            warnings.warn(self.message(total), DataWarning, stacklevel=stacklevel)
