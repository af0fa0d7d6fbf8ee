"""bench/recipe_table.py: the paired FID difference of rows scored on the same draws."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.recipe_table import RESULTS, paired_fid  # noqa: E402


def test_the_paired_difference_is_taken_repeat_by_repeat():
    per_repeat = json.loads((RESULTS / "flow_recipe_6000_temporal4_dropout.json").read_text())[
        "table"]["per_repeat"]
    paired = paired_fid(per_repeat, "endpoint_code_ce s=2")
    assert "endpoint_code_ce s=2" not in paired
    base = np.array(per_repeat["endpoint_code_ce s=2"]["FID"])
    ours = np.array(per_repeat["dropout0.1 s=2"]["FID"])
    mean, half = paired["dropout0.1 s=2"]
    assert mean == (ours - base).mean() and mean < 0
    # narrower than either row's own interval: the draws' shared noise cancels
    own = 1.96 * ours.std(ddof=1) / np.sqrt(len(ours))
    assert 0 < half < own
    # repeats that do not line up (another scoring run) give no paired value
    shorter = {**per_repeat, "dropout0.1 s=2": {"FID": list(ours[:5])}}
    assert "dropout0.1 s=2" not in paired_fid(shorter, "endpoint_code_ce s=2")
    assert paired_fid(per_repeat, "no such row") == {}


def test_dropout_at_3000_pairs_the_rows_without_dropout_with_the_dropout_run():
    """The section joins two result files; it may pair them only because they share the
    protocol's draws, and the pairing must be the repeat-by-repeat difference of the rows."""
    from bench.recipe_table import dropout_at_3000

    (section,) = dropout_at_3000()
    both = json.loads((RESULTS / "flow_recipe_3000_temporal4_dropout_both.json").read_text())
    quality = json.loads((RESULTS / "quality_cpu_masked_no_dropout.json").read_text())[
        "splits"]["test"]
    assert both["table"]["protocol"]["repeat_seeds"] == quality["protocol"]["repeat_seeds"]
    # the same draws give the same real-motion row in both files (to float noise: the two
    # were scored on different machines)
    assert np.allclose(both["table"]["per_repeat"]["real motion"]["FID"],
                       quality["per_repeat"]["real motion"]["FID"], rtol=1e-5)
    base = np.array(both["table"]["per_repeat"]["categorical_dropout0.1 s=2"]["FID"])
    flow = np.array(quality["per_repeat"]["MoGeFlow nearest"]["FID"])
    mean, half = section["paired_fid"]["MoGeFlow (no dropout)"]
    assert np.isclose(mean, (flow - base).mean()) and mean + half < 0
    assert section["rows"]["categorical (no dropout)"]["FID"][0] == \
        quality["summary"]["categorical prior"]["FID"]["mean"]


def test_the_headline_categorical_prior_is_the_one_with_its_tuned_dropout():
    """quality_cpu trains the categorical prior through `MaskedTrainConfig.matching` at its
    tuned dropout, MoGeFlow without: its row is the dropout run's row, repeat by repeat (the
    same cached prior on the same draws), and not the row it had without dropout."""
    from mogeflow.baselines.masked import TUNED_DROPOUT

    quality = json.loads((RESULTS / "quality_cpu_no_clip_position.json").read_text())
    assert quality["budget"]["masked"]["model"]["dropout"] == TUNED_DROPOUT["cpu"]
    assert quality["budget"]["flow"]["field_config"]["dropout"] == 0.0
    both = json.loads((RESULTS / "flow_recipe_3000_temporal4_dropout_both.json").read_text())
    ours = quality["splits"]["test"]["per_repeat"]["categorical prior"]["FID"]
    assert ours == both["table"]["per_repeat"]["categorical_dropout0.1 s=2"]["FID"]
    before = json.loads((RESULTS / "quality_cpu_masked_no_dropout.json").read_text())
    assert ours != before["splits"]["test"]["per_repeat"]["categorical prior"]["FID"]


def test_the_10000_step_comparison_reuses_the_priors_of_its_partvq_only_run():
    """quality_cpu_temporal4_10000 adds the ResidualVQ rows to the PartVQ-only run on the same
    10000-step PartVQ: its PartVQ rows must be that run's repeat by repeat (the same cached
    priors on the same draws), and the recipe table must judge them against its own
    categorical row."""
    from bench.recipe_table import sections

    full = json.loads((RESULTS / "quality_cpu_temporal4_10000.json").read_text())
    alone = json.loads((RESULTS / "quality_cpu_partvq_only_temporal4_10000.json").read_text())
    assert full["artifacts"]["partvq"] == alone["artifacts"]["partvq"]
    assert full["artifacts"]["masked"] == alone["artifacts"]["masked"]
    assert "rvq" in full["artifacts"] and "rvq" not in alone["artifacts"]
    ours, theirs = (r["splits"]["test"]["per_repeat"] for r in (full, alone))
    for row in theirs:
        assert ours[row]["FID"] == theirs[row]["FID"], row
    (section,) = [s for s in sections() if s["source"] == "quality_cpu_temporal4_10000.json"]
    flow = np.array(ours["MoGeFlow nearest"]["FID"])
    categorical = np.array(ours["categorical prior"]["FID"])
    mean, half = section["paired_fid"]["MoGeFlow nearest"]
    assert np.isclose(mean, (flow - categorical).mean()) and half > 0
    assert "RVQ + flow" in section["paired_fid"]


def test_the_16000_step_residualvq_run_keeps_the_partvq_rows_of_the_10000_step_one():
    """quality_cpu_temporal4_10000_rvq16000 swaps only the ResidualVQ: the PartVQ, its priors
    and the draws are quality_cpu_temporal4_10000's, so its PartVQ rows must be that run's,
    repeat by repeat (to scoring's float noise), and its RVQ rows another tokenizer's."""
    from bench.recipe_table import sections

    new = json.loads((RESULTS / "quality_cpu_temporal4_10000_rvq16000.json").read_text())
    old = json.loads((RESULTS / "quality_cpu_temporal4_10000.json").read_text())
    for key in ("partvq", "masked", "flow_partvq", "evaluator"):
        assert new["artifacts"][key] == old["artifacts"][key], key
    assert new["artifacts"]["rvq"]["fingerprint"] != old["artifacts"]["rvq"]["fingerprint"]
    assert new["artifacts"]["rvq"]["parameters"] == old["artifacts"]["rvq"]["parameters"]
    ours, theirs = (r["splits"]["test"]["per_repeat"] for r in (new, old))
    for row in ("PartVQ reconstruction", "MoGeFlow nearest", "categorical prior"):
        assert np.allclose(ours[row]["FID"], theirs[row]["FID"], rtol=1e-3), row
    assert not np.allclose(ours["RVQ + flow"]["FID"], theirs["RVQ + flow"]["FID"], rtol=1e-2)
    (section,) = [s for s in sections()
                  if s["source"] == "quality_cpu_temporal4_10000_rvq16000.json"]
    rvq = np.array(ours["RVQ + flow"]["FID"])
    categorical = np.array(ours["categorical prior"]["FID"])
    assert np.isclose(section["paired_fid"]["RVQ + flow"][0], (rvq - categorical).mean())


def assert_scored_on_the_same_draws(recipe: dict, quality: dict) -> dict:
    """A flow_recipe result and a quality result on one tokenizer, evaluator and set of draws:
    the same floors, repeat by repeat (to the float noise of scoring at 2 torch threads against
    1). Returns the quality result's test split."""
    test = quality["splits"]["test"]
    assert recipe["tokenizer_fingerprint"] == quality["artifacts"]["partvq"]["fingerprint"]
    assert recipe["evaluator_fingerprint"] == quality["artifacts"]["evaluator"]
    assert recipe["table"]["protocol"]["repeat_seeds"] == test["protocol"]["repeat_seeds"]
    assert np.allclose(recipe["table"]["per_repeat"]["tokenizer reconstruction"]["FID"],
                       test["per_repeat"]["PartVQ reconstruction"]["FID"], rtol=1e-3)
    return test


def test_the_6000_step_runs_on_the_10000_step_partvq_pair_with_its_3000_step_priors():
    """flow_recipe_6000_temporal4_10000_dropout and quality_cpu_temporal4_10000 score on the
    same tokenizer, evaluator and draws: the section may pair them, and does so repeat by
    repeat against the 3000-step MoGeFlow."""
    from bench.recipe_table import dropout_at_6000_on_the_10000_step_partvq

    (section,) = dropout_at_6000_on_the_10000_step_partvq()
    recipe = json.loads((RESULTS / "flow_recipe_6000_temporal4_10000_dropout.json").read_text())
    quality = json.loads((RESULTS / "quality_cpu_temporal4_10000.json").read_text())
    test = assert_scored_on_the_same_draws(recipe, quality)
    base = np.array(test["per_repeat"]["MoGeFlow nearest"]["FID"])
    for row in ("endpoint_code_ce s=2", "dropout0.1 s=2", "categorical 3000"):
        ours = np.array((recipe["table"]["per_repeat"].get(row)
                         or test["per_repeat"]["categorical prior"])["FID"])
        assert np.isclose(section["paired_fid"][row][0], (ours - base).mean()), row


def test_the_clip_position_priors_pair_with_the_headline_rows_without_it():
    """flow_recipe_3000_clip_position scores both priors with clip_position on the headline's
    tokenizer, evaluator and draws: the floors agree repeat by repeat, and the section pairs
    each row against the headline MoGeFlow without it."""
    from bench.recipe_table import clip_position_at_3000

    (section,) = clip_position_at_3000()
    recipe = json.loads((RESULTS / "flow_recipe_3000_clip_position.json").read_text())
    quality = json.loads((RESULTS / "quality_cpu_no_clip_position.json").read_text())
    test = assert_scored_on_the_same_draws(recipe, quality)
    assert recipe["levers"] == {"clip_position": {"field": {"clip_position": True}}}
    base = np.array(test["per_repeat"]["MoGeFlow nearest"]["FID"])
    for row in ("clip_position s=2", "categorical_clip_position s=2"):
        ours = np.array(recipe["table"]["per_repeat"][row]["FID"])
        assert np.isclose(section["paired_fid"][row][0], (ours - base).mean()), row
    categorical = np.array(test["per_repeat"]["categorical prior"]["FID"])
    assert np.isclose(section["paired_fid"]["categorical"][0], (categorical - base).mean())


def test_the_clip_position_guidance_run_draws_the_first_repeats_of_the_10_repeat_one():
    """The README pairs the s = 1.5 / 3 rows with the s = 2 rows of the 10-repeat run on its
    first 5 repeats: that holds only if those are the same draws and the same priors."""
    short = json.loads((RESULTS / "flow_recipe_3000_clip_position_guidance.json").read_text())
    full = json.loads((RESULTS / "flow_recipe_3000_clip_position.json").read_text())
    seeds = short["table"]["protocol"]["repeat_seeds"]
    assert len(seeds) == 5 and full["table"]["protocol"]["repeat_seeds"][:5] == seeds
    assert short["levers"] == full["levers"] and short["parameters"] == full["parameters"]
    floors = (r["table"]["per_repeat"]["tokenizer reconstruction"]["FID"] for r in (short, full))
    ours, theirs = floors
    assert np.allclose(ours, theirs[:5], rtol=1e-6)


def test_the_clip_position_headline_is_the_cpu_preset_on_the_old_headlines_draws():
    """quality_cpu trains every prior with the cpu preset that reads clip positions, on the
    tokenizer, evaluator and draws of quality_cpu_no_clip_position (the recipe without them):
    the README pairs the two tables repeat by repeat."""
    from mogeflow.baselines.masked import MaskedTrainConfig
    from mogeflow.configs import config_from_dict
    from mogeflow.flow.train import FlowTrainConfig

    now = json.loads((RESULTS / "quality_cpu.json").read_text())
    before = json.loads((RESULTS / "quality_cpu_no_clip_position.json").read_text())
    # read as a loader reads them: settings added since (clip_length) take their defaults
    flow = FlowTrainConfig.for_preset("cpu")
    assert config_from_dict(FlowTrainConfig, now["budget"]["flow"]) == flow
    assert config_from_dict(MaskedTrainConfig, now["budget"]["masked"]) == \
        MaskedTrainConfig.matching(flow)
    assert "clip_position" not in before["budget"]["flow"]["field_config"]
    ours, theirs = now["splits"]["test"], before["splits"]["test"]
    assert ours["protocol"]["repeat_seeds"] == theirs["protocol"]["repeat_seeds"]
    assert now["artifacts"]["partvq"] == before["artifacts"]["partvq"]
    assert now["artifacts"]["evaluator"] == before["artifacts"]["evaluator"]
    assert ours["per_repeat"]["PartVQ reconstruction"]["FID"] == pytest.approx(
        theirs["per_repeat"]["PartVQ reconstruction"]["FID"], rel=1e-3)


@pytest.mark.parametrize("seed", [1, 2])
def test_the_clip_position_priors_of_other_seeds_score_on_the_headline_draws(seed):
    """flow_recipe_3000_clip_position_seed<N> trains both priors from seed N and scores them on
    the headline's draws (quality_cpu), so the seeds pair repeat by repeat."""
    other = json.loads((RESULTS / f"flow_recipe_3000_clip_position_seed{seed}.json").read_text())
    headline = json.loads((RESULTS / "quality_cpu.json").read_text())
    assert other["seed"] == seed and other["levers"] == {"clip_position": {"field": {
        "clip_position": True}}}
    assert_scored_on_the_same_draws(other, headline)


def test_the_seed1_priors_pair_with_the_headlines_repeat_by_repeat():
    from bench.recipe_table import clip_position_across_seeds

    seed1 = json.loads((RESULTS / "flow_recipe_3000_clip_position_seed1.json").read_text())
    test = json.loads((RESULTS / "quality_cpu.json").read_text())["splits"]["test"]
    (section,) = clip_position_across_seeds()
    base = np.array(test["per_repeat"]["MoGeFlow nearest"]["FID"])
    ours = np.array(seed1["table"]["per_repeat"]["clip_position s=2"]["FID"])
    assert np.isclose(section["paired_fid"]["clip_position s=2"][0], (ours - base).mean())


def test_the_clip_length_priors_pair_with_the_headline_s_positions_only_rows():
    """flow_recipe_3000_clip_length trains both priors with the clip's length on top of the
    cpu preset (seed 0) and scores them on the headline's draws; its section pairs each row
    against the categorical prior with the length."""
    from bench.recipe_table import clip_length_at_3000

    record = json.loads((RESULTS / "flow_recipe_3000_clip_length.json").read_text())
    headline = json.loads((RESULTS / "quality_cpu.json").read_text())
    assert record["seed"] == 0 and record["levers"] == {"clip_length": {"field": {
        "clip_length": True}}}
    assert_scored_on_the_same_draws(record, headline)
    (section,) = clip_length_at_3000()
    base = np.array(record["table"]["per_repeat"]["categorical_clip_length s=2"]["FID"])
    test = headline["splits"]["test"]
    positions_only = np.array(test["per_repeat"]["categorical prior"]["FID"])
    assert np.isclose(section["paired_fid"]["categorical (positions only)"][0],
                      (positions_only - base).mean())


def test_the_flow_only_levers_pair_with_the_headline_s_cpu_preset_prior():
    """flow_recipe_3000_flow_levers trains three flow-only levers of the cpu preset (seed 0)
    and scores them on the headline's draws; its section pairs each against the headline's
    MoGeFlow (the cpu preset itself)."""
    from bench.recipe_table import flow_levers_at_3000

    record = json.loads((RESULTS / "flow_recipe_3000_flow_levers.json").read_text())
    headline = json.loads((RESULTS / "quality_cpu.json").read_text())
    assert record["seed"] == 0 and set(record["levers"]) == {
        "cpu_logit_normal", "code_ce3", "code_ce_geometric"}
    assert record["levers"]["code_ce_geometric"] == {"code_ce_smoothing": 0.03}
    test = assert_scored_on_the_same_draws(record, headline)
    (section,) = flow_levers_at_3000()
    base = np.array(test["per_repeat"]["MoGeFlow nearest"]["FID"])
    ours = np.array(record["table"]["per_repeat"]["code_ce_geometric s=2"]["FID"])
    assert np.isclose(section["paired_fid"]["code_ce_geometric s=2"][0], (ours - base).mean())


def test_the_seed1_clip_length_priors_score_on_the_headline_draws():
    record = json.loads((RESULTS / "flow_recipe_3000_clip_length_seed1.json").read_text())
    headline = json.loads((RESULTS / "quality_cpu.json").read_text())
    assert record["seed"] == 1 and record["levers"] == {"clip_length": {"field": {
        "clip_length": True}}}
    assert_scored_on_the_same_draws(record, headline)


def test_the_geometry_controls_pair_the_shuffled_prior_with_its_real_codebook_twin():
    from bench.recipe_table import geometry_controls

    sections = {s["source"]: s for s in geometry_controls()}
    assert {"geometry_control.json", "geometry_control_seed1.json",
            "geometry_control_linear_head.json"} <= set(sections)
    for source, section in sections.items():
        per_repeat = json.loads((RESULTS / source).read_text())["table"]["per_repeat"]
        d = (np.array(per_repeat["MoGeFlow, shuffled codebook"]["FID"])
             - np.array(per_repeat["MoGeFlow"]["FID"]))
        assert section["paired_fid"]["MoGeFlow, shuffled codebook"][0] == pytest.approx(d.mean())
    assert "lever linear_head" in sections["geometry_control_linear_head.json"]["name"]
    assert "the headline's recipe" in sections["geometry_control.json"]["name"]
