"""bench/training_steps.py: bad arguments stop before any work; one prior's step axis is
reported without a verdict against the other."""

import re
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.training_steps import main, markdown, steps_figure  # noqa: E402


def test_bad_steps_stop_before_any_work(monkeypatch):
    import mogeflow.data

    def no_loading(*args, **kwargs):
        raise AssertionError("the corpus was loaded before the arguments were checked")

    monkeypatch.setattr(mogeflow.data, "load_dataset", no_loading)
    with pytest.raises(SystemExit, match=re.escape("--steps must be positive, got [1500, 0]")):
        main(["--steps", "1500", "0"])


def _cell(mean, half_width):
    return {"mean": mean, "half_width": half_width}


def _summary(priors):
    summary = {"real motion": {"R@3": _cell(0.957, 0.003), "FID": _cell(0.03, 0.003)},
               "tokenizer reconstruction": {"R@3": _cell(0.960, 0.003),
                                            "FID": _cell(0.166, 0.009)}}
    for prior, fids in priors.items():
        for steps, fid in zip((3000, 6000), fids, strict=True):
            summary[f"{prior} {steps}"] = {"R@3": _cell(0.98, 0.003), "FID": _cell(fid, 0.01)}
    return summary


CURVES = {f"{p} {s}": [(250, 1.0), (500, 0.8)] for p in ("MoGeFlow", "categorical")
          for s in (3000, 6000)}


def test_one_prior_is_reported_without_a_verdict_against_the_other():
    summary = _summary({"MoGeFlow": (0.365, 0.30)})
    text = markdown(summary, [3000, 6000], CURVES, "# header", "steps", ["MoGeFlow"])
    assert "| MoGeFlow 6000 |" in text and "categorical" not in text
    assert "MoGeFlow only: no verdict against the other prior." in text
    # FID over the reconstruction's: 0.30 / 0.166
    assert "| 1.81 |" in text
    assert len(steps_figure(summary, [3000, 6000], CURVES, ["MoGeFlow"]).axes) == 3


def test_both_priors_get_a_verdict_per_step_count():
    summary = _summary({"MoGeFlow": (0.365, 0.30), "categorical": (0.533, 0.31)})
    text = markdown(summary, [3000, 6000], CURVES, "# header", "steps",
                    ["MoGeFlow", "categorical"])
    assert "- 3000 steps: MoGeFlow" in text and "MoGeFlow lower, intervals apart" in text
    assert "- 6000 steps: MoGeFlow" in text and "level (intervals overlap)" in text
    assert len(steps_figure(summary, [3000, 6000], CURVES,
                            ["MoGeFlow", "categorical"]).axes) == 4
