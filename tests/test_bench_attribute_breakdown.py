"""bench/attribute_breakdown.py: per-attribute cells, paired differences over the same checks,
the refusal of rows that do not reproduce their quality result, and bad arguments."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.attribute_breakdown import (  # noqa: E402
    check_against_quality,
    main,
    numeric_errors,
    paired_difference,
    per_attribute,
)


def checks(oks: dict[str, list[bool]]) -> dict[tuple, bool]:
    """(clip, segment, attribute) -> ok, one clip per entry of each attribute's list."""
    return {(f"clip{i:03d}", 0, a): ok for a, v in oks.items() for i, ok in enumerate(v)}


def test_per_attribute_gives_each_attribute_its_binomial_cell():
    cells = per_attribute(checks({"kick_side": [True, True, False, True],
                                  "speed_class": [False, True]}))
    assert list(cells) == ["kick_side", "speed_class"]
    assert cells["kick_side"]["mean"] == 0.75 and cells["kick_side"]["checks"] == 4
    assert cells["kick_side"]["half_width"] == pytest.approx(1.96 * np.sqrt(0.75 * 0.25 / 4))
    assert cells["speed_class"] == {"mean": 0.5, "half_width": pytest.approx(1.96 * np.sqrt(0.125)),
                                    "checks": 2}


def test_the_paired_difference_counts_only_checks_where_the_rows_disagree():
    a = checks({"turn_direction": [True, True, False, True, True, True]})
    b = checks({"turn_direction": [True, False, False, False, True, True]})
    d = paired_difference(a, b)
    # two checks pass in a only: mean 2/6, sd of (0, 1, 0, 1, 0, 0)
    x = np.array([0, 1, 0, 1, 0, 0], float)
    expected = 1.96 * x.std(ddof=1) / np.sqrt(6)
    assert d["turn_direction"]["mean"] == pytest.approx(1 / 3)
    assert d["turn_direction"]["half_width"] == pytest.approx(expected)
    assert d["overall"] == d["turn_direction"]
    assert paired_difference(a, a)["overall"] == {"mean": 0.0, "half_width": 0.0, "checks": 6}


def test_numeric_errors_say_how_far_and_which_way_a_row_misses():
    from mogeflow.eval.attributes import AttributeCheck

    made = [AttributeCheck("a", 0, "travel distance", 4.0, 2.0, False),
            AttributeCheck("b", 0, "travel distance", 2.0, 1.8, True),
            AttributeCheck("c", 0, "travel distance", 1.0, 1.5, True),
            AttributeCheck("a", 1, "punch repetitions", 3, 1, False),
            AttributeCheck("b", 1, "speed class", "quickly", "normally", False),
            AttributeCheck("c", 1, "kick foot", "left", "left", True)]
    errors = numeric_errors(made)
    assert list(errors) == ["punch repetitions", "travel distance"]  # strings are not numbers
    assert errors["travel distance"] == {"checks": 3, "median_ratio": pytest.approx(0.9),
                                         "ratio_quartiles": pytest.approx([0.7, 1.2]),
                                         "mean_difference": pytest.approx(-1.7 / 3),
                                         "short_share": pytest.approx(2 / 3)}
    assert errors["punch repetitions"]["median_ratio"] == pytest.approx(1 / 3)


def test_rows_that_checked_different_clips_are_not_paired():
    a = checks({"jump_count": [True, True]})
    b = {**checks({"jump_count": [True]}), ("clip009", 0, "jump_count"): True}
    with pytest.raises(ValueError, match="2 of 3 are in one row only"):
        paired_difference(a, b)


def test_a_row_that_does_not_reproduce_the_quality_result_is_refused():
    cells = {"MoGeFlow nearest": {"mean": 0.8318903318903319}, "real motion": {"mean": 0.998}}
    check_against_quality({"MoGeFlow nearest": 0.8318903318903319, "real motion": 0.998}, cells)
    with pytest.raises(SystemExit, match="MoGeFlow nearest: 0.8326 here, 0.8319 in the result"):
        check_against_quality({"MoGeFlow nearest": 0.8326, "real motion": 0.998}, cells)


def test_bad_arguments_are_refused_before_anything_is_loaded(tmp_path, capsys):
    missing = tmp_path / "quality_cpu.json"
    with pytest.raises(SystemExit) as stop:
        main(["--quality", str(missing)])
    assert stop.value.code == 2
    assert f"--quality {missing}: no such file" in capsys.readouterr().err
    quality = tmp_path / "quality.json"
    quality.write_text("{}")
    for item, says in ((str(tmp_path), "expected NAME=PRIOR_DIR"),
                       (f"wide={tmp_path}", "has no config.json (not a prior folder)")):
        with pytest.raises(SystemExit) as stop:
            main(["--quality", str(quality), "--prior", item])
        assert stop.value.code == 2
        assert says in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        main(["--quality", str(quality), "--categorical", str(tmp_path)])
    assert stop.value.code == 2
    assert f"--categorical {str(tmp_path)!r}: expected NAME=PRIOR_DIR" in capsys.readouterr().err
    prior = tmp_path / "prior"
    prior.mkdir()
    (prior / "config.json").write_text("{}")
    with pytest.raises(SystemExit) as stop:
        main(["--quality", str(quality), "--prior", f"pos={prior}", "--categorical",
              f"pos={prior}"])
    assert stop.value.code == 2
    assert "--prior and --categorical both name pos" in capsys.readouterr().err


@pytest.mark.parametrize("name,quality", [
    ("attribute_breakdown", "quality_cpu_no_clip_position"),
    ("attribute_breakdown_temporal4_10000", "quality_cpu_temporal4_10000"),
    ("attribute_breakdown_clip_position", "quality_cpu_no_clip_position"),
    ("attribute_breakdown_headline", "quality_cpu"),
    ("attribute_breakdown_clip_length", "quality_cpu")])
def test_the_committed_breakdown_adds_up_to_its_quality_result(name, quality):
    import json

    from bench.common import RESULTS

    result = json.loads((RESULTS / f"{name}.json").read_text())
    cells = json.loads((RESULTS / f"{quality}.json").read_text())["splits"]["test"]["attributes"]
    assert result["quality"].endswith(f"{quality}.json")
    assert set(result["rows"]) - set(cells) == set(result["extra_priors"])
    for row, r in result["rows"].items():
        if row in cells:
            assert r["overall"]["mean"] == pytest.approx(cells[row]["mean"], abs=1e-12)
        assert sum(c["checks"] for c in r["per_attribute"].values()) == r["checks"] == \
            cells["real motion"]["checks"]
        passed = sum(c["mean"] * c["checks"] for c in r["per_attribute"].values())
        assert passed == pytest.approx(r["overall"]["mean"] * r["checks"])
    for pair, d in result["paired"].items():
        a, b = pair.split(" - ")
        assert d["overall"]["mean"] == pytest.approx(
            result["rows"][a]["overall"]["mean"] - result["rows"][b]["overall"]["mean"])
