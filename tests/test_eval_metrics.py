"""Exact answers for the standard metrics: constructed embeddings, scipy and closed forms."""

import numpy as np
import pytest
import scipy.linalg
import torch

from mogeflow.eval import metrics


def test_sqrtm_psd_matches_scipy_on_random_covariances():
    rng = np.random.default_rng(0)
    for dim in (3, 16, 64):
        x = rng.normal(size=(4 * dim, dim))
        cov = np.cov(x, rowvar=False)
        ref = scipy.linalg.sqrtm(cov).real
        np.testing.assert_allclose(metrics.sqrtm_psd(cov), ref, atol=1e-8)


def test_fid_matches_scipy_formula_on_random_gaussians():
    rng = np.random.default_rng(1)
    dim = 32
    a = rng.normal(size=(500, dim)) @ rng.normal(size=(dim, dim))
    b = rng.normal(size=(400, dim)) @ rng.normal(size=(dim, dim)) + 0.5
    mu1, c1 = a.mean(0), np.cov(a, rowvar=False)
    mu2, c2 = b.mean(0), np.cov(b, rowvar=False)
    ref = ((mu1 - mu2) ** 2).sum() + np.trace(c1 + c2 - 2 * scipy.linalg.sqrtm(c1 @ c2).real)
    assert metrics.fid(a, b) == pytest.approx(ref, rel=1e-7)


def test_fid_closed_form_for_diagonal_covariances():
    mu1, mu2 = np.array([0.0, 1.0, 2.0, -1.0]), np.array([1.0, 1.0, 0.0, 0.5])
    v1, v2 = np.array([1.0, 4.0, 0.25, 9.0]), np.array([4.0, 1.0, 1.0, 0.01])
    expected = ((mu1 - mu2) ** 2).sum() + ((np.sqrt(v1) - np.sqrt(v2)) ** 2).sum()
    got = metrics.frechet_distance(mu1, np.diag(v1), mu2, np.diag(v2))
    assert got == pytest.approx(expected, rel=1e-12)


def test_fid_of_identical_sets_is_zero_and_of_shifted_set_is_shift_squared():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(300, 8))
    assert metrics.fid(x, x) == pytest.approx(0.0, abs=1e-8)
    assert metrics.fid(x, x + 3.0) == pytest.approx(8 * 9.0, rel=1e-9)


def test_fid_singular_covariance_stays_finite():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(10, 64))  # rank 9 covariance in 64 dims
    value = metrics.fid(x, rng.normal(size=(10, 64)))
    assert np.isfinite(value) and value > 0


def test_r_precision_known_answers():
    # Texts on a line, 10 apart. Batch 0: every motion sits on its text. Batch 1: motion i
    # sits on text i+1, so for text i the previous motion (distance 0) is strictly closer than
    # its own (distance 10), except for the batch's first text, whose predecessor is in batch 0.
    t = np.zeros((64, 2))
    t[:, 0] = np.arange(64) * 10.0
    m = t.copy()
    m[32:, 0] += 10.0
    scores = metrics.retrieval_scores(t, m)
    assert scores.num_batches == 2 and scores.batch_size == 32
    assert scores.top_k[0] == pytest.approx((32 + 1) / 64)
    assert scores.top_k[1] == pytest.approx(1.0)
    assert scores.top_k[2] == pytest.approx(1.0)
    assert scores.mm_dist == pytest.approx((0 * 32 + 10.0 * 32) / 64)


def test_r_precision_random_embeddings_near_chance_and_drops_partial_batch():
    rng = np.random.default_rng(4)
    t, m = rng.normal(size=(32 * 60 + 5, 16)), rng.normal(size=(32 * 60 + 5, 16))
    scores = metrics.retrieval_scores(t, m)
    assert scores.num_batches == 60
    assert scores.top_k[2] == pytest.approx(3 / 32, abs=0.03)
    with pytest.raises(ValueError, match="full batch of 32"):
        metrics.retrieval_scores(t[:31], m[:31])


def test_retrieval_accepts_torch_and_rejects_bad_shapes():
    t = torch.eye(32)
    assert metrics.r_precision(t, t) == (1.0, 1.0, 1.0)
    assert metrics.mm_dist(t, t) == 0.0
    with pytest.raises(ValueError, match="must match"):
        metrics.retrieval_scores(t, t[:, :5])
    with pytest.raises(ValueError, match="NaN"):
        metrics.retrieval_scores(t * float("nan"), t)


def test_diversity_on_known_set_and_seeded():
    # Points at the corners of a unit square scaled by 2: pair distances are 0, 2 or 2*sqrt(2).
    x = np.repeat(np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0], [2.0, 2.0]]), 100, axis=0)
    d1 = metrics.diversity(x, seed=0)
    assert d1 == metrics.diversity(x, seed=0)
    assert d1 != metrics.diversity(x, seed=1)
    # Expected pair distance of two independent uniform corners: (4*0 + 8*2 + 4*2.83)/16.
    assert d1 == pytest.approx((8 * 2 + 4 * 2 * np.sqrt(2)) / 16, abs=0.15)
    same = np.ones((400, 3))
    assert metrics.diversity(same, seed=0) == 0.0
    with pytest.raises(ValueError, match="at least 300"):
        metrics.diversity(x[:299], seed=0)


def test_multimodality_on_known_set():
    # Prompt p's 30 samples lie on a circle of radius p: any two distinct samples differ.
    angles = np.linspace(0, 2 * np.pi, 30, endpoint=False)
    circle = np.stack([np.cos(angles), np.sin(angles)], -1)
    x = np.stack([circle * 0.0, circle * 1.0, circle * 2.0])  # (3, 30, 2)
    mm = metrics.multimodality(x, seed=0)
    rng = np.random.default_rng(0)
    first, second = rng.choice(30, 10, replace=False), rng.choice(30, 10, replace=False)
    per_radius = np.linalg.norm(circle[first] - circle[second], axis=1).mean()
    assert mm == pytest.approx(per_radius * (0 + 1 + 2) / 3, rel=1e-12)
    with pytest.raises(ValueError, match="at least 10 samples"):
        metrics.multimodality(x[:, :9], seed=0)
