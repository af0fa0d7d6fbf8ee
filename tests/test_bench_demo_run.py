"""bench/demo_run.py reads the chain's console lines and the demo's evaluation folder."""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import RESULTS  # noqa: E402
from bench.demo_run import notebook_seconds  # noqa: E402
from mogeflow.chain_console import ChainConsole  # noqa: E402
from mogeflow.run_report import README_DEMO  # noqa: E402


def test_the_console_lines_of_the_chain_parse_to_status_and_seconds(tmp_path):
    lines: list[str] = []
    console = ChainConsole(tmp_path, total=3, log=lines.append)
    console.notebook_done(1, "00_data", "ran", 37.14)
    console.notebook_done(2, "01_tokenizer_freezing", "reused", 0.0)
    console.notebook_done(3, "03_flow_training", "failed", 603.9, note="see the cell")
    parsed = notebook_seconds("\n".join(["make output", *lines, "report: ..."]))
    assert parsed == {"00_data": ["ran", 37.1], "01_tokenizer_freezing": ["reused", None],
                      "03_flow_training": ["failed", 603.9]}


def test_the_committed_demo_run_is_the_row_the_readme_quotes():
    record = json.loads((RESULTS / "demo_run.json").read_text())
    row = record["rows"]["MoGeFlow"]
    assert round(row["R@3"][0], 3) == README_DEMO["R@3"]
    assert round(row["FID"][0], 3) == README_DEMO["FID"]
    assert round(record["attribute_accuracy"]["MoGeFlow"], 3) == README_DEMO["attribute accuracy"]
    assert abs(sum(record["seconds_notebooks"].values()) - record["seconds_notebooks_sum"]) < 0.5
