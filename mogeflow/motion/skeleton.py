"""Skeleton definitions as data: joints, parents, kinematic chains, rest directions.

The HumanML3D skeleton is the first 22 SMPL joints (Y up, metres, 20 fps); KIT-ML has 21 MMM
joints (millimetres, 12.5 fps). Rest directions are the unit "raw offsets" of the standard
processing: a joint's bone points from its parent along this direction in the rest pose, and
the bone lengths of the uniform skeleton scale it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Skeleton:
    """A kinematic tree and the constants the HumanML3D feature procedure needs.

    Attributes:
        name: registry key ("humanml3d", "kit").
        joint_names: one name per joint, index order.
        parents: parent index per joint, -1 for the root.
        chains: kinematic chains, each starting at the joint it hangs from.
        rest_directions: (J, 3) unit bone directions in the rest pose.
        bone_lengths: (J,) lengths of the uniform skeleton (0 for the root).
        face_joints: (right hip, left hip, right shoulder, left shoulder).
        left_foot, right_foot: the (ankle, toe) joints whose contacts are features.
        leg_joints: two joints whose rest offsets give the leg length used to scale
            the root path during retargeting.
        contact_threshold: squared displacement per frame below which a foot is in contact.
        fps: frame rate of the dataset.
        unit_scale: metres per unit of the data (1 for HumanML3D, 0.001 for KIT).
        mirror_pairs: (left, right) joint index pairs swapped by left/right mirroring.
    """

    name: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    chains: tuple[tuple[int, ...], ...]
    rest_directions: np.ndarray = field(repr=False)
    bone_lengths: np.ndarray = field(repr=False)
    face_joints: tuple[int, int, int, int]
    left_foot: tuple[int, int]
    right_foot: tuple[int, int]
    leg_joints: tuple[int, int]
    contact_threshold: float
    fps: float
    unit_scale: float
    mirror_pairs: tuple[tuple[int, int], ...]

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def feature_dim(self) -> int:
        """Width of the HumanML3D-style feature vector: 4 + 3(J-1) + 6(J-1) + 3J + 4."""
        j = self.num_joints
        return 4 + 9 * (j - 1) + 3 * j + 4

    @property
    def rest_offsets(self) -> np.ndarray:
        """(J, 3) rest-pose offsets of the uniform skeleton: direction times bone length."""
        return self.rest_directions * self.bone_lengths[:, None]

    def joint_index(self, name: str) -> int:
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise ValueError(
                f"skeleton {self.name!r} has no joint {name!r}; joints: {list(self.joint_names)}"
            ) from None

    def mirror_permutation(self) -> np.ndarray:
        """(J,) index array that swaps every left joint with its right counterpart."""
        perm = np.arange(self.num_joints)
        for left, right in self.mirror_pairs:
            perm[left], perm[right] = right, left
        return perm

    def bone_lengths_of(self, joints: np.ndarray) -> np.ndarray:
        """(..., J, 3) joint positions -> (..., J-1) lengths of the bones to joints 1..J-1."""
        parents = np.asarray(self.parents[1:])
        return np.linalg.norm(joints[..., 1:, :] - joints[..., parents, :], axis=-1)


_HUMANML3D_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist",
)

_HUMANML3D_DIRECTIONS = np.array(
    [[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, -1, 0], [0, 1, 0],
     [0, -1, 0], [0, -1, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1], [0, 1, 0], [1, 0, 0],
     [-1, 0, 0], [0, 0, 1], [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -1, 0],
     [0, -1, 0]],
    dtype=np.float64,
)

# Bone lengths of the HumanML3D uniform skeleton (metres), measured on the official processed
# clip 012314 (every processed HumanML3D clip shares them; constant to 5e-7 over its frames).
_HUMANML3D_BONE_LENGTHS = np.array(
    [0.0, 0.103074, 0.109883, 0.131568, 0.393623, 0.390188, 0.14319, 0.432433, 0.425643,
     0.057365, 0.143382, 0.149419, 0.21936, 0.137487, 0.143383, 0.103039, 0.131614, 0.122984,
     0.25684, 0.263092, 0.266012, 0.269876],
    dtype=np.float64,
)

HUMANML3D = Skeleton(
    name="humanml3d",
    joint_names=_HUMANML3D_NAMES,
    parents=(-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19),
    chains=((0, 2, 5, 8, 11), (0, 1, 4, 7, 10), (0, 3, 6, 9, 12, 15), (9, 14, 17, 19, 21),
            (9, 13, 16, 18, 20)),
    rest_directions=_HUMANML3D_DIRECTIONS,
    bone_lengths=_HUMANML3D_BONE_LENGTHS,
    face_joints=(2, 1, 17, 16),
    left_foot=(7, 10),
    right_foot=(8, 11),
    leg_joints=(5, 8),
    contact_threshold=0.002,
    fps=20.0,
    unit_scale=1.0,
    mirror_pairs=((1, 2), (4, 5), (7, 8), (10, 11), (13, 14), (16, 17), (18, 19), (20, 21)),
)

_KIT_NAMES = (
    "root", "pelvis", "torso", "neck", "head", "right_shoulder", "right_elbow", "right_wrist",
    "left_shoulder", "left_elbow", "left_wrist", "right_hip", "right_knee", "right_ankle",
    "right_midfoot", "right_toe", "left_hip", "left_knee", "left_ankle", "left_midfoot",
    "left_toe",
)

_KIT_DIRECTIONS = np.array(
    [[0, 0, 0], [0, 1, 0], [0, 1, 0], [0, 1, 0], [0, 1, 0], [1, 0, 0], [0, -1, 0], [0, -1, 0],
     [-1, 0, 0], [0, -1, 0], [0, -1, 0], [1, 0, 0], [0, -1, 0], [0, -1, 0], [0, 0, 1],
     [0, 0, 1], [-1, 0, 0], [0, -1, 0], [0, -1, 0], [0, 0, 1], [0, 0, 1]],
    dtype=np.float64,
)

# Adult MMM proportions in millimetres (KIT-ML stores mm); users with KIT-ML retarget to the
# lengths of their own reference clip via `Skeleton.with_bone_lengths`.
_KIT_BONE_LENGTHS = np.array(
    [0.0, 40.0, 160.0, 190.0, 140.0, 200.0, 300.0, 260.0, 200.0, 300.0, 260.0, 100.0, 440.0,
     430.0, 90.0, 70.0, 100.0, 440.0, 430.0, 90.0, 70.0],
    dtype=np.float64,
)

KIT = Skeleton(
    name="kit",
    joint_names=_KIT_NAMES,
    parents=(-1, 0, 1, 2, 3, 3, 5, 6, 3, 8, 9, 0, 11, 12, 13, 14, 0, 16, 17, 18, 19),
    chains=((0, 11, 12, 13, 14, 15), (0, 16, 17, 18, 19, 20), (0, 1, 2, 3, 4), (3, 5, 6, 7),
            (3, 8, 9, 10)),
    rest_directions=_KIT_DIRECTIONS,
    bone_lengths=_KIT_BONE_LENGTHS,
    face_joints=(11, 16, 5, 8),
    left_foot=(19, 20),
    right_foot=(14, 15),
    leg_joints=(17, 18),
    contact_threshold=0.05,
    fps=12.5,
    unit_scale=0.001,
    mirror_pairs=((5, 8), (6, 9), (7, 10), (11, 16), (12, 17), (13, 18), (14, 19), (15, 20)),
)

SKELETONS: dict[str, Skeleton] = {s.name: s for s in (HUMANML3D, KIT)}


def get_skeleton(skeleton: str | Skeleton) -> Skeleton:
    """Look a skeleton up by name ("humanml3d", "t2m", "kit"), or pass one through."""
    if isinstance(skeleton, Skeleton):
        return skeleton
    key = {"t2m": "humanml3d", "kit-ml": "kit", "kitml": "kit"}.get(str(skeleton).lower(),
                                                                    str(skeleton).lower())
    if key not in SKELETONS:
        raise ValueError(
            f"unknown skeleton {skeleton!r}; known skeletons: {sorted(SKELETONS)} "
            "(or pass a mogeflow.motion.Skeleton)"
        )
    return SKELETONS[key]
