"""HumanML3D 22-joint motions as BVH files on the SMPL hierarchy MoMask exports.

`write_bvh` turns (T, 22, 3) HumanML3D joint positions into local rotations on that
hierarchy (joint names, topology, channel layout and rest pose directions), with bone lengths
measured from the motion so that reading the file back gives the same joint positions;
`bvh_to_humanml3d_order` reads such a file back in HumanML3D joint order. The generic reader
and writer are `mogeflow.motion.bvh`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mogeflow.motion.bvh import BVH, save_bvh
from mogeflow.motion.rotations import matrix_to_quat, qbetween, qinv, qmul, qrot, quat_to_euler

# The SMPL 22-joint hierarchy of MoMask's BVH export, in file (depth-first) order:
# (name, HumanML3D joint index, parent name, rest offset in metres). The rest offsets are the
# SMPL template's T-pose; `write_bvh` keeps their directions and rescales them to the motion's
# bone lengths.
SMPL_BVH_JOINTS: tuple[tuple[str, int, str | None, tuple[float, float, float]], ...] = (
    ("Hips", 0, None, (0.0, 0.0, 0.0)),
    ("LeftUpLeg", 1, "Hips", (0.069520, -0.091406, -0.006815)),
    ("LeftLeg", 4, "LeftUpLeg", (0.034277, -0.375199, -0.004496)),
    ("LeftFoot", 7, "LeftLeg", (-0.013596, -0.397961, -0.043693)),
    ("LeftToe", 10, "LeftFoot", (0.026358, -0.055791, 0.119288)),
    ("RightUpLeg", 2, "Hips", (-0.067670, -0.090522, -0.004320)),
    ("RightLeg", 5, "RightUpLeg", (-0.038290, -0.382569, -0.008850)),
    ("RightFoot", 8, "RightLeg", (0.015774, -0.398415, -0.042312)),
    ("RightToe", 11, "RightFoot", (-0.025372, -0.048144, 0.123348)),
    ("Spine", 3, "Hips", (-0.002533, 0.108963, -0.026696)),
    ("Spine1", 6, "Spine", (0.005487, 0.135180, 0.001092)),
    ("Spine2", 9, "Spine1", (0.001457, 0.052922, 0.025425)),
    ("Neck", 12, "Spine2", (-0.002778, 0.213870, -0.042857)),
    ("Head", 15, "Neck", (0.005152, 0.064970, 0.051349)),
    ("LeftShoulder", 13, "Spine2", (0.078845, 0.121749, -0.034090)),
    ("LeftArm", 16, "LeftShoulder", (0.090977, 0.030469, -0.008868)),
    ("LeftForeArm", 18, "LeftArm", (0.259612, -0.012772, -0.027456)),
    ("LeftHand", 20, "LeftForeArm", (0.249234, 0.008986, -0.001171)),
    ("RightShoulder", 14, "Spine2", (-0.081759, 0.118833, -0.038615)),
    ("RightArm", 17, "RightShoulder", (-0.096012, 0.032551, -0.009143)),
    ("RightForeArm", 19, "RightArm", (-0.253742, -0.013329, -0.021401)),
    ("RightHand", 21, "RightForeArm", (-0.255298, 0.007772, -0.005559)),
)
# End sites give Blender a tail for the leaf bones (the SMPL template's are zero-length).
_SMPL_END_SITES = {"LeftToe": (0.0, 0.0, 0.05), "RightToe": (0.0, 0.0, 0.05),
                   "Head": (0.0, 0.1, 0.0), "LeftHand": (0.08, 0.0, 0.0),
                   "RightHand": (-0.08, 0.0, 0.0)}


def _kabsch(rest: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(K, 3), (..., K, 3) -> (..., 4): the rotation R minimising sum |R rest_k - target_k|^2."""
    h = np.einsum("ki,...kj->...ij", rest, target)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    fix = np.ones(h.shape[:-2] + (3,))
    fix[..., 2] = d
    r = np.swapaxes(vt, -1, -2) @ (fix[..., None] * np.swapaxes(u, -1, -2))
    return matrix_to_quat(r)


def _check_humanml3d_joints(joints: np.ndarray) -> np.ndarray:
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (22, 3):
        raise ValueError(f"joints must be (T, 22, 3) HumanML3D positions, got {joints.shape}")
    if joints.shape[0] < 1:
        raise ValueError("joints hold no frames")
    if not np.isfinite(joints).all():
        raise ValueError("joints contain NaN or inf")
    return joints


def smpl_bvh_from_joints(joints: np.ndarray, fps: float = 20.0,
                         rotation_order: str = "zyx") -> BVH:
    """HumanML3D joint positions -> a `BVH` on the SMPL hierarchy, by inverse kinematics.

    Bone lengths are the motion's own (mean over frames), so FK of the result reproduces the
    input. Rotations: a joint with one child gets the shortest-arc swing that points its bone
    at the child (no twist relative to its parent); the pelvis and spine3, each with three
    children, get the rotation that best fits all three child bones (Kabsch). For HumanML3D
    data the child bones of those two joints move rigidly, so the fit is exact; for motions
    that are not rigid (e.g. raw generated joints) it is the least-squares fit. Leaf joints
    (toes, head, wrists) keep their parent's orientation.

    The rest pose keeps the SMPL template's T-pose directions; the children of the pelvis and
    spine3 are rotated as a rigid set from that pose onto the motion's average layout.
    The root OFFSET is written as zero so that readers that add the root OFFSET to its
    position channels and readers that replace it agree.

    Args:
        joints: (T, 22, 3) positions in metres, Y up.
        fps: frame rate.
        rotation_order: intrinsic Euler order of the rotation channels (template: "zyx").

    Returns:
        BVH with 22 joints, 6 channels on the root and 3 on every other joint, metres.
    """
    joints = _check_humanml3d_joints(joints)
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps}")
    names = [row[0] for row in SMPL_BVH_JOINTS]
    hml = np.array([row[1] for row in SMPL_BVH_JOINTS])
    parents = np.array([-1] + [names.index(row[2]) for row in SMPL_BVH_JOINTS[1:]])
    template = np.array([row[3] for row in SMPL_BVH_JOINTS])
    pos = joints[:, hml]  # (T, 22, 3) in BVH joint order
    t, j = pos.shape[:2]
    bones = pos[:, 1:] - pos[:, parents[1:]]
    lengths = np.concatenate([[0.0], np.linalg.norm(bones, axis=-1).mean(0)])
    rest = np.zeros((j, 3))
    rest[1:] = template[1:] / np.linalg.norm(template[1:], axis=-1, keepdims=True) * \
        lengths[1:, None]
    children = [[c for c in range(j) if parents[c] == k] for k in range(j)]
    for k in range(j):
        if len(children[k]) > 1:
            # The motion's own layout of this joint's child bones, averaged in a frame fitted
            # to the T-pose, so that the fit per frame below can be exact.
            kids = children[k]
            target = pos[:, kids] - pos[:, [k]]
            to_rest = qinv(_kabsch(rest[kids], target))
            rest[kids] = qrot(to_rest[:, None], target).mean(0)
    world = np.zeros((t, j, 4))
    local = np.zeros((t, j, 4))
    for k in range(j):
        parent_world = world[:, parents[k]] if parents[k] >= 0 else \
            np.broadcast_to([1.0, 0, 0, 0], (t, 4))
        kids = children[k]
        if len(kids) > 1:
            world[:, k] = _kabsch(rest[kids], pos[:, kids] - pos[:, [k]])
            local[:, k] = qmul(qinv(parent_world), world[:, k])
        elif len(kids) == 1:
            bone = qrot(qinv(parent_world), pos[:, kids[0]] - pos[:, k])
            local[:, k] = qbetween(np.broadcast_to(rest[kids[0]], bone.shape), bone)
            world[:, k] = qmul(parent_world, local[:, k])
        else:
            local[:, k] = [1.0, 0, 0, 0]
            world[:, k] = parent_world
    euler = np.degrees(quat_to_euler(local, rotation_order))
    euler = np.degrees(np.unwrap(np.radians(euler), axis=0))
    rot_channels = tuple(f"{a}rotation" for a in rotation_order.lower())
    motion = np.concatenate([pos[:, 0], euler.reshape(t, -1)], axis=1)
    end_parents = [names.index(n) for n in _SMPL_END_SITES]
    return BVH(joint_names=names, parents=parents, offsets=np.vstack([[0.0, 0, 0], rest[1:]]),
               channels=[("xposition", "yposition", "zposition") + rot_channels] +
               [rot_channels] * (j - 1),
               end_site_parents=np.array(end_parents),
               end_site_offsets=np.array(list(_SMPL_END_SITES.values())),
               frame_time=1.0 / fps, motion=motion)


def write_bvh(path: str | Path, joints: np.ndarray, fps: float = 20.0,
              rotation_order: str = "zyx") -> Path:
    """Write (T, 22, 3) HumanML3D joint positions (metres, Y up) as a BVH on the SMPL
    hierarchy (see `smpl_bvh_from_joints`); Blender and other BVH tools open it.

    Returns:
        The path written.
    """
    return save_bvh(smpl_bvh_from_joints(joints, fps=fps, rotation_order=rotation_order), path)


def bvh_to_humanml3d_order(bvh: BVH) -> np.ndarray:
    """(T, 22, 3) positions of a BVH written by `write_bvh`, in HumanML3D joint order."""
    index = [bvh.joint_index(name) for name, _, _, _ in
             sorted(SMPL_BVH_JOINTS, key=lambda row: row[1])]
    return bvh.global_positions()[:, index]
