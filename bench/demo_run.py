"""`make demo` as a new user meets it: a fresh clone, no .venv, an empty cache, timed.

    python bench/demo_run.py              # clones this checkout's HEAD into a temporary folder

The clone gets `../shared` beside it (a link to this checkout's), as a checkout of the project
has, so the built-in corpus includes its real subset and the demo takes the shipped tokenizer
and evaluator. Run it on idle cores: the wall time is the result. Writes
bench/results/demo_run.json: the total and per-notebook seconds from the chain's console, and
06_evaluation's protocol rows with their attribute accuracy.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import write_result  # noqa: E402
from mogeflow.chain_console import stream_text  # noqa: E402
from mogeflow.pipeline_runner import NOTEBOOKS  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
# `ChainConsole.notebook_done`'s line; a reused or skipped notebook has no seconds
NOTEBOOK_LINE = re.compile(r"^\[\d+/\d+\] (\S+)\s+(ran|reused|failed|skipped)(?: +([\d.]+) s)?",
                           re.MULTILINE)


def notebook_seconds(console: str) -> dict[str, list]:
    """{notebook: [status, seconds or None]} from the chain's one line per notebook."""
    return {m.group(1): [m.group(2), float(m.group(3)) if m.group(3) else None]
            for m in NOTEBOOK_LINE.finditer(console)}


def protocol_rows(evaluation_dir: Path) -> dict:
    """06_evaluation's rows as {row: {metric: [mean, 95% half-width]}}, and each row's
    attribute accuracy."""
    protocol = json.loads((evaluation_dir / "protocol.json").read_text())
    attributes = json.loads((evaluation_dir / "attributes.json").read_text())
    rows = {row: {k: [v["mean"], v["half_width"]] for k, v in metrics.items()}
            for row, metrics in protocol["summary"].items()}
    return {"repeats": protocol["protocol"]["repeats"],
            "evaluator": protocol["protocol"]["evaluator"]["fingerprint"],
            "dataset": protocol["protocol"]["dataset"]["fingerprint"], "rows": rows,
            "attribute_accuracy": {row: a["overall"] for row, a in attributes.items()}}


def main(argv: list[str] | None = None) -> None:
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, check=True,
                          capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory(prefix="demo_run.") as tmp:
        clone = Path(tmp) / "repo"
        subprocess.run(["git", "clone", "-q", str(REPO), str(clone)], check=True)
        (Path(tmp) / "shared").symlink_to((REPO.parent / "shared").resolve())
        env = {**os.environ, "MOGEFLOW_CACHE": str(Path(tmp) / "cache")}
        start = time.perf_counter()
        run = subprocess.run(["make", "demo"], cwd=clone, env=env, capture_output=True,
                             text=True)
        seconds = time.perf_counter() - start
        if run.returncode != 0:
            raise SystemExit(f"make demo failed ({run.returncode}) in {clone}:\n"
                             f"{run.stdout[-3000:]}\n{run.stderr[-3000:]}")
        notebooks = notebook_seconds(run.stdout)
        if sorted(notebooks) != sorted(NOTEBOOKS) or any(
                status != "ran" for status, _ in notebooks.values()):
            raise SystemExit(f"a fresh clone must run every notebook; the console says "
                             f"{notebooks}")
        said = stream_text(clone / "runs" / "demo" / "01_tokenizer_freezing" /
                           "01_tokenizer_freezing.ipynb", "stdout")
        tokenizer = re.search(r"^tokenizer: .*$", said, re.MULTILINE)
        result = {"commit": head, "seconds_total": round(seconds, 1),
                  "seconds_notebooks": {k: s for k, (_, s) in notebooks.items()},
                  "seconds_notebooks_sum": round(sum(s for _, s in notebooks.values()), 1),
                  "tokenizer": tokenizer.group(0) if tokenizer else None,
                  **protocol_rows(clone / "runs" / "demo" / "06_evaluation")}
    write_result("demo_run", result)


if __name__ == "__main__":
    main(sys.argv[1:])
