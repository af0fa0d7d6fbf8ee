"""The procedural body: per-frame pose tracks -> bone rotations -> FK -> joints (T, 22, 3).

A pose is driven by a few readable tracks (`PoseTracks`): the pelvis position and heading,
pelvis and spine angles, ankle targets and foot angles in the world (so planted feet stay
exactly where they were put), and wrist targets in the chest frame. Legs and arms are solved
with analytic two-bone IK, knees toward the toes and elbows toward their pole, which keeps
every knee and elbow bending the human way. The bone directions become rotations and go
through `mogeflow.motion.kinematics.forward_kinematics` (normal parent hierarchy) with the
uniform HumanML3D bone lengths, so bone lengths are exact by construction.

Frames: x is the body's left, y up, z forward (HumanML3D's facing rule); angles in radians.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from mogeflow.motion import HUMANML3D
from mogeflow.motion import rotations as R
from mogeflow.motion.kinematics import forward_kinematics

SKELETON = HUMANML3D
LENGTHS = SKELETON.bone_lengths
PARENTS = np.array(SKELETON.parents)

# Neutral bone directions of the torso in the pelvis / chest frames (mean upright adult
# posture, from the official sample clip's heading-frame bone directions, made symmetric).
HIP_DIR = {1: (0.56, -0.82, -0.05), 2: (-0.56, -0.82, -0.05)}
SPINE_DIRS = {3: (0.0, 0.98, -0.18), 6: (0.0, 0.97, 0.22), 9: (0.0, 0.85, 0.5)}
NECK_DIR = (0.0, 0.95, 0.3)
COLLAR_DIR = {13: (0.5, 0.84, 0.15), 14: (-0.5, 0.84, 0.15)}
SHOULDER_DIR = {16: (0.97, -0.06, 0.1), 17: (-0.97, -0.06, 0.1)}
HEAD_DIR = (0.0, 0.6, 0.8)

# Height of the ankle joint over the floor with the foot flat, and the flat foot's downward
# pitch (toe joint about 1.5 cm over the floor, as in processed HumanML3D clips).
ANKLE_HEIGHT = 0.065
FLAT_PITCH = 0.34
# Share of the spine bend each spine bone takes (spine1, spine2, spine3).
SPINE_SHARE = (0.35, 0.35, 0.3)
# Legs never stretch beyond this fraction of their length (a locked knee looks robotic and
# an unreachable target would drag the foot).
MAX_LEG_REACH = 0.985

LEGS = ((1, 4, 7, 10), (2, 5, 8, 11))  # (hip, knee, ankle, toe): left, right
ARMS = ((16, 18, 20), (17, 19, 21))    # (shoulder, elbow, wrist): left, right


def leg_length(side: int) -> float:
    hip, knee, ankle, _ = LEGS[side]
    return float(LENGTHS[knee] + LENGTHS[ankle])


def arm_lengths(side: int) -> tuple[float, float]:
    _, elbow, wrist = ARMS[side]
    return float(LENGTHS[elbow]), float(LENGTHS[wrist])


@dataclass
class PoseTracks:
    """Everything that drives one clip, frame by frame (T frames).

    root: (T, 3) pelvis position; heading: (T,) yaw (0 faces +z, positive turns left);
    pelvis: (T, 3) pelvis (pitch forward, roll to the right, yaw relative to heading);
    spine: (T, 3) total spine bend (pitch forward, roll, yaw), spread over three bones;
    head: (T, 2) neck pitch and head yaw;
    ankle: (2, T, 3) world ankle targets (left, right); foot_pitch: (2, T) downward pitch of
    the ankle->toe bone; foot_yaw: (2, T) foot heading;
    wrist: (2, T, 3) wrist targets relative to the shoulder, chest frame; elbow_pole: (2, T, 3)
    the side the elbow goes to, chest frame.
    """

    root: np.ndarray
    heading: np.ndarray
    pelvis: np.ndarray
    spine: np.ndarray
    head: np.ndarray
    ankle: np.ndarray
    foot_pitch: np.ndarray
    foot_yaw: np.ndarray
    wrist: np.ndarray
    elbow_pole: np.ndarray

    @classmethod
    def neutral(cls, num_frames: int) -> PoseTracks:
        """A person standing upright at the origin facing +z, arms hanging."""
        t = num_frames
        tracks = cls(
            root=np.zeros((t, 3)), heading=np.zeros(t), pelvis=np.zeros((t, 3)),
            spine=np.zeros((t, 3)), head=np.zeros((t, 2)), ankle=np.zeros((2, t, 3)),
            foot_pitch=np.full((2, t), FLAT_PITCH), foot_yaw=np.zeros((2, t)),
            wrist=np.zeros((2, t, 3)), elbow_pole=np.zeros((2, t, 3)))
        for side in (0, 1):
            wrist, pole = arm_pose(side, np.array([0.05]), np.array([0.08]), np.array([0.25]))
            tracks.wrist[side], tracks.elbow_pole[side] = wrist, pole
        return tracks

    @property
    def num_frames(self) -> int:
        return len(self.heading)

    def copy(self) -> PoseTracks:
        return PoseTracks(**{f.name: getattr(self, f.name).copy() for f in fields(self)})


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def axis_quat(axis: int, angle: np.ndarray) -> np.ndarray:
    """(T,) angles about the x/y/z axis (0/1/2) -> (T, 4) quaternions."""
    q = np.zeros(np.shape(angle) + (4,))
    q[..., 0] = np.cos(np.asarray(angle) / 2)
    q[..., 1 + axis] = np.sin(np.asarray(angle) / 2)
    return q


def yaw_pitch_roll(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Ry(yaw) Rx(pitch) Rz(-roll): pitch leans forward, roll leans to the body's right."""
    return R.qmul(R.qmul(axis_quat(1, yaw), axis_quat(0, pitch)), axis_quat(2, -roll))


def arm_pose(side: int, flex: np.ndarray, abduct: np.ndarray, elbow: np.ndarray,
             twist: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Shoulder and elbow angles (T,) -> wrist target and elbow pole (T, 3), chest frame.

    flex raises the upper arm forward, abduct raises it sideways (away from the body), elbow
    bends the forearm toward the front of the upper arm, twist rotates the upper arm
    outward (external rotation: with the arm out to the side, the hand turns up). All in
    radians; 0 = hanging straight.
    """
    outward = 1.0 if side == 0 else -1.0
    flex, abduct, elbow = (np.asarray(a, dtype=np.float64) for a in (flex, abduct, elbow))
    twist = np.broadcast_to(np.asarray(twist, dtype=np.float64), flex.shape)
    shoulder_rot = R.qmul(axis_quat(2, outward * abduct), axis_quat(0, -flex))
    down = np.broadcast_to([0.0, -1.0, 0.0], flex.shape + (3,))
    front = np.broadcast_to([0.0, 0.0, 1.0], flex.shape + (3,))
    upper = R.qrot(shoulder_rot, down)
    bend = R.qrot(shoulder_rot, front)
    bend = R.qrot(R.axis_angle_to_quat(upper * (-outward * twist)[..., None]), bend)
    fore = np.cos(elbow)[..., None] * upper + np.sin(elbow)[..., None] * bend
    a, b = arm_lengths(side)
    # The elbow sits opposite the bend: robust even when the arm is nearly straight and the
    # wrist target wobbles across the upper arm's line.
    return upper * a + fore * b, upper - bend


def two_bone_ik(start: np.ndarray, target: np.ndarray, a: float, b: float, pole: np.ndarray,
                max_reach: float = 0.9995) -> tuple[np.ndarray, np.ndarray]:
    """Two-bone chain from `start` toward `target` (T, 3); returns middle and end joints.

    The middle joint lies on the side of the start->target line that `pole` (T, 3) points to;
    targets beyond `max_reach` of the chain length are pulled in along the line.
    """
    d = target - start
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    direction = d / np.maximum(dist, 1e-9)
    dist = np.clip(dist, abs(a - b) + 1e-4, (a + b) * max_reach)
    cos_a = np.clip((a * a + dist ** 2 - b * b) / (2 * a * dist), -1.0, 1.0)
    perp = pole - (pole * direction).sum(-1, keepdims=True) * direction
    perp = _unit(perp)
    middle = start + a * (cos_a * direction + np.sqrt(1 - cos_a ** 2) * perp)
    return middle, start + dist * direction


def _rotation_onto(rest: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Shortest-arc quaternions (T, 4) taking a rest direction (3,) onto directions (T, 3)."""
    rest = np.broadcast_to(rest, direction.shape)
    q = R.qbetween(rest, direction)
    opposite = (rest * direction).sum(-1) < -1 + 1e-9
    if opposite.any():
        helper = np.array([0.0, 0.0, 1.0]) if abs(rest[0, 2]) < 0.9 else np.array([1.0, 0, 0])
        axis = _unit(np.cross(rest[0], helper))
        q[opposite] = np.concatenate([[0.0], axis])
    return q


def pelvis_rotation(tracks: PoseTracks) -> np.ndarray:
    p = tracks.pelvis
    return yaw_pitch_roll(tracks.heading + p[:, 2], p[:, 0], p[:, 1])


def hip_positions(tracks: PoseTracks) -> np.ndarray:
    """(2, T, 3) hip joint positions (left, right) implied by the pelvis tracks."""
    rot = pelvis_rotation(tracks)
    return np.stack([tracks.root + R.qrot(rot, np.array(HIP_DIR[j]) / np.linalg.norm(
        HIP_DIR[j]) * LENGTHS[j]) for j in (1, 2)])


def fit_pelvis_height(tracks: PoseTracks, sigma: float = 1.5) -> None:
    """Lower the pelvis wherever an ankle target is out of the leg's reach (in place).

    The drop is spread smoothly in time (a running maximum, then a Gaussian), so the body
    sinks into long steps instead of dragging a planted foot.
    """
    from scipy.ndimage import gaussian_filter1d, maximum_filter1d

    hips = hip_positions(tracks)
    drop = np.zeros(tracks.num_frames)
    for side in (0, 1):
        reach = leg_length(side) * MAX_LEG_REACH
        d = tracks.ankle[side] - hips[side]
        horizontal = np.minimum(np.linalg.norm(d[:, [0, 2]], axis=-1), reach - 1e-3)
        highest = tracks.ankle[side, :, 1] + np.sqrt(reach ** 2 - horizontal ** 2)
        drop = np.maximum(drop, hips[side, :, 1] - highest)
    if drop.max() <= 0:
        return
    radius = int(np.ceil(2 * sigma))
    drop = gaussian_filter1d(maximum_filter1d(drop, 2 * radius + 1, mode="nearest"), sigma,
                             mode="nearest")
    tracks.root[:, 1] -= np.maximum(drop, 0.0)


def _dir(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def pose_joints(tracks: PoseTracks) -> tuple[np.ndarray, np.ndarray]:
    """Tracks -> joint positions (T, 22, 3) via bone rotations and FK, plus the rotations.

    Returns (joints, local_rotations (T, 22, 4)); the rotations follow
    `forward_kinematics(..., official=False)` with the uniform HumanML3D offsets.
    """
    t = tracks.num_frames
    pos = np.zeros((t, 22, 3))
    pos[:, 0] = tracks.root
    pelvis_rot = pelvis_rotation(tracks)
    for j, d in HIP_DIR.items():
        pos[:, j] = tracks.root + R.qrot(pelvis_rot, _dir(d) * LENGTHS[j])
    frame = pelvis_rot
    parent = 0
    for k, j in enumerate((3, 6, 9)):
        pos[:, j] = pos[:, parent] + R.qrot(frame, _dir(SPINE_DIRS[j]) * LENGTHS[j])
        share = SPINE_SHARE[k]
        bend = yaw_pitch_roll(tracks.spine[:, 2] * share, tracks.spine[:, 0] * share,
                              tracks.spine[:, 1] * share)
        frame = R.qmul(frame, bend)
        parent = j
    chest = frame
    pos[:, 12] = pos[:, 9] + R.qrot(chest, _dir(NECK_DIR) * LENGTHS[12])
    head_rot = R.qmul(chest, R.qmul(axis_quat(1, tracks.head[:, 1]),
                                    axis_quat(0, tracks.head[:, 0])))
    pos[:, 15] = pos[:, 12] + R.qrot(head_rot, _dir(HEAD_DIR) * LENGTHS[15])
    for collar, shoulder in ((13, 16), (14, 17)):
        pos[:, collar] = pos[:, 9] + R.qrot(chest, _dir(COLLAR_DIR[collar]) * LENGTHS[collar])
        pos[:, shoulder] = pos[:, collar] + R.qrot(chest, _dir(SHOULDER_DIR[shoulder])
                                                   * LENGTHS[shoulder])

    for side, (hip, knee, ankle, toe) in enumerate(LEGS):
        yaw = tracks.foot_yaw[side]
        toes_forward = np.stack([np.sin(yaw), np.zeros(t), np.cos(yaw)], -1)
        # The knee is a hinge about the foot's left axis: it goes to d x left for any leg
        # direction d (forward for a standing leg, up for a kick, down-forward when swinging back).
        hinge = np.stack([np.cos(yaw), np.zeros(t), -np.sin(yaw)], -1)
        knee_pole = np.cross(tracks.ankle[side] - pos[:, hip], hinge)
        pos[:, knee], pos[:, ankle] = two_bone_ik(
            pos[:, hip], tracks.ankle[side], LENGTHS[knee], LENGTHS[ankle], knee_pole)
        pitch = tracks.foot_pitch[side]
        foot = np.cos(pitch)[:, None] * toes_forward + np.stack(
            [np.zeros(t), -np.sin(pitch), np.zeros(t)], -1)
        pos[:, toe] = pos[:, ankle] + foot * LENGTHS[toe]

    for side, (shoulder, elbow, wrist) in enumerate(ARMS):
        target = pos[:, shoulder] + R.qrot(chest, tracks.wrist[side])
        pole = R.qrot(chest, tracks.elbow_pole[side])
        pos[:, elbow], pos[:, wrist] = two_bone_ik(
            pos[:, shoulder], target, LENGTHS[elbow], LENGTHS[wrist], pole)

    global_rot = np.zeros((t, 22, 4))
    global_rot[:, 0] = axis_quat(1, tracks.heading)
    for j in range(1, 22):
        bone = _unit(pos[:, j] - pos[:, PARENTS[j]])
        global_rot[:, j] = _rotation_onto(SKELETON.rest_directions[j], bone)
    local = R.qmul(R.qinv(global_rot[:, PARENTS]), global_rot)
    local[:, 0] = global_rot[:, 0]
    joints = forward_kinematics(local, tracks.root, SKELETON, official=False)
    return joints, local
