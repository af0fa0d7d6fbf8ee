"""The comparison's table, figure, presets and timers (the full run is the notebook chain's)."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from mogeflow.baselines.comparison import (  # noqa: E402
    TimedGenerator,
    budget_pairs,
    comparison_table,
    get_preset,
    timed_reconstruction,
    with_run_rows,
)
from mogeflow.baselines.plots import comparison_figure  # noqa: E402
from mogeflow.eval.protocol import Reconstruction  # noqa: E402


def _iv(mean, half=0.01):
    return {"mean": mean, "half_width": half}


def _result():
    base = {m: _iv(0.5) for m in ("R@1", "R@2", "R@3", "FID", "MM-Dist", "Diversity")}
    return {"preset": {"name": "tiny"},
            "splits": {"test": {
                "summary": {"real motion": {**base, "jitter": _iv(0.6)},
                            "categorical prior": {**base, "R@3": _iv(0.25, 0.125),
                                                  "MultiModality": _iv(1.5),
                                                  "yaw_travel_ratio": _iv(2.5), "jitter": _iv(9.0),
                                                  "jerk_ratio": _iv(1.25)}},
                "attributes": {"real motion": _iv(1.0, 0.0), "categorical prior": _iv(0.75)},
                "ms_per_motion": {"categorical prior": 12.34}, "notes": []}}}


def test_table_has_the_issue_columns_and_rows():
    lines = comparison_table(_result()).splitlines()
    assert lines[0] == ("| row | R@1 | R@2 | R@3 | FID | MM-Dist | Diversity | MModality | "
                        "yaw travel / real | jitter deg/s | jerk / real | attribute acc. | "
                        "ms/motion |")
    assert lines[2].startswith("| real motion |") and lines[2].endswith(
        "| - | 0.600 ± 0.010 | - | 1.000 ± 0.000 | - |")
    cells = [c.strip() for c in lines[3].split("|")[1:-1]]
    assert cells[0] == "categorical prior" and cells[3] == "0.250 ± 0.125"
    assert cells[7] == "1.500 ± 0.010" and cells[8:11] == ["2.500 ± 0.010", "9.000 ± 0.010",
                                                            "1.250 ± 0.010"]
    assert cells[11] == "0.750 ± 0.010" and cells[12] == "12.3"


def test_figure_has_one_panel_per_metric_with_error_bars():
    fig = comparison_figure(_result())
    assert len(fig.axes) == 4
    bars = fig.axes[0].patches
    assert [round(b.get_height(), 3) for b in bars] == [0.5, 0.25]


def test_presets_and_chain_aliases():
    assert get_preset("bench") is get_preset("cpu")
    assert get_preset("tiny").size == "tiny"
    with pytest.raises(ValueError, match="unknown comparison preset"):
        get_preset("huge")


def test_timers_count_motions_and_keep_reconstructions_recognisable(tiny_tokenizer):
    timed = TimedGenerator(lambda c, n, s: [np.zeros((int(k), 263), np.float32) for k in n])
    timed(["a", "b"], np.array([40, 44]), 0)
    assert timed.motions == 2 and timed.ms_per_motion >= 0
    rec, timer = timed_reconstruction(tiny_tokenizer)
    assert isinstance(rec, Reconstruction)
    motions = [np.random.default_rng(0).normal(size=(43, 263)).astype(np.float32)]
    out = rec(["walk"], np.array([43]), 0, motions=motions)
    assert out[0].shape == (40, 263) and timer.motions == 1


def test_a_given_evaluator_of_another_corpus_is_refused_before_any_prior_trains(
        builtin_tiny, tiny_tokenizer, tmp_path):
    """The shipped evaluator was trained on the small corpus: scoring the tiny one with it
    would give numbers comparable to nothing, so the comparison stops before training."""
    from mogeflow.baselines.comparison import run_comparison
    from mogeflow.fingerprint import FingerprintMismatch
    from mogeflow.pretrained import EVALUATOR, pretrained_folder

    tok_dir = tiny_tokenizer.save(tmp_path / "tokenizer")
    work = tmp_path / "work"
    with pytest.raises(FingerprintMismatch, match="dataset"):
        run_comparison("tiny", dataset=builtin_tiny, work_dir=work,
                       tokenizer_dirs={"partvq": tok_dir}, include_rvq=False,
                       evaluator_dir=pretrained_folder("builtin") / EVALUATOR, progress=False)
    assert not work.exists() or not any(p.name.startswith(("flow-", "masked-"))
                                        for p in work.iterdir())


def test_a_runs_rows_join_a_committed_comparison_only_through_the_same_evaluator(tmp_path):
    results = Path(__file__).resolve().parents[1] / "bench" / "results"
    committed = json.loads((results / "quality_cpu.json").read_text())
    # a saved protocol scored through the same evaluator file on the same corpus
    protocol = json.loads((results / "training_steps_temporal4.json").read_text())["table"]
    evaluation = tmp_path / "06_evaluation"
    combined, note = with_run_rows(committed, evaluation)
    assert combined is committed and "protocol.json does not exist" in note
    evaluation.mkdir()
    (evaluation / "protocol.json").write_text(json.dumps(protocol))
    combined, note = with_run_rows(committed, evaluation)
    rows = list(combined["splits"]["test"]["summary"])
    assert rows[:len(committed["splits"]["test"]["summary"])] == list(
        committed["splits"]["test"]["summary"])
    assert rows[-3:] == ["MoGeFlow 6000 (this run)", "categorical 6000 (this run)",
                         "tokenizer reconstruction (this run)"]
    assert combined["splits"]["test"]["summary"]["MoGeFlow 6000 (this run)"] == \
        protocol["summary"]["MoGeFlow 6000"]
    assert "over 10 repeats against the comparison's 10" in note
    assert "| MoGeFlow 6000 (this run) | 0.867 ± 0.008 |" in comparison_table(combined)
    protocol["protocol"]["evaluator"]["fingerprint"] = "f" * 64
    (evaluation / "protocol.json").write_text(json.dumps(protocol))
    combined, note = with_run_rows(committed, evaluation)
    assert combined is committed
    assert note.startswith("This run's rows are not shown: it was scored by evaluator "
                           "ffffffffffff on corpus 5e646dcf53af, the comparison by 5a3ffc50e256")


def test_the_budget_pairs_show_each_priors_own_lr_and_dropout():
    results = Path(__file__).resolve().parents[1] / "bench" / "results"
    now = budget_pairs(json.loads((results / "quality_cpu.json").read_text()))
    assert now["steps"] == (3000, 3000) and now["batch_size"] == (64, 64)
    assert now["lr"] == (2e-3, 1e-3) and now["dropout"] == (0.0, 0.1)
    # written before the categorical prior had its own dropout: no resolved body, no dropout
    before = json.loads((results / "quality_cpu_masked_no_dropout.json").read_text())
    assert before["budget"]["masked"]["model"] is None
    assert budget_pairs(before)["dropout"] == (0.0, 0.0)
