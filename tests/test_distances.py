"""The one distance-matrix expansion, checked against the direct difference computation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mogeflow.distances import euclidean_distances, squared_distances


def _direct(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)


def test_numpy_matches_direct_differences():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(37, 9)) * 3 + 1, rng.normal(size=(23, 9))
    np.testing.assert_allclose(squared_distances(a, b), _direct(a, b), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(euclidean_distances(a, b), np.sqrt(_direct(a, b)), rtol=1e-12)
    assert euclidean_distances(a, b).dtype == np.float64


def test_torch_matches_direct_differences_and_keeps_dtype():
    torch.manual_seed(0)
    a, b = torch.randn(41, 16), torch.randn(64, 16)
    direct = torch.from_numpy(_direct(a.double().numpy(), b.double().numpy()))
    sq = squared_distances(a, b)
    assert sq.dtype == torch.float32 and sq.shape == (41, 64)
    torch.testing.assert_close(sq.double(), direct, rtol=1e-5, atol=1e-4)
    assert torch.equal(sq.argmin(1), direct.argmin(1))
    torch.testing.assert_close(euclidean_distances(a, b).double(), direct.sqrt(),
                               rtol=1e-5, atol=1e-4)


def test_equal_rows_are_zero_apart_never_negative():
    x = np.array([[1e4, -3e4, 7.0], [0.1, 0.2, 0.3]])
    d = euclidean_distances(x, x)
    assert (d >= 0).all() and np.allclose(np.diag(d), 0.0, atol=1e-3)
    assert d[0, 1] == pytest.approx(np.linalg.norm(x[0] - x[1]))
    t = torch.tensor(x, dtype=torch.float32)
    assert (euclidean_distances(t, t) >= 0).all()


def test_mismatched_shapes_are_refused():
    with pytest.raises(ValueError, match=r"\(N, D\) and \(M, D\).*\(4, 3\) and \(5, 2\)"):
        squared_distances(np.zeros((4, 3)), np.zeros((5, 2)))
    with pytest.raises(ValueError, match=r"\(3,\) and \(5, 3\)"):
        squared_distances(torch.zeros(3), torch.zeros(5, 3))
