"""Rotation utilities for numpy arrays and torch tensors alike.

Every function accepts either numpy arrays or torch tensors (batched over leading axes, on any
device, differentiable in torch) and returns the same kind. Quaternions are (w, x, y, z),
Hamilton product, unit norm; rotation matrices act on column vectors; "6D" is the first two
columns of the rotation matrix, (m00, m10, m20, m01, m11, m21), as in HumanML3D.
"""

from __future__ import annotations

import numpy as np
import torch

Array = np.ndarray | torch.Tensor


def _is_torch(x: Array) -> bool:
    return isinstance(x, torch.Tensor)


def _stack(xs, axis: int = -1):
    return torch.stack(xs, dim=axis) if _is_torch(xs[0]) else np.stack(xs, axis=axis)


def _cat(xs, axis: int = -1):
    return torch.cat(xs, dim=axis) if _is_torch(xs[0]) else np.concatenate(xs, axis=axis)


def _cross(a: Array, b: Array) -> Array:
    if _is_torch(a):
        a, b = torch.broadcast_tensors(a, b)
        return torch.linalg.cross(a, b, dim=-1)
    return np.cross(a, b, axis=-1)


def _norm(x: Array, keepdim: bool = True) -> Array:
    if _is_torch(x):
        return torch.linalg.vector_norm(x, dim=-1, keepdim=keepdim)
    return np.linalg.norm(x, axis=-1, keepdims=keepdim)


def _lib(x: Array):
    return torch if _is_torch(x) else np


def _dot(a: Array, b: Array) -> Array:
    """Inner product over the last axis, kept as a size-1 axis."""
    return (a * b).sum(-1, keepdim=True) if _is_torch(a) else (a * b).sum(-1, keepdims=True)


def normalize(v: Array, eps: float = 1e-12) -> Array:
    """(..., N) -> unit vectors along the last axis."""
    n = _norm(v)
    return v / (n.clamp_min(eps) if _is_torch(n) else np.maximum(n, eps))


def qmul(q: Array, r: Array) -> Array:
    """(..., 4) x (..., 4) -> (..., 4) Hamilton product q * r."""
    w1, x1, y1, z1 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    w2, x2, y2, z2 = r[..., 0], r[..., 1], r[..., 2], r[..., 3]
    return _stack([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


def qinv(q: Array) -> Array:
    """(..., 4) -> conjugate (the inverse of a unit quaternion)."""
    sign = q.new_tensor([1.0, -1.0, -1.0, -1.0]) if _is_torch(q) else np.array([1.0, -1, -1, -1])
    return q * sign


def qrot(q: Array, v: Array) -> Array:
    """Rotate vectors (..., 3) by unit quaternions (..., 4); leading axes broadcast."""
    qvec = q[..., 1:]
    uv = _cross(qvec, v)
    uuv = _cross(qvec, uv)
    return v + 2.0 * (q[..., :1] * uv + uuv)


def qbetween(v0: Array, v1: Array) -> Array:
    """(..., 3), (..., 3) -> the shortest-arc unit quaternion taking direction v0 to v1."""
    w = _lib(v0).sqrt(_dot(v0, v0) * _dot(v1, v1)) + _dot(v0, v1)
    return normalize(_cat([w, _cross(v0, v1)]))


def quat_to_matrix(q: Array) -> Array:
    """(..., 4) unit quaternions -> (..., 3, 3) rotation matrices."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        _stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
        _stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
        _stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
    ]
    return _stack(rows, axis=-2)


def matrix_to_quat(m: Array) -> Array:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions with w >= 0.

    Picks the numerically best of the four branches per element (largest diagonal term).
    """
    lib = _lib(m)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    candidates = _stack([
        _stack([1 + m00 + m11 + m22, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                m[..., 1, 0] - m[..., 0, 1]]),
        _stack([m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22, m[..., 0, 1] + m[..., 1, 0],
                m[..., 0, 2] + m[..., 2, 0]]),
        _stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 - m00 + m11 - m22,
                m[..., 1, 2] + m[..., 2, 1]]),
        _stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                m[..., 1, 2] + m[..., 2, 1], 1 - m00 - m11 + m22]),
    ], axis=-2)
    trace_terms = _stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22,
                          1 - m00 - m11 + m22])
    if lib is np:
        best = np.argmax(trace_terms, axis=-1)
        q = np.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
        q = normalize(q)
        return np.where(q[..., :1] < 0, -q, q)
    best = trace_terms.argmax(dim=-1)
    idx = best[..., None, None].expand(*best.shape, 1, 4)
    q = normalize(torch.gather(candidates, -2, idx)[..., 0, :])
    return torch.where(q[..., :1] < 0, -q, q)


def matrix_to_cont6d(m: Array) -> Array:
    """(..., 3, 3) -> (..., 6): the first two columns, column-major."""
    return _cat([m[..., :, 0], m[..., :, 1]])


def cont6d_to_matrix(d6: Array) -> Array:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two columns (Zhou et al. 2019)."""
    a1, a2 = d6[..., :3], d6[..., 3:6]
    b1 = normalize(a1)
    b2 = normalize(a2 - _dot(b1, a2) * b1)
    b3 = _cross(b1, b2)
    return _stack([b1, b2, b3], axis=-1)


def quat_to_cont6d(q: Array) -> Array:
    """(..., 4) -> (..., 6)."""
    return matrix_to_cont6d(quat_to_matrix(q))


def cont6d_to_quat(d6: Array) -> Array:
    """(..., 6) -> (..., 4)."""
    return matrix_to_quat(cont6d_to_matrix(d6))


def axis_angle_to_quat(aa: Array) -> Array:
    """(..., 3) axis * angle (radians) -> (..., 4)."""
    lib = _lib(aa)
    angle = _norm(aa)
    half = angle / 2
    small = angle < 1e-8
    # sin(a/2)/a -> 1/2 as a -> 0; the series keeps the gradient finite at zero.
    safe = lib.where(small, lib.ones_like(angle), angle)
    scale = lib.where(small, 0.5 - angle ** 2 / 48, lib.sin(half) / safe)
    return _cat([lib.cos(half), aa * scale])


def quat_to_axis_angle(q: Array) -> Array:
    """(..., 4) -> (..., 3) axis * angle with angle in [0, pi]."""
    lib = _lib(q)
    q = lib.where(q[..., :1] < 0, -q, q)
    sin_half = _norm(q[..., 1:])
    angle = 2 * lib.arctan2(sin_half, q[..., :1]) if lib is np else \
        2 * torch.atan2(sin_half, q[..., :1])
    small = sin_half < 1e-8
    safe = lib.where(small, lib.ones_like(sin_half), sin_half)
    scale = lib.where(small, 2.0 + lib.zeros_like(sin_half), angle / safe)
    return q[..., 1:] * scale


_AXES = {"x": 0, "y": 1, "z": 2}


def euler_to_quat(angles: Array, order: str) -> Array:
    """(..., 3) angles in radians applied intrinsically in `order` (e.g. "zxy") -> (..., 4).

    Intrinsic order "zxy" means R = Rz(a0) @ Rx(a1) @ Ry(a2), the BVH channel convention.
    """
    order = order.lower()
    if sorted(order) != ["x", "y", "z"]:
        raise ValueError(f"rotation order must be a permutation of 'xyz', got {order!r}")
    lib = _lib(angles)
    q = None
    for i, axis in enumerate(order):
        half = angles[..., i] / 2
        zeros = lib.zeros_like(half)
        parts = [lib.cos(half), zeros, zeros, zeros]
        parts[1 + _AXES[axis]] = lib.sin(half)
        qi = _stack(parts)
        q = qi if q is None else qmul(q, qi)
    return q


def quat_to_euler(q: Array, order: str) -> Array:
    """(..., 4) -> (..., 3) intrinsic angles for `order`, the inverse of `euler_to_quat`.

    Solved on the rotation matrix with the generic Tait-Bryan formulas; at gimbal lock
    the last angle is set to 0.
    """
    order = order.lower()
    if sorted(order) != ["x", "y", "z"]:
        raise ValueError(f"rotation order must be a permutation of 'xyz', got {order!r}")
    lib = _lib(q)
    m = quat_to_matrix(q)
    i, j, k = (_AXES[a] for a in order)
    # Parity of the permutation decides the signs of the Tait-Bryan solution.
    sign = 1.0 if (j - i) % 3 == 1 else -1.0
    s = sign * m[..., i, k]
    clip = (lambda x: np.clip(x, -1.0, 1.0)) if lib is np else (lambda x: x.clamp(-1.0, 1.0))
    atan2 = np.arctan2 if lib is np else torch.atan2
    a1 = lib.arcsin(clip(s)) if lib is np else torch.asin(clip(s))
    a0 = atan2(-sign * m[..., j, k], m[..., k, k])
    a2 = atan2(-sign * m[..., i, j], m[..., i, i])
    locked = lib.abs(s) > 1 - 1e-9
    a0_locked = atan2(sign * m[..., k, j], m[..., j, j])
    a0 = lib.where(locked, a0_locked, a0)
    a2 = lib.where(locked, lib.zeros_like(a2), a2)
    return _stack([a0, a1, a2])
