"""Rotation utilities: conversions invert each other, numpy and torch agree."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mogeflow.motion import rotations as R

unit_quats = arrays(np.float64, (8, 4), elements=st.floats(-1, 1)).filter(
    lambda q: (np.linalg.norm(q, axis=-1) > 0.1).all()).map(R.normalize)
ORDERS = ["".join(p) for p in itertools.permutations("xyz")]


def same_rotation(q1, q2, atol=1e-9):
    """Quaternions q and -q are the same rotation."""
    return np.minimum(np.abs(q1 - q2).max(-1), np.abs(q1 + q2).max(-1)).max() < atol


@given(unit_quats)
def test_matrix_and_6d_round_trips(q):
    m = R.quat_to_matrix(q)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape),
                               atol=1e-12)
    assert same_rotation(R.matrix_to_quat(m), q)
    assert same_rotation(R.cont6d_to_quat(R.quat_to_cont6d(q)), q)


@given(unit_quats)
def test_qrot_matches_matrix_and_qmul_composes(q):
    v = np.random.default_rng(0).normal(size=(8, 3))
    np.testing.assert_allclose(R.qrot(q, v), (R.quat_to_matrix(q) @ v[..., None])[..., 0],
                               atol=1e-12)
    r = q[::-1].copy()
    np.testing.assert_allclose(R.qrot(R.qmul(q, r), v), R.qrot(q, R.qrot(r, v)), atol=1e-12)
    np.testing.assert_allclose(R.qrot(R.qinv(q), R.qrot(q, v)), v, atol=1e-12)


@given(arrays(np.float64, (8, 3), elements=st.floats(-3, 3)))
def test_axis_angle_round_trip(aa):
    angle = np.linalg.norm(aa, axis=-1)
    aa = aa[angle < np.pi - 1e-3]
    np.testing.assert_allclose(R.quat_to_axis_angle(R.axis_angle_to_quat(aa)), aa, atol=1e-9)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_round_trip_every_order(order):
    rng = np.random.default_rng(1)
    angles = rng.uniform(-np.pi, np.pi, (200, 3))
    angles[:, 1] = rng.uniform(-1.5, 1.5, 200)
    q = R.euler_to_quat(angles, order)
    np.testing.assert_allclose(R.quat_to_euler(q, order), angles, atol=1e-9)


def test_euler_is_intrinsic_product_of_axis_rotations():
    a = np.array([0.3, -0.7, 1.1])
    rz, rx, ry = (R.quat_to_matrix(R.euler_to_quat(np.array(v), "zxy"))
                  for v in ([a[0], 0, 0], [0, a[1], 0], [0, 0, a[2]]))
    np.testing.assert_allclose(R.quat_to_matrix(R.euler_to_quat(a, "zxy")), rz @ rx @ ry,
                               atol=1e-12)
    np.testing.assert_allclose(rz, [[np.cos(a[0]), -np.sin(a[0]), 0],
                                    [np.sin(a[0]), np.cos(a[0]), 0], [0, 0, 1]], atol=1e-12)


def test_qbetween_takes_v0_to_v1():
    rng = np.random.default_rng(2)
    v0, v1 = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    np.testing.assert_allclose(R.qrot(R.qbetween(v0, v1), R.normalize(v0)), R.normalize(v1),
                               atol=1e-9)


def test_torch_and_numpy_agree_and_torch_is_differentiable():
    rng = np.random.default_rng(3)
    q = R.normalize(rng.normal(size=(16, 4)))
    m = rng.normal(size=(16, 3, 3))
    m = np.linalg.qr(m)[0] * np.sign(np.linalg.det(np.linalg.qr(m)[0]))[:, None, None]
    for fn, x in [(R.quat_to_matrix, q), (R.matrix_to_quat, m), (R.quat_to_cont6d, q),
                  (R.quat_to_axis_angle, q), (lambda v: R.quat_to_euler(v, "zyx"), q)]:
        np.testing.assert_allclose(fn(torch.from_numpy(x)).numpy(), fn(x), atol=1e-12)
    qt = torch.from_numpy(q).requires_grad_(True)
    R.qrot(qt, torch.ones(16, 3, dtype=torch.float64)).sum().backward()
    assert torch.isfinite(qt.grad).all()


def test_bad_rotation_order():
    with pytest.raises(ValueError, match="permutation of 'xyz'"):
        R.euler_to_quat(np.zeros(3), "xxy")
