"""HumanML3D caption files: one caption a line, `caption#word/POS word/POS ...#start#end`.

start/end are seconds into the clip; `0.0#0.0` means the whole clip, anything else a sub-span
that becomes its own sample. A NaN start or end counts as 0, as the standard loaders read it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from mogeflow.data.problems import Skipped


@dataclass(frozen=True)
class Caption:
    """One caption line.

    Attributes:
        text: the caption as written.
        tokens: "word/POS" strings (the evaluator's text encoder input).
        start, end: span in seconds; both 0 for the whole clip.
    """

    text: str
    tokens: tuple[str, ...]
    start: float = 0.0
    end: float = 0.0

    @property
    def whole_clip(self) -> bool:
        return self.start == 0.0 and self.end == 0.0

    @property
    def words(self) -> list[str]:
        return [t.rsplit("/", 1)[0] for t in self.tokens]

    @property
    def pos(self) -> list[str]:
        return [t.rsplit("/", 1)[1] for t in self.tokens]

    def to_line(self) -> str:
        return f"{self.text}#{' '.join(self.tokens)}#{self.start}#{self.end}"


def parse_caption_line(line: str) -> Caption:
    """Parse one line; raises ValueError saying what is wrong with it."""
    fields = line.strip().split("#")
    if len(fields) < 4:
        raise ValueError(f"has {len(fields)} '#'-separated fields, needs 4 "
                         "(caption#word/POS ...#start#end)")
    # A '#' inside the caption text would add fields at the front; the last three are fixed.
    text, tokens_field, start_field, end_field = "#".join(fields[:-3]), *fields[-3:]
    text = text.strip()
    if not text:
        raise ValueError("empty caption text")
    tokens = tuple(tokens_field.split())
    bad = [t for t in tokens if "/" not in t or t.startswith("/") or t.endswith("/")]
    if bad:
        raise ValueError(f"tokens without a word/POS form: {bad[:5]}")
    try:
        start, end = float(start_field), float(end_field)
    except ValueError:
        raise ValueError(f"start/end {start_field!r}/{end_field!r} are not numbers") from None
    start = 0.0 if math.isnan(start) else start
    end = 0.0 if math.isnan(end) else end
    if not (math.isfinite(start) and math.isfinite(end)):
        raise ValueError(f"start/end {start}/{end} are infinite")
    if start < 0 or (end != 0.0 and end <= start):
        raise ValueError(f"span {start}..{end} s is not a valid interval")
    return Caption(text=text, tokens=tokens, start=start, end=end)


def read_captions(path: str | Path, frames: int | None = None, fps: float | None = None
                  ) -> tuple[list[Caption], list[Skipped]]:
    """All valid captions of a file and one `Skipped` ("NAME.txt:LINE", why) per bad line.

    Blank lines are ignored; a file with no caption line is a `Skipped` ("NAME.txt", why).
    Given the clip's `frames` and `fps`, a span that starts at or after the clip's end (it
    would cut no frame) is a bad line too. A missing file raises FileNotFoundError.
    """
    path = Path(path)
    captions: list[Caption] = []
    problems: list[Skipped] = []
    lines = path.read_text(encoding="utf-8").splitlines()
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            caption = parse_caption_line(line)
        except ValueError as err:
            problems.append(Skipped(f"{path.name}:{number}", f"caption line {err}"))
            continue
        if frames is not None and not caption.whole_clip and int(caption.start * fps) >= frames:
            problems.append(Skipped(
                f"{path.name}:{number}", f"caption span {caption.start:g}..{caption.end:g} s "
                f"lies outside the clip ({frames} frames = {frames / fps:.2f} s)"))
            continue
        captions.append(caption)
    if not any(line.strip() for line in lines):
        problems.append(Skipped(path.name, "caption file is empty"))
    return captions, problems
