"""Physical plausibility checks on joint positions, for data and for generated motion alike.

Every function takes joints (T, J, 3) in the skeleton's unit, Y up (a HumanML3D skeleton in
metres unless another is given; KIT-ML joints are millimetres) and returns plain numbers or
small dataclasses in metres, so tests, benchmarks and the evaluation threshold every dataset
alike. Speeds use the skeleton's frame rate (20 fps for HumanML3D, 12.5 for KIT-ML).

Conventions the bend checks rely on: the left hip minus the right hip points to the body's
left, and the body faces `up x (right - left)`, as the HumanML3D facing rule defines it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mogeflow.motion.features import foot_contacts
from mogeflow.motion.skeleton import Skeleton, get_skeleton

UP = np.array([0.0, 1.0, 0.0])


def _joints(joints: np.ndarray, skeleton: Skeleton, min_frames: int = 1) -> np.ndarray:
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (skeleton.num_joints, 3):
        raise ValueError(f"joints must have shape (T, {skeleton.num_joints}, 3) for skeleton "
                         f"{skeleton.name!r}, got {joints.shape}")
    if joints.shape[0] < min_frames:
        raise ValueError(f"need at least {min_frames} frames, got {joints.shape[0]}")
    return joints


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


@dataclass(frozen=True)
class BoneLengthDrift:
    """How much bone lengths change over a clip (metres, and relative to each bone's mean).

    max_abs: largest (max - min) length of any bone; max_rel: the same divided by that bone's
    mean length; worst_bone: the joint index the worst bone ends at.
    """

    max_abs: float
    max_rel: float
    worst_bone: int


def bone_length_drift(joints: np.ndarray, skeleton: str | Skeleton = "humanml3d",
                      ) -> BoneLengthDrift:
    """(T, J, 3) -> the spread of every bone's length over the frames."""
    skeleton = get_skeleton(skeleton)
    lengths = skeleton.bone_lengths_of(_joints(joints, skeleton)) * skeleton.unit_scale
    spread = lengths.max(0) - lengths.min(0)
    rel = spread / np.maximum(lengths.mean(0), 1e-9)
    worst = int(np.argmax(rel))
    return BoneLengthDrift(float(spread.max()), float(rel.max()), worst + 1)


@dataclass(frozen=True)
class GroundPenetration:
    """min_height: lowest joint height of the clip (negative = below the floor, metres);
    frames_below: fraction of frames with some joint below `tolerance`."""

    min_height: float
    frames_below: float


def ground_penetration(joints: np.ndarray, skeleton: str | Skeleton = "humanml3d",
                       tolerance: float = -0.02) -> GroundPenetration:
    """(T, J, 3) -> how far the body goes below the floor plane y = 0 (`tolerance` in metres)."""
    skeleton = get_skeleton(skeleton)
    heights = _joints(joints, skeleton)[..., 1] * skeleton.unit_scale
    lowest = heights.min(axis=1)
    return GroundPenetration(float(lowest.min()), float((lowest < tolerance).mean()))


@dataclass(frozen=True)
class FootSkating:
    """Horizontal slide of foot joints while flagged in contact (metres per frame).

    mean_slide: mean over all (foot joint, frame) pairs flagged in contact (0 when none are);
    max_slide: the largest such slide; contact_fraction: share of pairs flagged in contact.
    """

    mean_slide: float
    max_slide: float
    contact_fraction: float


def foot_skating(joints: np.ndarray, skeleton: str | Skeleton = "humanml3d",
                 contacts: np.ndarray | None = None,
                 max_height: float | None = None) -> FootSkating:
    """(T, J, 3) -> the slide of feet that are flagged as planted.

    Args:
        joints: positions; the foot joints are the skeleton's (ankle, toe) of each side.
        contacts: flags for (left ankle, left toe, right ankle, right toe) per step (T-1, 4)
            or per frame (T, 4), e.g. the last four dims of features stored beside
            `new_joints` (frame t's flag describes the step t -> t+1). Default: the
            HumanML3D rule (squared displacement to the next frame below the skeleton's
            contact threshold).
        max_height: if given, a joint only counts as in contact when it is also at most this
            high (metres), the usual extra condition for generated motion.
    Contacts are judged in the skeleton's unit (its `contact_threshold`); slides are metres.
    """
    skeleton = get_skeleton(skeleton)
    joints = _joints(joints, skeleton, min_frames=2)
    if contacts is None:
        contacts = foot_contacts(joints, skeleton)
    contacts = np.asarray(contacts) > 0.5
    if contacts.shape == (len(joints), 4):
        contacts = contacts[:-1]
    if contacts.shape != (len(joints) - 1, 4):
        raise ValueError(f"contacts must have shape ({len(joints) - 1}, 4) or ({len(joints)}, 4) "
                         f"for {len(joints)} frames, got {contacts.shape}")
    feet = list(skeleton.left_foot) + list(skeleton.right_foot)
    step = joints[1:, feet] - joints[:-1, feet]
    slide = np.linalg.norm(step[..., [0, 2]], axis=-1) * skeleton.unit_scale
    if max_height is not None:
        contacts = contacts & (joints[:-1, feet, 1] * skeleton.unit_scale <= max_height)
    if not contacts.any():
        return FootSkating(0.0, 0.0, 0.0)
    flagged = slide[contacts]
    return FootSkating(float(flagged.mean()), float(flagged.max()), float(contacts.mean()))


@dataclass(frozen=True)
class BendCheck:
    """Knee and elbow bend directions.

    knee_min / elbow_min: the lowest bend score (see `bend_scores`) over the frames where the
    joint is flexed (1.0 when never flexed); scores below `KNEE_MIN_SCORE` /
    `ELBOW_MIN_SCORE` bend the wrong way;
    wrong_frames: fraction of frames where some knee or elbow bends the wrong way.
    """

    knee_min: float
    elbow_min: float
    wrong_frames: float


# A knee's bend score is its hinge axis projected on the pelvis's left axis; thigh rotation
# keeps a human knee well above this. An elbow's score is how far its forearm bends away from
# pointing behind the body, which only an impossible humerus twist reaches.
KNEE_MIN_SCORE = -0.2
ELBOW_MIN_SCORE = -0.6
# Joints straighter than this (degrees of flexion) have no meaningful bend direction.
MIN_FLEXION_DEG = 15.0


def _flexion(upper: np.ndarray, lower: np.ndarray) -> np.ndarray:
    cos = (_unit(upper) * _unit(lower)).sum(-1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def bend_scores(joints: np.ndarray, skeleton: str | Skeleton = "humanml3d",
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(T, 22, 3) -> knee scores (T, 2), knee flexed (T, 2), elbow scores (T, 2), elbow flexed.

    Knee (left, right): unit(thigh x shin) . pelvis-left axis; a human knee gives ~ +1.
    Elbow: the forward component of the forearm's bend direction (its part orthogonal to the
    upper arm) in the chest's facing frame; a forearm folding straight back (-1) needs an
    impossible humerus twist. An upper arm raised above the horizontal scores 1 (hands go
    behind the head naturally there).
    Only the HumanML3D joint layout is supported.
    """
    skeleton = get_skeleton(skeleton)
    if skeleton.name != "humanml3d":
        raise ValueError(f"bend checks know the HumanML3D joint layout only, got {skeleton.name!r}")
    j = _joints(joints, skeleton)
    left_axis = _unit(j[:, 1] - j[:, 2])
    knees = []
    knee_flexed = []
    for hip, knee, ankle in ((1, 4, 7), (2, 5, 8)):
        thigh, shin = j[:, knee] - j[:, hip], j[:, ankle] - j[:, knee]
        knees.append((_unit(np.cross(thigh, shin)) * left_axis).sum(-1))
        knee_flexed.append(_flexion(thigh, shin) > MIN_FLEXION_DEG)

    across = (j[:, 17] - j[:, 16])
    forward = _unit(np.cross(UP, across))
    elbows = []
    elbow_flexed = []
    for shoulder, elbow, wrist in ((16, 18, 20), (17, 19, 21)):
        upper, fore = j[:, elbow] - j[:, shoulder], j[:, wrist] - j[:, elbow]
        u = _unit(upper)
        bend = _unit(fore - (fore * u).sum(-1, keepdims=True) * u)
        score = np.where(u[:, 1] > 0.0, 1.0, (bend * forward).sum(-1))
        elbows.append(score)
        elbow_flexed.append(_flexion(upper, fore) > MIN_FLEXION_DEG)
    return (np.stack(knees, -1), np.stack(knee_flexed, -1), np.stack(elbows, -1),
            np.stack(elbow_flexed, -1))


def bend_directions(joints: np.ndarray, skeleton: str | Skeleton = "humanml3d") -> BendCheck:
    """(T, 22, 3) -> whether knees and elbows bend only the human way (see `bend_scores`)."""
    knee, knee_flexed, elbow, elbow_flexed = bend_scores(joints, skeleton)
    knee_on = np.where(knee_flexed, knee, 1.0)
    elbow_on = np.where(elbow_flexed, elbow, 1.0)
    wrong = (knee_on < KNEE_MIN_SCORE).any(-1) | (elbow_on < ELBOW_MIN_SCORE).any(-1)
    return BendCheck(float(knee_on.min()), float(elbow_on.min()), float(wrong.mean()))


def root_speed(joints: np.ndarray, skeleton: str | Skeleton = "humanml3d") -> np.ndarray:
    """(T, J, 3) -> (T-1,) horizontal speed of the root joint, metres per second."""
    skeleton = get_skeleton(skeleton)
    joints = _joints(joints, skeleton, min_frames=2)
    step = np.diff(joints[:, 0, [0, 2]], axis=0)
    return np.linalg.norm(step, axis=-1) * skeleton.fps * skeleton.unit_scale


def mean_root_speed(joints: np.ndarray, start: int = 0, end: int | None = None,
                    skeleton: str | Skeleton = "humanml3d") -> float:
    """Average horizontal root speed (m/s) from frame `start` to `end`: net path length / time."""
    speeds = root_speed(np.asarray(joints)[start:end], skeleton)
    return float(speeds.mean())


@dataclass(frozen=True)
class JointJump:
    """max_step: the largest displacement of any joint between two frames (metres);
    frame, joint: where it happens (displacement from `frame` to `frame + 1`)."""

    max_step: float
    frame: int
    joint: int


def joint_jumps(joints: np.ndarray, skeleton: str | Skeleton = "humanml3d") -> JointJump:
    """(T, J, 3) -> the largest per-frame joint displacement, and where it happens."""
    skeleton = get_skeleton(skeleton)
    joints = _joints(joints, skeleton, min_frames=2)
    step = np.linalg.norm(np.diff(joints, axis=0), axis=-1) * skeleton.unit_scale
    frame, joint = np.unravel_index(int(np.argmax(step)), step.shape)
    return JointJump(float(step[frame, joint]), int(frame), int(joint))
