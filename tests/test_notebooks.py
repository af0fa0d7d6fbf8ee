"""The notebooks: committed clean, thin, and runnable as one papermill chain (preset tiny).

The chain test runs last (see conftest.py): it executes every notebook once, in order, with
the tiny preset, through the same `run_chain` that `mogeflow run` and `make demo` use.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import nbformat
import pytest

from mogeflow.pipeline_runner import (
    NOTEBOOK_DIR,
    NOTEBOOKS,
    PRESETS,
    NotebookFailed,
    notebook_parameters,
    run_chain,
)

MAX_CODE_LINES = 15


def _notebooks():
    return [NOTEBOOK_DIR / f"{name}.ipynb" for name in NOTEBOOKS]


def test_every_chain_notebook_exists():
    missing = [p.name for p in _notebooks() if not p.exists()]
    assert not missing, f"chain notebooks missing: {missing}"


@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.stem)
def test_notebook_is_clean_and_thin(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    spec = nb.metadata.get("kernelspec", {})
    assert spec.get("name") == "python3" and spec.get("language") == "python", spec
    code = [c for c in nb.cells if c.cell_type == "code"]
    tagged = [c for c in code if "parameters" in c.metadata.get("tags", [])]
    assert len(tagged) == 1, "exactly one cell must be tagged 'parameters'"
    for i, cell in enumerate(code):
        assert not cell.get("outputs") and cell.get("execution_count") is None, \
            f"code cell {i} is committed with outputs; clear them"
        lines = [ln for ln in cell.source.splitlines() if ln.strip() and
                 not ln.strip().startswith("#")]
        assert len(lines) <= MAX_CODE_LINES, \
            f"code cell {i} has {len(lines)} lines: move the logic into the library"
        assert not any(ln.lstrip().startswith(("def ", "class ")) for ln in lines), \
            f"code cell {i} defines functions or classes: they belong in mogeflow/"
    assert any(c.cell_type == "markdown" for c in nb.cells), "explain the steps in markdown"


@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.stem)
def test_papermill_reads_every_parameter(path):
    """papermill skips a parameter line it cannot parse (e.g. a comment holding a second '=')
    and logs it at every run; the chain could not pass that parameter."""
    import ast

    import papermill

    nb = nbformat.read(path, as_version=4)
    cell = next(c for c in nb.cells if "parameters" in c.metadata.get("tags", []))
    assigned = {target.id for node in ast.parse(cell.source).body
                if isinstance(node, ast.Assign) for target in node.targets}
    assert set(papermill.inspect_notebook(str(path))) == assigned


def test_failing_cell_stops_the_chain_with_its_name(tmp_path):
    nb = nbformat.v4.new_notebook(metadata={"kernelspec": {
        "name": "python3", "display_name": "Python 3", "language": "python"}})
    declared = notebook_parameters(PRESETS["tiny"], tmp_path / "run")["00_data"]
    params = nbformat.v4.new_code_cell("\n".join(f"{key} = None" for key in declared))
    params.metadata["tags"] = ["parameters"]
    nb.cells = [params, nbformat.v4.new_code_cell("x = 1"),
                nbformat.v4.new_code_cell("raise RuntimeError('broken on purpose')")]
    nbdir = tmp_path / "nbs"
    nbdir.mkdir()
    for name in ("00_data", "01_tokenizer_freezing"):
        nbformat.write(nb, nbdir / f"{name}.ipynb")
    preset = replace(PRESETS["tiny"], notebooks=("00_data", "01_tokenizer_freezing"))
    with pytest.raises(NotebookFailed, match=r"00_data failed in cell 3.*RuntimeError: broken"):
        run_chain(preset, tmp_path / "run", notebook_dir=nbdir, progress=False,
                  log=lambda _: None)
    assert (tmp_path / "run" / "00_data" / "00_data.ipynb").exists()
    assert not (tmp_path / "run" / "01_tokenizer_freezing").exists()
    assert "broken on purpose" in (tmp_path / "run" / "report.md").read_text()


@pytest.mark.notebooks
def test_tiny_chain_runs_every_notebook(tiny_chain):
    assert tiny_chain.ok
    assert [n.name for n in tiny_chain.notebooks] == list(NOTEBOOKS)
    for run in tiny_chain.notebooks:
        executed = nbformat.read(run.executed, as_version=4)
        errors = [o for c in executed.cells if c.cell_type == "code"
                  for o in c.get("outputs", []) if o.get("output_type") == "error"]
        assert not errors, f"{run.name}: {errors}"
    report = Path(tiny_chain.report).read_text()
    assert all(f"<details><summary><b>{name}</b>" in report for name in NOTEBOOKS)


@pytest.mark.notebooks
def test_tiny_chain_reuses_up_to_date_notebooks(tiny_chain):
    again = run_chain("tiny", tiny_chain.run_dir, progress=False, log=lambda _: None)
    assert {n.status for n in again.notebooks} == {"reused"}
    chain = json.loads((Path(tiny_chain.run_dir) / "chain.json").read_text())
    assert chain["preset"] == "tiny"


@pytest.mark.notebooks
def test_editing_notebook_builds_the_interactive_tabs(tiny_chain, tmp_path):
    import papermill

    params = notebook_parameters(PRESETS["tiny"], Path(tiny_chain.run_dir))["08_editing"]
    out = tmp_path / "08_interactive.ipynb"
    papermill.execute_notebook(str(NOTEBOOK_DIR / "08_editing.ipynb"), str(out),
                               parameters={**params, "out_dir": str(tmp_path / "08"),
                                           "interactive": True},
                               kernel_name="python3", progress_bar=False,
                               cwd=str(NOTEBOOK_DIR.parent))
    last = nbformat.read(out, as_version=4).cells[-1]
    views = [o for o in last.outputs if "application/vnd.jupyter.widget-view+json"
             in o.get("data", {})]
    assert len(views) == 1, last.outputs


@pytest.mark.notebooks
def test_flow_notebook_trains_the_clip_position_and_length_field_when_asked(tiny_chain, tmp_path):
    import papermill

    from mogeflow.flow.prior import load_prior
    from mogeflow.tokenizer.frozen import FrozenTokenizer

    params = notebook_parameters(PRESETS["tiny"], Path(tiny_chain.run_dir))["03_flow_training"]
    out = tmp_path / "03"
    papermill.execute_notebook(str(NOTEBOOK_DIR / "03_flow_training.ipynb"),
                               str(tmp_path / "03.ipynb"),
                               parameters={**params, "out_dir": str(out), "steps": 4,
                                           "clip_position": True, "clip_length": True},
                               kernel_name="python3", progress_bar=False,
                               cwd=str(NOTEBOOK_DIR.parent))
    summary = json.loads((out / "flow.json").read_text())
    assert summary["clip_position"] is True and summary["clip_length"] is True
    tokenizer = FrozenTokenizer.load(params["tokenizer_dir"])
    prior, _, _ = load_prior(out / "prior", tokenizer_fingerprint=tokenizer.fingerprint)
    assert prior.field.config.clip_position and hasattr(prior.field, "clip_position")
    assert prior.field.config.clip_length and hasattr(prior.field, "clip_length")


@pytest.mark.notebooks
def test_ablation_priors_open_as_pipelines(tiny_chain):
    from mogeflow.pipeline import MoGeFlowPipeline

    result = json.loads((Path(tiny_chain.run_dir) / "07_ablations" / "quality.json").read_text())
    for key in ("flow_partvq", "flow_rvq"):
        pipe = MoGeFlowPipeline.from_pretrained(result["artifacts"][key])
        motion, = pipe(["a person walks forward"], [40], steps=2, seed=0)
        assert motion.joints.shape == (40, 22, 3)


@pytest.mark.notebooks
def test_the_partvq_only_comparison_reuses_the_chains_artifacts(tiny_chain):
    from mogeflow.baselines.comparison import run_comparison
    from mogeflow.data import load_dataset

    params = notebook_parameters(PRESETS["tiny"], Path(tiny_chain.run_dir))["07_ablations"]
    work = Path(params["out_dir"]) / "work"
    folders = sorted(p.name for p in work.iterdir())
    dataset = load_dataset(params["dataset"], size=params["size"], seed=params["seed"],
                           progress=False)
    result = run_comparison(params["preset"], dataset=dataset, work_dir=work,
                            tokenizer_dirs={"partvq": params["tokenizer_dir"]},
                            include_rvq=False, progress=False)
    assert sorted(p.name for p in work.iterdir()) == folders  # nothing trained again
    rows = set(result["splits"]["test"]["summary"])
    assert not any("RVQ" in row or "rvq" in row for row in rows), rows
    assert len(rows) == 5 and "flow_rvq" not in result["artifacts"]


def test_a_new_artifact_format_invalidates_the_chain_stamp(monkeypatch):
    """A run folder written in an older artifact format is rerun, not reused."""
    from mogeflow import pipeline_runner
    from mogeflow.flow import prior

    notebook = Path(__file__).parents[1] / "notebooks" / "03_flow_training.ipynb"
    before = pipeline_runner._stamp(notebook, {"steps": 30}, ["abc"])
    assert pipeline_runner._stamp(notebook, {"steps": 30}, ["abc"]) == before
    monkeypatch.setattr(prior, "PRIOR_FORMAT", "mogeflow-prior-999")
    assert pipeline_runner._stamp(notebook, {"steps": 30}, ["abc"]) != before


@pytest.mark.notebooks
def test_the_demo_shows_the_committed_comparison_and_the_report_judges_it(tmp_path):
    """`make demo`'s 07 displays the committed benchmark its preset names (nothing trained),
    says so, and the run report judges the paper's two comparative claims on those rows."""
    import papermill

    from mogeflow.eval.protocol import Interval
    from mogeflow.run_report import summarise_run

    params = notebook_parameters(PRESETS["demo"], tmp_path)["07_ablations"]
    committed = Path(params["results_path"])
    assert committed == NOTEBOOK_DIR.parent / PRESETS["demo"].ablation_results
    # this run's 06: a protocol scored through the committed run's evaluator on its corpus
    evaluation = Path(params["evaluation_dir"])
    assert evaluation == tmp_path / "06_evaluation"
    evaluation.mkdir(parents=True)
    protocol = json.loads((committed.parent / "training_steps_temporal4.json").read_text())
    (evaluation / "protocol.json").write_text(json.dumps(protocol["table"]))
    out = Path(params["out_dir"])
    out.mkdir(parents=True)
    executed = out / "07_ablations.ipynb"
    papermill.execute_notebook(str(NOTEBOOK_DIR / "07_ablations.ipynb"), str(executed),
                               parameters=params, kernel_name="python3", progress_bar=False,
                               cwd=str(NOTEBOOK_DIR.parent))
    shown = "\n".join(str(o) for c in nbformat.read(executed, as_version=4).cells
                      for o in c.get("outputs", []))
    assert f"These rows are read from `{committed}`" in shown
    assert "Rows marked (this run) (MoGeFlow 6000, categorical 6000, tokenizer reconstruction)" \
        in shown
    assert not (out / "quality.json").exists() and not (out / "work").exists()
    summary = json.loads(committed.read_text())["splits"]["test"]["summary"]
    table = (out / "quality.md").read_text()
    assert all(f"| {row} |" in table for row in summary), table
    assert "| MoGeFlow 6000 (this run) |" in table

    def apart(low_row, high_row, metric):
        low, high = summary[low_row][metric], summary[high_row][metric]
        return low["mean"] + low["half_width"] < high["mean"] - high["half_width"]

    claims = {c.claim: c for c in summarise_run(tmp_path, "demo", []).claims}
    flow = {m: Interval(summary["MoGeFlow nearest"][m]["mean"],
                        summary["MoGeFlow nearest"][m]["half_width"]) for m in ("R@3", "FID")}
    for rival, label in (("categorical prior", "the categorical (masked) prior"),
                         ("RVQ + flow", "the generic RVQ + flow")):
        claim = claims[f"MoGeFlow beats {label} on R@3 and FID (95% intervals apart)"]
        assert claim.measured.startswith(f"{flow['R@3']} / {flow['FID']} against")
        assert claim.measured.endswith(f"(the committed benchmark {committed}, not this run)")
        assert claim.reproduced == (apart(rival, "MoGeFlow nearest", "R@3")
                                    and apart("MoGeFlow nearest", rival, "FID"))
