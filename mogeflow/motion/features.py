"""The HumanML3D motion representation: joints <-> 263-dim features (251 for KIT-ML).

Feature layout per frame, for J joints (HumanML3D: J = 22, D = 263):

    0           root angular velocity about Y (half-angle per frame, as the official code stores)
    1:3         root linear velocity in x, z, in the root's heading frame
    3           root height
    4:4+3(J-1)  root-relative ("ric") positions of joints 1..J-1 in the heading frame
    ...+6(J-1)  6D local rotations of joints 1..J-1 (first two rotation-matrix columns)
    ...+3J      local velocities of all joints, in the heading frame
    last 4      foot contacts (left ankle, left toe, right ankle, right toe)

T input frames give T-1 feature frames (velocities look one frame ahead).

Normalisation (`Normalizer`) uses a dataset's Mean/Std, plain or in the tokenizer variant
("feat_bias"), which divides the std of the root dims (0:4) and of the four foot-contact dims
by 5, so those dims are scaled up by 5 after normalisation and the tokenizer's reconstruction
loss weighs the root trajectory and contacts more.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mogeflow.fingerprint import fingerprint_arrays
from mogeflow.motion import rotations as R
from mogeflow.motion.checks import check_bones, check_motion_array
from mogeflow.motion.kinematics import (
    facing_direction,
    inverse_kinematics,
    retarget_to_uniform_skeleton,
    root_rotation_from_forward,
)
from mogeflow.motion.skeleton import Skeleton, get_skeleton


@dataclass(frozen=True)
class FeatureSlices:
    """Where each part of the feature vector lives, for a skeleton with J joints."""

    root: slice
    ric: slice
    rotations: slice
    velocities: slice
    contacts: slice

    @classmethod
    def for_skeleton(cls, skeleton: str | Skeleton) -> FeatureSlices:
        j = get_skeleton(skeleton).num_joints
        ric_end = 4 + 3 * (j - 1)
        rot_end = ric_end + 6 * (j - 1)
        vel_end = rot_end + 3 * j
        return cls(slice(0, 4), slice(4, ric_end), slice(ric_end, rot_end),
                   slice(rot_end, vel_end), slice(vel_end, vel_end + 4))


def _check_joints(joints, skeleton: Skeleton, clip: str | None) -> np.ndarray:
    joints = check_motion_array(joints, name="joints", trailing=(skeleton.num_joints, 3),
                                min_frames=2, clip=clip,
                                hint="interpolate over the gaps of the capture or cut them out "
                                     "before computing features")
    if isinstance(joints, torch.Tensor):
        joints = joints.detach().cpu().numpy()
    joints = joints.astype(np.float64)
    check_bones(joints, skeleton, clip=clip)
    return joints


def canonicalize_joints(
    joints: np.ndarray,
    skeleton: str | Skeleton = "humanml3d",
    *,
    retarget: bool = True,
    target_offsets: np.ndarray | None = None,
    official_ik: bool = True,
    clip: str | None = None,
) -> np.ndarray:
    """(T, J, 3) -> the clip as the feature procedure sees it, (T, J, 3) float64.

    Retarget to the uniform skeleton (optional), put the lowest joint of the clip on the
    floor, move frame 0's root to the origin in x/z and turn frame 0 to face +Z. `clip`
    names the clip in error messages. Refuses (ValueError) fewer than 2 frames, NaN/inf,
    a zero-length bone and a body with no height.
    """
    skeleton = get_skeleton(skeleton)
    positions = _check_joints(joints, skeleton, clip)
    if retarget:
        positions = retarget_to_uniform_skeleton(positions, skeleton,
                                                 target_offsets=target_offsets,
                                                 official=official_ik)
    positions = positions.copy()
    positions[..., 1] -= positions[..., 1].min()
    positions -= positions[0, 0] * np.array([1.0, 0.0, 1.0])
    # The canonical facing uses the correct hip order regardless of the IK quirk.
    forward0 = facing_direction(positions[0], skeleton, official=False)
    return R.qrot(root_rotation_from_forward(forward0), positions)


def foot_contacts(positions: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """(T, J, 3) -> (T-1, 4) float contacts: squared displacement to the next frame < threshold."""
    feet = list(skeleton.left_foot) + list(skeleton.right_foot)
    step = ((positions[1:, feet] - positions[:-1, feet]) ** 2).sum(-1)
    threshold = skeleton.contact_threshold
    return (step < threshold).astype(np.float64)


def features_from_joints(
    joints: np.ndarray,
    skeleton: str | Skeleton = "humanml3d",
    *,
    retarget: bool = True,
    target_offsets: np.ndarray | None = None,
    official_ik: bool = True,
    clip: str | None = None,
) -> np.ndarray:
    """The full HumanML3D procedure: joint positions (T, J, 3) -> features (T-1, D) float32.

    Args:
        joints: Y-up joint positions in the dataset's unit (metres for HumanML3D).
        skeleton: "humanml3d" or "kit" (or a Skeleton).
        retarget: map onto the uniform skeleton first (the official procedure does).
        target_offsets: (J, 3) uniform-skeleton offsets; default the skeleton's own.
        official_ik: reproduce the official IK's quirks (default; existing statistics and
            checkpoints expect them). See `mogeflow.motion.kinematics`.
        clip: the clip or file name, for error messages.

    Raises ValueError for fewer than 2 frames, NaN/inf joints, a zero-length bone or a body
    with no height, naming the clip, the frames or the bone.
    """
    skeleton = get_skeleton(skeleton)
    positions = canonicalize_joints(joints, skeleton, retarget=retarget,
                                    target_offsets=target_offsets, official_ik=official_ik,
                                    clip=clip)
    contacts = foot_contacts(positions, skeleton)

    local_rot = inverse_kinematics(positions, skeleton, smooth_forward=True, official=official_ik)
    heading = local_rot[:, 0]
    cont6d = R.quat_to_cont6d(local_rot[:, 1:]).reshape(len(positions), -1)

    root_velocity = R.qrot(heading[1:], positions[1:, 0] - positions[:-1, 0])
    turn = R.qmul(heading[1:], R.qinv(heading[:-1]))
    angular_velocity = np.arcsin(np.clip(turn[:, 2:3], -1.0, 1.0))

    ric = positions.copy()
    ric[..., 0] -= ric[:, :1, 0]
    ric[..., 2] -= ric[:, :1, 2]
    ric = R.qrot(heading[:, None], ric)
    local_velocity = R.qrot(heading[:-1, None], positions[1:] - positions[:-1])

    features = np.concatenate([
        angular_velocity,
        root_velocity[:, [0, 2]],
        ric[:-1, 0, 1:2],
        ric[:-1, 1:].reshape(len(positions) - 1, -1),
        cont6d[:-1],
        local_velocity.reshape(len(positions) - 1, -1),
        contacts,
    ], axis=-1).astype(np.float32)
    return check_motion_array(features, name="computed features",
                              trailing=(skeleton.feature_dim,), clip=clip,
                              hint="the joints passed every check, so please report this clip")


def _check_features(features, skeleton: Skeleton, clip: str | None = None
                    ) -> np.ndarray | torch.Tensor:
    return check_motion_array(features, name="features", trailing=(skeleton.feature_dim,),
                              batched=True, clip=clip,
                              hint="they cannot describe a motion: regenerate or reconvert them")


def root_from_features(features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(..., T, D) -> heading quaternions (..., T, 4) and root positions (..., T, 3).

    The heading angle integrates dim 0 with a one-frame delay; the root path integrates the
    heading-frame velocity rotated back to the world.
    """
    angular = features[..., 0]
    angle = torch.zeros_like(angular)
    angle[..., 1:] = angular[..., :-1]
    angle = torch.cumsum(angle, dim=-1)
    zeros = torch.zeros_like(angle)
    heading = torch.stack([torch.cos(angle), zeros, torch.sin(angle), zeros], dim=-1)
    step = torch.zeros(features.shape[:-1] + (3,), dtype=features.dtype, device=features.device)
    step[..., 1:, 0] = features[..., :-1, 1]
    step[..., 1:, 2] = features[..., :-1, 2]
    root = torch.cumsum(R.qrot(R.qinv(heading), step), dim=-2)
    root[..., 1] = features[..., 3]
    return heading, root


def joints_from_features(
    features: torch.Tensor | np.ndarray,
    skeleton: str | Skeleton = "humanml3d",
    lengths: torch.Tensor | np.ndarray | None = None,
    *,
    clip: str | None = None,
) -> torch.Tensor | np.ndarray:
    """Recover joint positions from the ric dims: (..., T, D) -> (..., T, J, 3).

    Batched and differentiable in torch (numpy or a list in, numpy out). With `lengths` (B,),
    frames at or past each sequence's length are zeroed, so padding never leaks into a loss or
    a plot. Refuses (ValueError) 0 frames and NaN/inf features, naming `clip` and the frames.
    """
    skeleton = get_skeleton(skeleton)
    features = _check_features(features, skeleton, clip)
    as_numpy = isinstance(features, np.ndarray)
    # a read-only array (np.load of a frozen file, a broadcast view) is copied, not aliased
    x = features
    if as_numpy:
        x = torch.from_numpy(features if features.flags.writeable else features.copy())
    heading, root = root_from_features(x)
    j = skeleton.num_joints
    ric = x[..., 4:4 + 3 * (j - 1)].reshape(x.shape[:-1] + (j - 1, 3))
    ric = R.qrot(R.qinv(heading)[..., None, :], ric)
    ric = ric + torch.stack([root[..., 0], torch.zeros_like(root[..., 0]), root[..., 2]],
                            dim=-1)[..., None, :]
    joints = torch.cat([root[..., None, :], ric], dim=-2)
    if lengths is not None:
        lengths = torch.as_tensor(lengths, device=joints.device)
        if joints.ndim != 4 or lengths.shape != joints.shape[:1]:
            raise ValueError(f"lengths must have shape (B,) for features (B, T, D); got lengths "
                             f"{tuple(lengths.shape)} for features {tuple(x.shape)}")
        valid = torch.arange(joints.shape[1], device=joints.device)[None] < lengths[:, None]
        joints = joints * valid[..., None, None].to(joints.dtype)
    return joints.numpy() if as_numpy else joints


def mirror_joints(joints: np.ndarray | torch.Tensor,
                  skeleton: str | Skeleton = "humanml3d") -> np.ndarray | torch.Tensor:
    """(..., J, 3) -> left/right swapped motion: negate x and swap left and right joints."""
    skeleton = get_skeleton(skeleton)
    perm = skeleton.mirror_permutation()
    return joints[..., perm, :] * _x_sign(joints)


def mirror(features: np.ndarray | torch.Tensor,
           skeleton: str | Skeleton = "humanml3d") -> np.ndarray | torch.Tensor:
    """(..., T, D) features of a motion -> features of its left/right mirror image.

    The same swap HumanML3D uses for its M-prefixed clips: reflect x (so turning and x-motion
    change sign), swap left/right joints in every per-joint block, and swap foot contacts.
    For a rotation, reflection conjugates the matrix: M R M with M = diag(-1, 1, 1).
    """
    skeleton = get_skeleton(skeleton)
    features = _check_features(features, skeleton)
    s = FeatureSlices.for_skeleton(skeleton)
    j = skeleton.num_joints
    perm = skeleton.mirror_permutation()
    perm_inner = perm[1:] - 1
    out = features.copy() if isinstance(features, np.ndarray) else features.clone()
    lead = features.shape[:-1]

    out[..., 0] = -features[..., 0]
    out[..., 1] = -features[..., 1]

    ric = features[..., s.ric].reshape(lead + (j - 1, 3))[..., perm_inner, :]
    ric = ric * _x_sign(features)
    out[..., s.ric] = ric.reshape(lead + (-1,))

    # Row/column signs of M R M on the two stored columns (c0, c1) of each 6D block.
    rot = features[..., s.rotations].reshape(lead + (j - 1, 6))[..., perm_inner, :]
    rot_sign = [1.0, -1.0, -1.0, -1.0, 1.0, 1.0]
    rot = rot * (torch.tensor(rot_sign, dtype=features.dtype, device=features.device)
                 if isinstance(features, torch.Tensor) else np.array(rot_sign))
    out[..., s.rotations] = rot.reshape(lead + (-1,))

    vel = features[..., s.velocities].reshape(lead + (j, 3))[..., perm, :] * _x_sign(features)
    out[..., s.velocities] = vel.reshape(lead + (-1,))

    c = s.contacts.start
    out[..., c:c + 2] = features[..., c + 2:c + 4]
    out[..., c + 2:c + 4] = features[..., c:c + 2]
    return out


def _x_sign(x: np.ndarray | torch.Tensor):
    sign = [-1.0, 1.0, 1.0]
    if isinstance(x, torch.Tensor):
        return torch.tensor(sign, dtype=x.dtype, device=x.device)
    return np.array(sign, dtype=x.dtype)


# ------------------------------------------------------------------ normalisation
TOKENIZER_FEAT_BIAS = 5.0


def tokenizer_std(std: np.ndarray, skeleton: str | Skeleton = "humanml3d",
                  feat_bias: float = TOKENIZER_FEAT_BIAS) -> np.ndarray:
    """(D,) std -> the tokenizer variant: root dims 0:4 and contact dims divided by feat_bias."""
    s = FeatureSlices.for_skeleton(skeleton)
    out = np.array(std, dtype=np.float32, copy=True)
    out[s.root] /= feat_bias
    out[s.contacts] /= feat_bias
    return out


@dataclass(frozen=True)
class Normalizer:
    """x_norm = (x - mean) / std over the last axis; numpy or torch in, same type out.

    Attributes:
        mean, std: (D,) float32.
        variant: "plain" or "tokenizer".
    """

    mean: np.ndarray
    std: np.ndarray
    variant: str = "plain"

    @classmethod
    def from_statistics(cls, mean: np.ndarray, std: np.ndarray, variant: str = "plain",
                        skeleton: str | Skeleton = "humanml3d") -> Normalizer:
        if variant not in ("plain", "tokenizer"):
            raise ValueError(f"normalisation variant must be 'plain' or 'tokenizer', "
                             f"got {variant!r}")
        skeleton = get_skeleton(skeleton)
        mean = np.asarray(mean, dtype=np.float32)
        std = np.asarray(std, dtype=np.float32)
        if mean.shape != (skeleton.feature_dim,) or std.shape != mean.shape:
            raise ValueError(f"mean/std must have shape ({skeleton.feature_dim},) for skeleton "
                             f"{skeleton.name!r}, got {mean.shape} and {std.shape}")
        if variant == "tokenizer":
            std = tokenizer_std(std, skeleton)
        return cls(mean=mean, std=std, variant=variant)

    @property
    def fingerprint(self) -> str:
        return fingerprint_arrays({"mean": self.mean, "std": self.std})

    def _stats_like(self, x):
        if isinstance(x, torch.Tensor):
            return (torch.as_tensor(self.mean, dtype=x.dtype, device=x.device),
                    torch.as_tensor(self.std, dtype=x.dtype, device=x.device))
        return self.mean.astype(x.dtype, copy=False), self.std.astype(x.dtype, copy=False)

    def normalize(self, features: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """(..., D) raw features -> normalised."""
        mean, std = self._stats_like(features)
        return (features - mean) / std

    def denormalize(self, features: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """(..., D) normalised features -> raw."""
        mean, std = self._stats_like(features)
        return features * std + mean
