"""Geometry diagnostics: exact answers on constructed codebooks, and the protocol's rules."""

from __future__ import annotations

import numpy as np
import pytest

from mogeflow.diagnostics.geometry import (
    CodeInterface,
    alignment_table,
    code_prototypes,
    metric_alignment,
    off_lattice,
    ranked_neighbours,
    replacement_codes,
)


def test_prototypes_equal_to_embeddings_align_perfectly_and_shuffle_to_zero():
    codebook = np.random.default_rng(0).normal(size=(60, 16))
    rho, (lo, hi), shuffled = metric_alignment(codebook, codebook.copy(), n_perm=300,
                                               n_boot=200, seed=0)
    assert rho == pytest.approx(1.0)
    assert hi == pytest.approx(1.0) and lo > 0.99
    assert abs(shuffled.mean()) < 0.05 and shuffled.std() < 0.1


def test_monotone_transform_keeps_rho_and_noise_lowers_it():
    rng = np.random.default_rng(1)
    codebook = rng.normal(size=(40, 8))
    scaled, _, _ = metric_alignment(codebook, 3.0 * codebook + 1.0, n_perm=10, n_boot=10)
    noisy, _, _ = metric_alignment(codebook, codebook + rng.normal(0, 1.0, codebook.shape),
                                   n_perm=10, n_boot=10)
    # Pair distances share codes, so an unrelated rho spreads like 1/sqrt(codes), not pairs.
    unrelated, _, _ = metric_alignment(rng.normal(size=(120, 8)), rng.normal(size=(120, 8)),
                                       n_perm=10, n_boot=10)
    assert scaled == pytest.approx(1.0)
    assert 0.2 < noisy < 0.95
    assert abs(unrelated) < 0.15


def _clips(rng, n_clips=30, codebook_size=8, d_feat=6):
    """Clips whose features in each 4-frame window are a code's signature plus noise."""
    signatures = rng.normal(size=(codebook_size, d_feat))
    features, codes = [], []
    for _ in range(n_clips):
        steps = int(rng.integers(5, 12))
        z = rng.integers(0, codebook_size - 1, size=(steps, 2))  # last code never used
        x = np.repeat(signatures[z[:, 0]], 4, axis=0) + rng.normal(0, 0.01, (steps * 4, d_feat))
        x = x[: steps * 4 - int(rng.integers(0, 4))]  # a partial last window
        features.append(x)
        codes.append(z)
    return features, codes, signatures


def test_prototypes_count_only_windows_inside_the_clip_and_respect_n_min():
    rng = np.random.default_rng(2)
    features, codes, signatures = _clips(rng)
    iface = CodeInterface("g0", column=0, codebook=rng.normal(size=(8, 4)), dims=np.arange(6))
    proto = code_prototypes(features, codes, iface, n_min=1)
    expected = np.zeros(8, int)
    for x, z in zip(features, codes, strict=True):
        inside = len(x) // 4
        expected += np.bincount(z[:inside, 0], minlength=8)
    np.testing.assert_array_equal(proto.counts, expected)
    assert 7 not in proto.supported
    np.testing.assert_allclose(proto.prototypes, signatures[proto.supported], atol=0.01)
    high = code_prototypes(features, codes, iface, n_min=int(np.sort(expected)[4]))
    assert (proto.counts[high.supported] >= high.n_min).all()
    assert len(high.supported) < len(proto.supported)
    window = code_prototypes(features, codes, iface, n_min=1, pool="window")
    assert window.prototypes.shape == (len(proto.supported), 24)


def test_alignment_table_shape_and_determinism():
    rng = np.random.default_rng(3)
    features, codes, signatures = _clips(rng, n_clips=60)
    interfaces = [CodeInterface("aligned", 0, signatures + 0.0, np.arange(6)),
                  CodeInterface("random", 1, rng.normal(size=(8, 6)), np.arange(6))]
    a = alignment_table(features, codes, interfaces, n_min=5, n_perm=50, n_boot=50, seed=7)
    b = alignment_table(features, codes, interfaces, n_min=5, n_perm=50, n_boot=50, seed=7)
    assert a.to_dict() == b.to_dict()
    assert [r.group for r in a.rows] == ["aligned", "random"]
    assert a.rows[0].rho > 0.95
    assert a.rows[0].n_pairs == a.rows[0].supported * (a.rows[0].supported - 1) // 2
    assert "| aligned |" in a.to_markdown()


def test_replacement_ranks_are_ordered_by_construction():
    rng = np.random.default_rng(4)
    codebook = rng.normal(size=(128, 32))
    for code in range(0, 128, 17):
        swaps = replacement_codes(codebook, code, rng)
        dist = {k: np.linalg.norm(codebook[v] - codebook[code]) for k, v in swaps.items()}
        assert dist["nearest"] < dist["middle"] < dist["farthest"]
        assert code not in swaps.values()
        ranked = ranked_neighbours(codebook, code)
        assert len(ranked) == 127 and swaps["nearest"] == ranked[0]


def test_off_lattice_is_zero_on_codes_and_relative_to_spacing():
    rng = np.random.default_rng(5)
    books = [rng.normal(size=(16, 4)) for _ in range(2)]
    codes = rng.integers(0, 16, (3, 5, 2))
    on = np.stack([books[p][codes[..., p]] for p in range(2)], axis=2)
    rows = off_lattice(on, books, ["a", "b"])
    assert all(r.distance_median < 1e-6 and r.on_lattice_fraction == 1.0 for r in rows)
    off = off_lattice(on + 10.0, books, ["a", "b"])
    assert all(r.relative_median > 1 and r.on_lattice_fraction == 0.0 for r in off)


def test_bad_inputs():
    iface = CodeInterface("g", 0, np.zeros((4, 2)), np.arange(2))
    with pytest.raises(ValueError, match="pool must be"):
        code_prototypes([np.zeros((8, 2))], [np.zeros((2, 1), int)], iface, pool="max")
    with pytest.raises(ValueError, match="2 feature clips but 1 code"):
        code_prototypes([np.zeros((8, 2))] * 2, [np.zeros((2, 1), int)], iface)
    with pytest.raises(ValueError, match="5 codebook entries but 4 prototypes"):
        metric_alignment(np.zeros((5, 2)), np.zeros((4, 2)))
