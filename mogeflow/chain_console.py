"""The console of the notebook chain: one line per notebook and each warning once.

Notebook kernels write their warnings into the executed notebook (papermill runs them with
`log_output=False`, so cell output is not echoed). After each notebook, `ChainConsole` reads
the notebook's stderr outputs, keeps each warning's final text (progress bars dropped), and
prints a warning only the first time its category and message appear in the run: the same
warning from five notebooks is one line, noting the others. Long messages are shortened on the
console (a comma-separated list to its first few items and a count, a message to its first
lines); RUN/warnings.md keeps every warning in full with the notebooks that emitted it.

A kernel process's own stderr (its start-up and shutdown log, outside any cell) goes to
RUN/kernel_logs/NAME.log (`logged_kernel_manager`) and is shown the same way, each line once;
for a notebook that ran to its end the lines in `KERNEL_SHUTDOWN_NOISE` are left out (they come
from the kernel's shutdown), for a failed one every line is shown.
"""

from __future__ import annotations

import json
import linecache
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
WARNINGS_FILE = "warnings.md"
KERNEL_LOGS = "kernel_logs"
# Kernel log lines of a kernel's shutdown, after the notebook's last cell has finished, and why
# they are not about the notebook (they stay in the kernel log).
KERNEL_SHUTDOWN_NOISE = {
    "KeyboardInterrupt caught in kernel": "jupyter_client interrupts every kernel (SIGINT) "
    "before its shutdown request; a kernel still inside a message handler then logs this",
    "Assertion failed: pfd.revents & POLLIN": "libzmq aborts when a socket's pipe hangs up "
    "while the exiting kernel terminates its zmq context (zeromq/libzmq#1307), by chance: once "
    "in CI, never in 24 runs of the chain-console test alone",
}
MAX_ITEMS = 5       # items of a comma-separated list shown on the console
MAX_LINES = 4       # lines of one warning shown on the console
# `warnings.formatwarning`: "FILE:LINE: Category: message" then "  source line".
_HEADER = re.compile(r"^(?P<file>\S.*?):(?P<line>\d+): (?P<category>[A-Za-z_][\w.]*): "
                     r"(?P<message>.*)$")
_PROGRESS = re.compile(r"\d+%\|")  # a tqdm bar's final state: progress, not a warning


@dataclass
class ChainWarning:
    """One distinct warning of a run: where it was first raised and which notebooks raised it."""

    category: str
    message: str
    where: str
    notebooks: list[str] = field(default_factory=list)

    @property
    def key(self) -> tuple[str, str]:
        return self.category, self.message


def stream_text(executed: str | Path, stream: str = "stderr") -> str:
    """Everything the code cells of an executed notebook wrote to `stream` ("stderr" or
    "stdout"), in order."""
    cells = json.loads(Path(executed).read_text()).get("cells", [])
    parts = []
    for cell in cells:
        for out in cell.get("outputs", []):
            if out.get("output_type") == "stream" and out.get("name") == stream:
                text = out.get("text", "")
                parts.append(text if isinstance(text, str) else "".join(text))
    return "".join(parts)


def final_lines(text: str) -> list[str]:
    """The lines a terminal would end up showing: the last carriage-return segment of each
    line, without progress bars and blank lines."""
    lines = []
    for raw in text.split("\n"):
        line = raw.rstrip("\r").split("\r")[-1].rstrip()
        if line.strip() and not _PROGRESS.search(line):
            lines.append(line)
    return lines


def parse_warnings(text: str) -> list[ChainWarning]:
    """Warnings in stderr text: Python warnings (category, message without the source line
    Python prints under it) and any other stderr line as category "stderr"."""
    found: list[ChainWarning] = []
    current: ChainWarning | None = None
    source = ""
    for line in final_lines(text):
        header = _HEADER.match(line)
        if header:
            current = ChainWarning(header["category"], header["message"],
                                   f"{header['file']}:{header['line']}")
            source = linecache.getline(header["file"], int(header["line"])).strip()
            found.append(current)
        elif current is not None and _is_source_line(line, source):
            current = None
        elif current is not None:
            current.message += "\n" + line
        else:
            found.append(ChainWarning("stderr", line.strip(), "stderr"))
    return found


def _is_source_line(line: str, source: str) -> bool:
    """Whether `line` is the source line Python prints under a warning: the text of FILE:LINE
    or, where FILE is not on this machine (a kernel's cell), any line indented by exactly
    two spaces."""
    if not line.startswith("  "):
        return False
    return line.strip() == source if source else line[2:3] != " "


def shorten(message: str, max_items: int = MAX_ITEMS, max_lines: int = MAX_LINES) -> str:
    """A long warning for the console: lists cut to `max_items`, the message to `max_lines`."""
    lines = []
    for line in message.split("\n"):
        items = line.split(", ")
        if len(items) > max_items + 1:
            line = ", ".join(items[:max_items]) + f", ... ({len(items) - max_items} more)"
        lines.append(line)
    if len(lines) > max_lines:
        lines = lines[:max_lines] + [f"... ({len(lines) - max_lines} more lines)"]
    return "\n".join(lines)


def _short_path(where: str) -> str:
    """FILE:LINE with FILE relative to the repository when it lies inside it."""
    try:
        return str(Path(where).relative_to(REPO))
    except ValueError:
        return where


def logged_kernel_manager(log_path: str | Path) -> type:
    """An AsyncKernelManager class whose kernel process writes its stderr to `log_path`."""
    from jupyter_client.manager import AsyncKernelManager

    class LoggedKernelManager(AsyncKernelManager):
        async def _async_launch_kernel(self, kernel_cmd, **kw):
            # the child keeps its own descriptor; the parent's closes after the launch
            with open(log_path, "ab") as log:
                await super()._async_launch_kernel(kernel_cmd, stderr=log, **kw)

    return LoggedKernelManager


def kernel_log_lines(path: str | Path, finished: bool = True) -> list[ChainWarning]:
    """The lines of a kernel log as category "kernel", less `KERNEL_SHUTDOWN_NOISE` when the
    notebook `finished` (ran to its end): a kernel that died mid-notebook keeps every line."""
    path = Path(path)
    if not path.exists():
        return []
    lines = final_lines(path.read_text(errors="replace"))
    return [ChainWarning("kernel", line.strip(), "kernel") for line in lines
            if not (finished and any(noise in line for noise in KERNEL_SHUTDOWN_NOISE))]


class ChainConsole:
    """Prints the chain's progress through `log` (one call per line) and its warnings once.

    Args:
        run_dir: the run folder; `close` writes RUN/warnings.md there.
        total: how many notebooks the chain has.
        log: receives each console line.
    """

    def __init__(self, run_dir: str | Path, total: int, log: Callable[[str], None] = print):
        self.run_dir, self.total, self.log = Path(run_dir), total, log
        self.warnings: dict[tuple[str, str], ChainWarning] = {}
        self.shortened = False

    def notebook_done(self, index: int, name: str, status: str, seconds: float,
                      executed: str | Path | None = None, kernel_log: str | Path | None = None,
                      note: str = "") -> None:
        """The notebook's line, then the warnings its executed notebook and its kernel log
        hold that this run has not shown yet."""
        line = f"[{index}/{self.total}] {name:<26} {status:<7}"
        line += f" {seconds:7.1f} s" if status in ("ran", "failed") else ""
        self.log(line + (f"  {note}" if note else ""))
        found = ([] if kernel_log is None
                 else kernel_log_lines(kernel_log, finished=status == "ran"))
        if executed is not None and Path(executed).exists():
            found += parse_warnings(stream_text(executed))
        for warning in found:
            seen = self.warnings.get(warning.key)
            if seen is not None:
                if name not in seen.notebooks:
                    seen.notebooks.append(name)
                continue
            warning.notebooks.append(name)
            self.warnings[warning.key] = warning
            text = shorten(warning.message)
            self.shortened |= text != warning.message
            where = ("" if warning.category in ("stderr", "kernel")
                     else f" ({_short_path(warning.where)})")
            first, *rest = text.split("\n")
            self.log(f"    {warning.category}{where}: {first}")
            for line in rest:
                self.log(f"      {line}")

    def close(self) -> Path | None:
        """Write RUN/warnings.md (every distinct warning in full) and say how many there were
        and which recurred; None when the run had no warning."""
        path = self.run_dir / WARNINGS_FILE
        if not self.warnings:
            path.unlink(missing_ok=True)
            return None
        lines = ["# Warnings of this run, each once, in full", ""]
        for w in self.warnings.values():
            lines += [f"## {w.category} ({w.where})", "",
                      f"raised by: {', '.join(w.notebooks)}", "", "```", w.message, "```", ""]
        path.write_text("\n".join(lines))
        recurring = [w for w in self.warnings.values() if len(w.notebooks) > 1]
        summary = f"{len(self.warnings)} distinct warning(s), each shown once"
        if recurring:
            summary += "; recurring: " + "; ".join(
                f"{w.category} in {len(w.notebooks)} notebooks" for w in recurring)
        full = "full text" if self.shortened else "all of them"
        self.log(f"{summary} ({full} in {path})")
        return path
