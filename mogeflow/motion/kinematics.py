"""Forward and inverse kinematics in the HumanML3D bone-rotation convention.

Joint j carries a rotation that turns its rest direction (the skeleton's raw offset) into the
bone from its parent to j. Its local rotation is relative to the global rotation of its
*rotation parent*, normally the bone that ends at its parent joint. The official HumanML3D IK
makes two deviations, reproduced when `official=True` because existing features, statistics
and checkpoints were made with them:

* chains that start at an inner joint (the arms, hanging from spine3) take the *root* rotation
  as their parent frame instead of spine3's global rotation;
* the forward direction used for the root rotation adds (left hip - right hip) to
  (right shoulder - left shoulder), i.e. the hip pair is unpacked in the opposite order, so
  the hip term partly cancels the shoulder term.

The arm-chain quirk only changes the rotation dims (67:193) of the features. The hip-pair
quirk changes the per-frame heading (the root rotation), which the features use for the
root velocity, the ric positions and the local velocities too: on the official clip 012314,
switching both off moves root/ric/velocity dims by a median of 8e-4/2e-3/2e-4 (max 0.18/
0.54/0.18) and rotation dims by up to 1.7. Turning them off therefore makes features that
existing HumanML3D statistics and checkpoints do not expect.

The heading wrap. The features store the root's turn per frame as arcsin of the y part of the
turn quaternion heading[t+1] * heading[t]^-1, as the official code does, without first making
its real part non-negative (EricGuo5513/HumanML3D issue #156 reports it). On the frame where
the heading passes 180 degrees from frame 0's facing, that quaternion's real part is negative
and the stored value has the wrong sign: the recovered heading is off by 4 |features[k, 0]|
of yaw from frame k+1 on, and the recovered root path and body turn away from the canonical
joints about the root at frame k (frames up to k recover exactly; negating features[k, 0]
restores the whole clip). Any motion that turns through 180 degrees is affected, with either
IK (a full turn on the spot wraps once, halfway). The hip-pair quirk makes it far more
common: in a neutral pose its hip term (0.21 m on the uniform skeleton) almost cancels the
shoulder term (0.28 m), so when the shoulders come closer together across the body than the
hips (raised, crossed or swinging arms, a twisted torso) the official heading swings towards
180 degrees and wraps. Over 1000 smooth random test motions that turn by at most 1 rad, 26
wrap with `official=True` (recovery off by up to 2 m) and none with `official=False`
(tests/test_motion_features.py::test_heading_wrap_*).

All functions take numpy arrays or torch tensors (batched over leading axes, any device,
differentiable in torch).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.ndimage import gaussian_filter1d

from mogeflow.motion import rotations as R
from mogeflow.motion.checks import check_bones
from mogeflow.motion.skeleton import Skeleton

Array = np.ndarray | torch.Tensor

# Width (frames) of the Gaussian that smooths the facing direction in the official IK.
FORWARD_SMOOTHING_SIGMA = 20.0


def rotation_parents(skeleton: Skeleton, official: bool = True) -> np.ndarray:
    """(J,) index of the joint whose global rotation is each joint's parent frame.

    The root's entry is 0 (itself). With `official=True`, the first joint of every chain
    is attached to the root frame, as the official IK and FK do.
    """
    parents = np.array(skeleton.parents)
    rot_parents = parents.copy()
    rot_parents[0] = 0
    if official:
        for chain in skeleton.chains:
            rot_parents[chain[1]] = 0
    return rot_parents


def _like(x: Array, values) -> Array:
    if isinstance(x, torch.Tensor):
        return torch.as_tensor(np.asarray(values), dtype=x.dtype, device=x.device)
    return np.asarray(values, dtype=x.dtype)


def facing_direction(joints: Array, skeleton: Skeleton, official: bool = True) -> Array:
    """(..., J, 3) joint positions -> (..., 3) forward direction in the ground plane.

    forward = up x normalize(across), across = (right hip - left hip) + (right shoulder -
    left shoulder); `official=True` uses the official IK's swapped hip pair (see module
    docstring). The result is *not* normalised: its length is the horizontal part of the
    unit across vector, which weights frames when the direction is smoothed over time, as
    the official procedure does.
    """
    r_hip, l_hip, r_sdr, l_sdr = skeleton.face_joints
    if official:
        r_hip, l_hip = l_hip, r_hip
    across = (joints[..., r_hip, :] - joints[..., l_hip, :]) + (
        joints[..., r_sdr, :] - joints[..., l_sdr, :])
    across = R.normalize(across)
    up = _like(across, [0.0, 1.0, 0.0])
    return R._cross(up, across)


def root_rotation_from_forward(forward: Array) -> Array:
    """(..., 3) forward directions -> (..., 4) yaw quaternions that turn them to face +Z."""
    target = _like(forward, [0.0, 0.0, 1.0])
    return R.qbetween(forward, target)


def inverse_kinematics(
    joints: Array,
    skeleton: Skeleton,
    *,
    smooth_forward: bool = False,
    official: bool = True,
) -> Array:
    """Joint positions (T, J, 3) -> local bone rotations (T, J, 4); the root's is its heading.

    The root rotation is the yaw that turns each frame's facing direction to +Z (frame 0 is
    taken as already facing +Z, as the official procedure does after canonicalisation).
    `smooth_forward` low-passes the facing direction over time (numpy input only).
    """
    forward = facing_direction(joints, skeleton, official=official)
    if smooth_forward:
        if isinstance(forward, torch.Tensor):
            raise ValueError("smooth_forward needs numpy input (it uses scipy's Gaussian filter)")
        forward = gaussian_filter1d(forward, FORWARD_SMOOTHING_SIGMA, axis=0, mode="nearest")
    root_quat = root_rotation_from_forward(R.normalize(forward))
    identity = _like(root_quat, [1.0, 0.0, 0.0, 0.0])
    if isinstance(root_quat, torch.Tensor):
        root_quat = torch.cat([identity[None], root_quat[1:]], dim=0)
    else:
        root_quat = np.concatenate([identity[None], root_quat[1:]], axis=0)

    parents = np.array(skeleton.parents)
    bones = joints[..., 1:, :] - joints[..., parents[1:], :]
    rest = _like(joints, skeleton.rest_directions[1:])
    global_rot = R.qbetween(rest, R.normalize(bones))
    global_rot = R._cat([root_quat[..., None, :], global_rot], axis=-2)
    rot_parents = rotation_parents(skeleton, official)
    local = R.qmul(R.qinv(global_rot[..., rot_parents, :]), global_rot)
    return R._cat([root_quat[..., None, :], local[..., 1:, :]], axis=-2)


def forward_kinematics(
    local_rotations: Array,
    root_positions: Array,
    skeleton: Skeleton,
    *,
    offsets: Array | None = None,
    official: bool = True,
) -> Array:
    """Local bone rotations (..., J, 4) and root positions (..., 3) -> joints (..., J, 3).

    `offsets` (J, 3) default to the skeleton's rest offsets (rest directions times the
    uniform bone lengths).
    """
    if offsets is None:
        offsets = skeleton.rest_offsets
    offsets = _like(root_positions, offsets)
    rot_parents = rotation_parents(skeleton, official)
    parents = skeleton.parents
    global_rot = [local_rotations[..., 0, :]]
    positions = [root_positions]
    for j in range(1, skeleton.num_joints):
        g = R.qmul(global_rot[rot_parents[j]], local_rotations[..., j, :])
        global_rot.append(g)
        positions.append(positions[parents[j]] + R.qrot(g, offsets[j]))
    return R._stack(positions, axis=-2)


def offsets_from_joints(joints: Array, skeleton: Skeleton) -> Array:
    """(J, 3) one pose -> (J, 3) rest offsets with that pose's bone lengths."""
    parents = np.array(skeleton.parents)
    lengths = R._norm(joints[1:] - joints[parents[1:]], keepdim=False)
    directions = _like(joints, skeleton.rest_directions)
    zero = lengths[:1] * 0
    return directions * R._cat([zero, lengths], axis=0)[:, None]


def retarget_to_uniform_skeleton(
    joints: np.ndarray,
    skeleton: Skeleton,
    *,
    target_offsets: np.ndarray | None = None,
    official: bool = True,
) -> np.ndarray:
    """(T, J, 3) joints -> the same motion on the uniform skeleton's bone lengths.

    Rotations come from IK on the source; the root path is scaled by the ratio of leg
    lengths (the two `skeleton.leg_joints` bones) so feet keep their stride. A zero-length
    bone or a body with no height is refused (ValueError naming the bone) before the division.
    """
    check_bones(joints, skeleton)
    if target_offsets is None:
        target_offsets = skeleton.rest_offsets
    source_offsets = offsets_from_joints(joints[0], skeleton)
    a, b = skeleton.leg_joints
    src_leg = np.abs(source_offsets[a]).max() + np.abs(source_offsets[b]).max()
    tgt_leg = np.abs(target_offsets[a]).max() + np.abs(target_offsets[b]).max()
    rotations = inverse_kinematics(joints, skeleton, official=official)
    return forward_kinematics(rotations, joints[:, 0] * (tgt_leg / src_leg), skeleton,
                              offsets=target_offsets, official=official)
