"""Geometry diagnostics end to end on a tokenizer trained briefly on the built-in tiny corpus."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mogeflow.diagnostics.report import diagnose, encode_samples, interfaces_of


@pytest.fixture(scope="module")
def report(tiny_tokenizer, builtin_tiny):
    return diagnose(tiny_tokenizer, builtin_tiny, "test", n_min=3, n_perm=50, n_boot=50,
                    n_replacements=40, seed=0, progress=False)


def test_tables_have_one_row_per_group_and_respect_n_min(report, tiny_tokenizer):
    assert [r.group for r in report.alignment.rows] == tiny_tokenizer.group_names
    for row, proto in zip(report.alignment.rows, report.prototypes, strict=True):
        assert row.codebook_size == tiny_tokenizer.num_codes
        assert row.supported == len(proto.supported) <= tiny_tokenizer.num_codes
        assert (proto.counts[proto.supported] >= 3).all()
        assert (np.delete(proto.counts, proto.supported) < 3).all()
    assert [r.replacement for r in report.replacement.rows] == [
        "nearest", "middle", "farthest", "random"]
    assert all(r.n == 40 for r in report.replacement.rows)


def test_replacement_code_distances_are_ordered(report):
    rows = {r.replacement: r for r in report.replacement.rows}
    assert rows["nearest"].code_distance < rows["middle"].code_distance \
        < rows["farthest"].code_distance


def test_occurrences_match_the_encoded_codes(tiny_tokenizer, builtin_tiny, report):
    samples = builtin_tiny.split("test")
    _, codes = encode_samples(tiny_tokenizer, samples, progress=False)
    assert [len(c) for c in codes] == [s.length // 4 for s in samples]
    counts0 = np.bincount(np.concatenate([c[:, 0] for c in codes]),
                          minlength=tiny_tokenizer.num_codes)
    np.testing.assert_array_equal(report.prototypes[0].counts, counts0)
    assert len(interfaces_of(tiny_tokenizer)) == tiny_tokenizer.num_groups


def test_identical_seeds_give_identical_results(report, tiny_tokenizer, builtin_tiny):
    again = diagnose(tiny_tokenizer, builtin_tiny, "test", n_min=3, n_perm=50, n_boot=50,
                     n_replacements=40, seed=0, progress=False)
    assert json.dumps(again.to_dict(), default=float) == json.dumps(report.to_dict(),
                                                                     default=float)


def test_save_writes_tables_and_figures(report, tmp_path):
    written = report.save(tmp_path)
    assert {p.name for p in written} == {"geometry.json", "geometry.md", "geometry_scatter.png",
                                         "geometry_replacement.png"}
    data = json.loads((tmp_path / "geometry.json").read_text())
    assert data["untrained_alignment"]["rows"] and "replacement_monotone" in data
    assert "| group | supported / K |" in (tmp_path / "geometry.md").read_text()
