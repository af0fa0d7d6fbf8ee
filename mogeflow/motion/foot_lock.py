"""Planted feet held still by the root: a foot-contact clean-up of HumanML3D features.

A generated foot that the features flag as in contact (the contact dims) and that is near the
floor should not slide. The joints are the root path plus the root-relative (ric) positions,
so a planted foot's horizontal step is the root's step plus the step of its ric position
turned to the world. Where feet are planted, the root's step is changed by minus their mean
slide (a least-squares fit when both feet are down): a single planted foot then stays exactly
where it is, the pose (ric, rotations) is untouched, and every joint moves by the same
horizontal offset from that frame on. The root velocity dims (1:3) are rewritten in the
heading frame the joints are recovered with, and the local velocity dims follow, so the
features stay consistent with their joints.

Axis legend: T frames, D feature dims, J joints.
"""

from __future__ import annotations

import numpy as np
import torch

from mogeflow.motion import rotations as R
from mogeflow.motion.features import FeatureSlices, joints_from_features, root_from_features
from mogeflow.motion.skeleton import get_skeleton

PLANTED_HEIGHT = 0.05  # metres: the protocol's "foot in contact" height


def lock_planted_feet(features: np.ndarray, steps: np.ndarray, skeleton="humanml3d",
                      max_height: float = PLANTED_HEIGHT) -> np.ndarray:
    """(T, D) features with the root's step t -> t + 1 corrected wherever `steps[t]` is True
    and a foot is planted (its contact dim > 0.5 and it is at most `max_height` metres high at
    frame t), so that planted feet do not slide horizontally over that step.

    Args:
        features: (T, D) unnormalised features of `skeleton`.
        steps: (T - 1,) or (T,) bool, the steps allowed to change (the last entry of a (T,)
            mask is ignored: frame T - 1 has no next frame).
        max_height: metres.

    Returns:
        New (T, D) float32 features; only the root velocity and local velocity dims of the
        corrected steps differ.
    """
    skeleton = get_skeleton(skeleton)
    features = np.asarray(features, dtype=np.float32)
    if features.ndim != 2 or features.shape[1] != skeleton.feature_dim or len(features) < 2:
        raise ValueError(f"features must be (T >= 2, {skeleton.feature_dim}), got "
                         f"{features.shape}")
    steps = np.asarray(steps, dtype=bool)
    if steps.shape not in ((len(features) - 1,), (len(features),)):
        raise ValueError(f"steps must be ({len(features) - 1},) or ({len(features)},) bool for "
                         f"{len(features)} frames, got {steps.shape}")
    steps = steps[:len(features) - 1]
    s = FeatureSlices.for_skeleton(skeleton)
    joints = joints_from_features(features.astype(np.float64), skeleton)
    feet = list(skeleton.left_foot) + list(skeleton.right_foot)
    planted = (features[:-1, s.contacts] > 0.5) & \
        (joints[:-1, feet, 1] * skeleton.unit_scale <= max_height) & steps[:, None]
    slide = joints[1:, feet] - joints[:-1, feet]  # (T-1, 4, 3) world steps of the feet
    count = planted.sum(-1, keepdims=True)
    if not planted.any():
        return features.copy()
    correction = -(slide * planted[..., None]).sum(1) / np.maximum(count, 1)
    correction[:, 1] = 0.0
    heading, _ = root_from_features(torch.from_numpy(features.astype(np.float64)))
    delta = torch.from_numpy(correction)
    # root step t -> t + 1 is stored at frame t in the heading frame of t + 1; local velocities
    # of frame t in the heading frame of t (mogeflow.motion.features)
    root_step = R.qrot(heading[1:], delta).numpy()
    local_step = R.qrot(heading[:-1], delta).numpy()
    out = features.astype(np.float64)
    out[:-1, 1] += root_step[:, 0]
    out[:-1, 2] += root_step[:, 2]
    velocities = out[:-1, s.velocities].reshape(len(features) - 1, skeleton.num_joints, 3)
    velocities += local_step[:, None, :]
    out[:-1, s.velocities] = velocities.reshape(len(features) - 1, -1)
    return out.astype(np.float32)
