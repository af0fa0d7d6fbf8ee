"""bench/training_spread.py: MoGeFlow - categorical over independent trainings of the headline
pair, read from the committed results."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.training_spread import RESULTS, summarize, trainings  # noqa: E402


def test_each_training_is_paired_within_its_result_and_the_interval_is_over_trainings():
    runs = trainings()
    assert {r["result"] for r in runs} >= {"quality_cpu", "flow_recipe_3000_clip_position",
                                           "flow_recipe_3000_clip_position_seed1",
                                           "flow_recipe_3000_clip_position_seed2"}
    s = summarize(runs)
    seed1 = json.loads((RESULTS / "flow_recipe_3000_clip_position_seed1.json").read_text())[
        "table"]["per_repeat"]
    d = (np.array(seed1["clip_position s=2"]["FID"])
         - np.array(seed1["categorical_clip_position s=2"]["FID"]))
    (row,) = [r for r in s["trainings"] if r["result"].endswith("_seed1")]
    assert row["paired"][0] == pytest.approx(d.mean()) and row["MoGeFlow_lower_in"] == (d < 0).sum()
    means = np.array([r["paired"][0] for r in s["trainings"]])
    spread = s["MoGeFlow_minus_categorical"]
    assert spread["mean"] == pytest.approx(means.mean())
    assert spread["half_width"] == pytest.approx(
        stats.t.ppf(0.975, len(means) - 1) * means.std(ddof=1) / np.sqrt(len(means)))
    categorical = np.mean([r["categorical_FID"] for r in s["trainings"]])
    rel = s["relative_to_categorical"]
    assert rel["low"] == pytest.approx((spread["mean"] - spread["half_width"]) / categorical)
    assert rel["low"] < rel["mean"] < rel["high"]
    assert s["paper_relative_gap"] == pytest.approx(1 - 0.081 / 0.083)
    z = stats.norm.ppf(0.975) + stats.norm.ppf(0.8)
    assert s["R@3_above_real"]["mean"] == pytest.approx(np.mean(
        [r["MoGeFlow_R@3"] - r["real_R@3"] for r in s["trainings"]]))
    assert s["trainings_needed"] == int(np.ceil((z * spread["sd"] / s["paper_gap_here"]) ** 2))
    low, high = spread["sd_interval"]
    df = len(means) - 1
    assert low < spread["sd"] < high
    assert high == pytest.approx(spread["sd"] * np.sqrt(df / stats.chi2.ppf(0.025, df)))


def test_results_of_other_draws_are_refused():
    runs = trainings()
    runs[-1] = {**runs[-1], "repeat_seeds": [1, 2, 3]}
    with pytest.raises(SystemExit, match="different samples"):
        summarize(runs)


def test_a_single_training_has_no_spread_and_is_refused():
    with pytest.raises(SystemExit, match="needs at least 2"):
        summarize(trainings()[:1])


def test_another_step_count_reads_only_its_own_trainings():
    runs = trainings(6000)
    assert [r["result"] for r in runs] == ["flow_recipe_6000_clip_position",
                                           "flow_recipe_6000_clip_position_seed1"]
    assert not {r["result"] for r in runs} & {r["result"] for r in trainings()}
    # two trainings that happen to agree leave their spread almost unknown
    low, high = summarize(runs)["MoGeFlow_minus_categorical"]["sd_interval"]
    assert high / low > 30
