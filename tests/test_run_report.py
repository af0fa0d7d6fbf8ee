"""The run report's summary (mogeflow/run_report.py) and the chain's console
(mogeflow/chain_console.py).

The summary tests read the folder of the tiny chain that the session runs once (`tiny_chain`,
conftest.py): the headline numbers in report.html must be the JSON artifacts' numbers, the
appendix must exist, the samples must be embedded, and a run stopped early must give a summary
that names what is missing. The console tests feed it stderr text as kernels write it.
"""

from __future__ import annotations

import json
import re
import shutil
import warnings
from dataclasses import replace
from html.parser import HTMLParser
from pathlib import Path

import nbformat
import pytest

from mogeflow.chain_console import (
    WARNINGS_FILE,
    ChainConsole,
    kernel_log_lines,
    parse_warnings,
    shorten,
)
from mogeflow.data.problems import DataWarning
from mogeflow.pipeline_runner import PRESETS, ChainResult, NotebookRun, run_chain
from mogeflow.run_report import (
    README_DEMO,
    geometry_verdict,
    summarise_run,
    write_report,
)

ROOT = Path(__file__).resolve().parents[1]


class _Tables(HTMLParser):
    """Every <table> of an HTML page as rows of cell texts."""

    def __init__(self):
        super().__init__()
        self.tables: list[list[list[str]]] = []
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.tables[-1][-1].append("".join(self._cell).strip())
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def _tables(page: str) -> list[list[list[str]]]:
    parser = _Tables()
    parser.feed(page)
    return parser.tables


def _pm(cell: dict) -> str:
    return f"{cell['mean']:.3f} ± {cell['half_width']:.3f}"


# --- the summary on hand-written artifacts ----------------------------------------------------

def _alignment_row(group: str, rho: float, low: float) -> dict:
    return {"group": group, "supported": 30, "codebook_size": 32, "rho": rho,
            "rho_ci95": [low, rho + 0.05], "shuffled_rho_mean": 0.0, "shuffled_rho_std": 0.1,
            "n_min": 3, "n_pairs": 400}


def _write_geometry(run_dir: Path, lows: list[float], monotone: bool, untrained: float) -> None:
    rows = [_alignment_row(f"g{i}", low + 0.1, low) for i, low in enumerate(lows)]
    mean = sum(r["rho"] for r in rows) / len(rows)
    record = {"mean_rho": mean, "mean_shuffled_rho": 0.0, "untrained_mean_rho": untrained,
              "replacement_monotone": {c: monotone for c in
                                       ("body_change", "group_change", "window_change")},
              "alignment": {"rows": rows}}
    (run_dir / "02_geometry_diagnostics").mkdir(parents=True, exist_ok=True)
    (run_dir / "02_geometry_diagnostics" / "geometry_test.json").write_text(json.dumps(record))


def test_geometry_verdict_reads_the_controls(tmp_path):
    _write_geometry(tmp_path, [0.5, 0.6, 0.7], monotone=True, untrained=0.1)
    verdict = geometry_verdict(tmp_path)
    assert verdict.startswith("The codebook geometry holds: ")
    assert "mean Spearman ρ 0.700 against 0.000" in verdict and "3 of 3 groups" in verdict
    assert "separated intervals in 3 of 3 measures (body, group, window)" in verdict
    assert "Untrained control: ρ 0.100." in verdict
    # a CI reaching into the shuffled control's 95% range (0 + 1.96 * 0.1) is not alignment
    _write_geometry(tmp_path, [0.1, 0.6, 0.15], monotone=False, untrained=0.9)
    verdict = geometry_verdict(tmp_path)
    assert verdict.startswith("The codebook geometry holds only in part: ")
    assert "1 of 3 groups" in verdict and "in 0 of 3 measures." in verdict
    assert "aligns as well (ρ 0.900), so this alignment is not the training's doing" in verdict
    claims = summarise_run(tmp_path, "tiny", []).claims
    assert [c.reproduced for c in claims] == [False, False]


def _write_ablations(run_dir: Path, rows: dict[str, tuple[float, float, float, float]]) -> None:
    """07's quality.json with test-split rows {name: (R@3, half-width, FID, half-width)}."""
    summary = {name: {"R@3": {"mean": r, "half_width": rh}, "FID": {"mean": f, "half_width": fh}}
               for name, (r, rh, f, fh) in rows.items()}
    (run_dir / "07_ablations").mkdir(parents=True, exist_ok=True)
    (run_dir / "07_ablations" / "quality.json").write_text(
        json.dumps({"splits": {"test": {"summary": summary}}}))


def test_beating_a_baseline_needs_intervals_apart(tmp_path):
    # the committed quality_cpu.json's FIDs of MoGeFlow and the categorical prior: lower mean,
    # overlapping intervals, which is no win
    _write_ablations(tmp_path, {"MoGeFlow nearest": (0.975, 0.003, 0.736, 0.032),
                                "categorical prior": (0.962, 0.003, 0.752, 0.020),
                                "RVQ + flow": (0.960, 0.004, 0.900, 0.020)})
    claims = {c.claim: c for c in summarise_run(tmp_path, "tiny", []).claims}
    masked = claims["MoGeFlow beats the categorical (masked) prior on R@3 and FID "
                    "(95% intervals apart)"]
    rvq = claims["MoGeFlow beats the generic RVQ + flow on R@3 and FID (95% intervals apart)"]
    assert masked.reproduced is False and rvq.reproduced is True
    assert masked.measured == ("0.975 ± 0.003 / 0.736 ± 0.032 against 0.962 ± 0.003 / "
                               "0.752 ± 0.020 (this run)")


def test_an_empty_run_folder_gives_a_summary_of_what_is_missing(tmp_path):
    summary = summarise_run(tmp_path, "tiny", [])
    text = summary.to_markdown()
    assert summary.headline == [] and summary.samples == [] and summary.claims == []
    for needed in ("00_data/data.json is missing", "06_evaluation/protocol.json is missing",
                   "02_geometry_diagnostics/geometry_test.json is missing",
                   "07_ablations/quality.json is missing",
                   "no animation in 05_skeleton_visualization/"):
        assert sum(needed in m for m in summary.missing) >= 1, needed
        assert needed in text
    assert "not part of this run" in text and "No headline numbers" in text


def test_an_unreadable_artifact_is_named(tmp_path):
    (tmp_path / "06_evaluation").mkdir()
    (tmp_path / "06_evaluation" / "protocol.json").write_text('{"summary": ')
    (tmp_path / "02_geometry_diagnostics").mkdir()
    (tmp_path / "02_geometry_diagnostics" / "geometry_test.json").write_text('{"rows": []}')
    summary = summarise_run(tmp_path, "tiny", [])
    assert any(m.startswith("headline: 06_evaluation/protocol.json could not be read (")
               for m in summary.missing)
    assert "geometry verdict: 02_geometry_diagnostics's artifacts lack what the summary " \
           "reads (KeyError: 'alignment')" in summary.missing


def test_the_run_line_and_dataset_line_come_from_the_folder(tmp_path):
    split = {"clips": 10, "samples": 9, "frames": 900, "captions": 27, "skipped_clips": 2,
             "skipped_samples": 1}
    data = {"name": "builtin-tiny-0", "source": "builtin", "clips": 20, "hours": 0.25,
            "captions": 54, "splits": {"train": split, "test": {**split, "skipped_clips": 0,
                                                              "skipped_samples": 0}}}
    (tmp_path / "00_data").mkdir()
    (tmp_path / "00_data" / "data.json").write_text(json.dumps(data))
    (tmp_path / "01_tokenizer_freezing").mkdir()
    (tmp_path / "01_tokenizer_freezing" / "skipped_clips.json").write_text(json.dumps(
        [{"item": f"{i:06d}", "reason": "shorter than the 64-frame window"} for i in range(7)]))
    (tmp_path / "01_tokenizer_freezing" / ".chain_stamp.json").write_text(json.dumps(
        {"stamp": "x", "seconds": 61.4}))
    notebooks = [NotebookRun("00_data", "ran", 4.2, str(tmp_path / "00_data" / "x.ipynb")),
                 NotebookRun("01_tokenizer_freezing", "reused", 0.0, "")]
    summary = summarise_run(tmp_path, "tiny", notebooks)
    assert summary.dataset == (
        "builtin-tiny-0 (builtin), 20 clips, 0.25 h, 54 captions; clips per split: train 10, "
        "test 10; 3 clips or samples left out (every one in 00_data/skipped.json); the "
        "tokenizer did not train on 7 clips shorter than its window "
        "(01_tokenizer_freezing/skipped_clips.json)")
    assert summary.timings == [("00_data", "ran", 4.2), ("01_tokenizer_freezing", "reused", 61.4)]
    assert ("**Ran:** 2 notebooks, 4 s (0.1 min) in this run (1 reused, 61 s when they ran): "
            "00_data ran 4 s, 01_tokenizer_freezing reused 61 s.") in summary.to_markdown()


def test_readme_quotes_the_demo_row_the_report_checks():
    readme = " ".join((ROOT / "README.md").read_text().split())
    measured = json.loads((ROOT / "bench" / "results" / "demo_run.json").read_text())
    r3, fid = (measured["rows"]["MoGeFlow"][m][1] for m in ("R@3", "FID"))
    row = (f"MoGeFlow R@3 {README_DEMO['R@3']} ± {r3:.3f}, FID {README_DEMO['FID']} ± "
           f"{fid:.3f}, attribute accuracy {README_DEMO['attribute accuracy']}")
    assert row in readme


# --- the summary of the tiny chain -------------------------------------------------------------

@pytest.mark.notebooks
def test_report_headline_equals_the_json_artifacts(tiny_chain):
    write_report(tiny_chain)
    run_dir = Path(tiny_chain.run_dir)
    page = (run_dir / "report.html").read_text()
    head, *rows = _tables(page)[0]
    assert head == ["row", "R@3", "FID", "attribute accuracy", "yaw travel / real",
                    "jerk / real"]
    protocol = json.loads((run_dir / "06_evaluation" / "protocol.json").read_text())["summary"]
    attributes = json.loads((run_dir / "06_evaluation" / "attributes.json").read_text())
    names = {"MoGeFlow": "MoGeFlow", "real motion": "real motion",
             "PartVQ reconstruction (tokenizer floor)": "tokenizer reconstruction"}
    assert [r[0] for r in rows] == list(names)
    for label, *cells in rows:
        key = names[label]
        assert cells[:2] == [_pm(protocol[key]["R@3"]), _pm(protocol[key]["FID"])]
        assert cells[2].startswith(f"{attributes[key]['overall']:.3f} ± ")
        checks = sum(attributes[key]["checks_per_attribute"].values())
        assert cells[2].endswith(f"({checks} checks)")
        if key == "real motion":
            assert cells[3:] == ["1 (reference)", "1 (reference)"]
        else:
            assert cells[3:] == [_pm(protocol[key]["yaw_travel_ratio"]),
                                 _pm(protocol[key]["jerk_ratio"])]
    geometry = json.loads((run_dir / "02_geometry_diagnostics" / "geometry_test.json")
                          .read_text())
    assert f"mean Spearman ρ {geometry['mean_rho']:.3f} against " \
           f"{geometry['mean_shuffled_rho']:.3f}" in page
    claims = page.split("Did not reproduce</h2>")[1].split("Appendix")[0]
    assert (f"R@3 at or above real motion's: stated 0.835 against real 0.797 (Table 1); "
            f"measured {_pm(protocol['MoGeFlow']['R@3'])} against real "
            f"{_pm(protocol['real motion']['R@3'])}") in claims


@pytest.mark.notebooks
def test_report_embeds_samples_above_a_collapsed_appendix(tiny_chain):
    write_report(tiny_chain)
    run_dir = Path(tiny_chain.run_dir)
    page = (run_dir / "report.html").read_text()
    summary, appendix = page.split("Appendix: every table and figure, per notebook")
    assert "<details>" not in summary
    assert appendix.count("<details>") == len(tiny_chain.notebooks)
    for name in ("00_data", "06_evaluation"):
        assert f"<details><summary><b>{name}</b>" in appendix
    assert "<td>splits.train.skipped_samples</td>" in appendix  # the raw rows moved here
    gifs = re.findall(r'<img src="([^"]+\.gif)"', summary)
    assert "05_skeleton_visualization/samples_0.gif" in gifs
    for gif in gifs:
        assert (run_dir / gif).read_bytes()[:4] == b"GIF8"
    videos = re.findall(r'<video src="([^"]+\.mp4)"', summary)
    assert videos and all((run_dir / v).stat().st_size > 0 for v in videos)
    timings = summary.split("Ran:")[1].split("</p>")[0]
    for nb in tiny_chain.notebooks:
        assert f"{nb.name} ran {nb.seconds:.0f} s" in timings


@pytest.mark.notebooks
def test_a_run_stopped_after_04_names_what_is_missing(tiny_chain, tmp_path):
    kept = ("00_data", "01_tokenizer_freezing", "02_geometry_diagnostics", "03_flow_training",
            "04_sampling")
    source = Path(tiny_chain.run_dir)
    for name in kept:
        shutil.copytree(source / name, tmp_path / name,
                        ignore=shutil.ignore_patterns("*.pt", "*.safetensors", "*.npz"))
    notebooks = [replace(nb, executed=str(tmp_path / nb.name / f"{nb.name}.ipynb"))
                 for nb in tiny_chain.notebooks if nb.name in kept]
    notebooks.append(NotebookRun("05_skeleton_visualization", "failed", 3.0,
                                 str(tmp_path / "05_skeleton_visualization" / "x.ipynb"),
                                 "notebook 05_skeleton_visualization failed in cell 4: boom"))
    report = write_report(ChainResult("tiny", str(tmp_path), notebooks)).read_text()
    missing = report.split("## Missing")[1].split("## Appendix")[0]
    assert "05_skeleton_visualization failed: notebook 05_skeleton_visualization failed in " \
           "cell 4: boom" in missing
    assert "headline: 06_evaluation/protocol.json is missing; 06_evaluation not part of this " \
           "run" in missing
    assert "no animation in 05_skeleton_visualization/ (05_skeleton_visualization failed)" \
           in missing
    assert "07_ablations/quality.json is missing" in missing
    assert "No headline numbers" in report and "**Geometry:** The codebook geometry" in report
    assert (tmp_path / "report.html").exists()


# --- the console --------------------------------------------------------------------------------

def _warning_text(message: str, category=UserWarning, module=None, line=None) -> str:
    """A warning exactly as a kernel writes it to stderr (with the source line under it)."""
    import mogeflow.data.windows as windows

    path = module or windows.__file__
    lineno = line or next(i for i, text in enumerate(Path(path).read_text().splitlines(), 1)
                          if "report.warn(" in text)
    return warnings.formatwarning(message, category, path, lineno)


def _executed(path: Path, *stderr: str) -> Path:
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("x = 1", outputs=[
        nbformat.v4.new_output("stream", name="stderr", text=text) for text in stderr])]
    path.parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, path)
    return path


def test_console_prints_each_warning_once_and_shortens_id_lists(tmp_path):
    ids = [f"{i:06d}" for i in range(60)]
    long = _warning_text("skipped 60 clips in windows of split 'train':\n"
                         f"  60 x shorter than the 64-frame window: {', '.join(ids)}",
                         DataWarning)
    same = _warning_text("The given NumPy array is not writable")
    bar = ("built-in corpus:  50%|█████     | 1/2 [00:01<00:01]\r"
           "built-in corpus: 100%|██████████| 2/2 [00:02<00:00]\n")
    first = _executed(tmp_path / "00_data" / "00_data.ipynb", bar, long, same)
    second = _executed(tmp_path / "01_tok" / "01_tok.ipynb", same, "plain stderr line\n")
    lines: list[str] = []
    console = ChainConsole(tmp_path, 2, lines.append)
    console.notebook_done(1, "00_data", "ran", 1.25, first)
    console.notebook_done(2, "01_tok", "ran", 2.5, second)
    console.close()
    assert lines[0].startswith("[1/2] 00_data") and lines[0].endswith("ran         1.2 s")
    text = "\n".join(lines)
    assert text.count("The given NumPy array is not writable") == 1
    assert "%|" not in text and "report.warn(" not in text  # bars and source lines dropped
    assert "000000, 000001, 000002, 000003, 000004, ... (55 more)" in text
    assert re.fullmatch(r"    DataWarning \(mogeflow/data/windows\.py:\d+\): skipped 60 clips "
                        r"in windows of split 'train':", lines[1])
    assert lines[2].startswith("        60 x shorter than the 64-frame window: 000000, ")
    assert "000059" not in text
    assert lines[-3:-1] == ["[2/2] 01_tok                     ran         2.5 s",
                            "    stderr: plain stderr line"]
    assert lines[-1].startswith("3 distinct warning(s), each shown once; recurring: "
                                "UserWarning in 2 notebooks (full text in ")
    full = (tmp_path / WARNINGS_FILE).read_text()
    assert ", ".join(ids) in full and "raised by: 00_data, 01_tok" in full


def test_parse_warnings_keeps_multiline_messages_whole():
    text = _warning_text("first line\n  second line", DataWarning)
    parsed = parse_warnings(text + text)
    assert [(w.category, w.message) for w in parsed] == [
        ("DataWarning", "first line\n  second line")] * 2
    cell = "/tmp/ipykernel_4711/1234.py:2: UserWarning: from a cell\n  warnings.warn('x')\n"
    parsed = parse_warnings(cell + "printed after it\n")
    assert [(w.category, w.message) for w in parsed] == [("UserWarning", "from a cell"),
                                                         ("stderr", "printed after it")]
    assert shorten("\n".join(f"line {i}" for i in range(9)), max_lines=4).endswith(
        "line 3\n... (5 more lines)")


def test_kernel_log_lines_leave_out_the_shutdown_noise_of_a_finished_notebook(tmp_path):
    log = tmp_path / "k.log"
    # the second line is what CI's kernel logged once at exit (libzmq's abort)
    log.write_text("[IPKernelApp] ERROR | KeyboardInterrupt caught in kernel.\n"
                   "Assertion failed: pfd.revents & POLLIN (src/signaler.cpp:238)\n"
                   "vtkEGLRenderWindow: no EGL device found\n")
    assert [(w.category, w.message) for w in kernel_log_lines(log)] == [
        ("kernel", "vtkEGLRenderWindow: no EGL device found")]
    assert len(kernel_log_lines(log, finished=False)) == 3
    assert kernel_log_lines(tmp_path / "absent.log") == []
    lines: list[str] = []
    console = ChainConsole(tmp_path, 2, log=lines.append)
    console.notebook_done(1, "00_data", "ran", 1.0, kernel_log=log)
    console.notebook_done(2, "01_tok", "failed", 1.0, kernel_log=log)
    assert [ln for ln in lines if "pfd.revents" in ln] == [
        "    kernel: Assertion failed: pfd.revents & POLLIN (src/signaler.cpp:238)"]
    assert console.warnings[("kernel", "vtkEGLRenderWindow: no EGL device found")].notebooks == [
        "00_data", "01_tok"]


def test_the_chain_console_has_one_line_per_notebook_and_no_kernel_noise(tmp_path, capfd):
    import zmq

    nb = nbformat.v4.new_notebook(metadata={"kernelspec": {
        "name": "python3", "display_name": "Python 3", "language": "python"}})
    params = nbformat.v4.new_code_cell("\n".join(f"{k} = None" for k in (
        "dataset", "size", "seed", "out_dir", "preset", "kind", "steps", "pretrained")))
    params.metadata["tags"] = ["parameters"]
    nb.cells = [params, nbformat.v4.new_code_cell(
        "import os, warnings\nwarnings.warn('the same warning in every notebook')\n"
        "os.write(2, b'written to the kernel process stderr\\n')")]
    nbdir = tmp_path / "nbs"
    nbdir.mkdir()
    chain = ("00_data", "01_tokenizer_freezing")
    for name in chain:
        nbformat.write(nb, nbdir / f"{name}.ipynb")
    lines: list[str] = []
    run_chain(replace(PRESETS["tiny"], notebooks=chain), tmp_path / "run", notebook_dir=nbdir,
              progress=False, log=lines.append)
    assert [ln.split()[:3] for ln in lines if ln.startswith("[")] == [
        ["[1/2]", "00_data", "ran"], ["[2/2]", "01_tokenizer_freezing", "ran"]]
    assert sum("the same warning in every notebook" in ln for ln in lines) == 1
    assert lines.count("    kernel: written to the kernel process stderr") == 1
    assert lines[-1].startswith("2 distinct warning(s), each shown once; recurring: "
                                "kernel in 2 notebooks; UserWarning in 2 notebooks")
    for name in chain:
        log = (tmp_path / "run" / "kernel_logs" / f"{name}.log").read_text()
        assert "written to the kernel process stderr" in log
    captured = capfd.readouterr()
    assert "written to the kernel process stderr" not in captured.err
    if zmq.has("curve"):
        assert "without encryption" not in captured.err
    assert "Executing" not in captured.err
