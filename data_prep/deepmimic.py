"""DeepMimic reference clips -> HumanML3D 22-joint motions.

A DeepMimic clip (as shipped with pybullet) is JSON ``{"Loop": "wrap"|"none", "Frames": [...]}``
with 44 numbers per frame: the frame's duration dt, root position (3), root quaternion
(w, x, y, z), then chest, neck, right hip, right knee, right ankle, right shoulder, right elbow,
left hip, left knee, left ankle, left shoulder, left elbow; spherical joints as quaternions
(w, x, y, z), knees and elbows as one angle (radians) about their URDF axis. Y is up, metres;
the character faces +X. The body is `humanoid.urdf`, whose joint origins are the bone offsets
at 4x scale (pybullet loads it with ``globalScaling=0.25``; `URDF_SCALE` undoes it, and the
clips' standing root height of 0.85 m against the scaled 0.88 m hip-to-sole leg confirms it).

Forward kinematics (p = position, R = rotation, o = URDF joint origin in the parent's frame):
p_child = p_parent + R_parent o_child, R_child = R_parent q_child.

Mapping onto the 22 HumanML3D joints. Taken as they are: pelvis (root), hips, knees, ankles,
neck, shoulders, elbows, wrists (the URDF's fixed wrist joints). Placed by rule, each rigidly
attached to one DeepMimic body so every bone keeps a constant length:
- spine2 (6) at the chest joint, the torso's only articulation;
- spine1 (3) on the root->chest bone and spine3 (9) on the chest->neck bone, at the SMPL
  template's length ratios (spine1 at |pelvis-spine1| / |pelvis-spine2| of the way, spine3 at
  |spine2-spine3| / |spine2-neck|);
- collars (13, 14) at (spine3 + neck + 2 shoulder) / 4 in the chest's frame, a weighting that
  reproduces the SMPL template's collar within 1 cm;
- head (15) halfway from the neck joint to the centre of the URDF's head sphere;
- feet (10, 11, the SMPL toe-base joints) at the ball of the foot: three quarters of the way
  from the centre of the URDF's foot box to its front, at the box's mid height.

Looping clips (``"Loop": "wrap"``) end where they start, up to a move of the root in the
ground plane and a turn about the vertical; `tile_cycles` repeats such a clip with that
offset accumulated, so a 1.3 s walk cycle becomes a walk of any length. By default clips are
tiled to at least 2 s (the 40 frames HumanML3D loaders require). Then everything is
resampled to 20 fps (slerp on the joint rotations, linear on the root) and FK runs.

Command line: ``python -m data_prep.deepmimic IN_DIR OUT_DIR [--captions captions.csv]
[--overwrite] [--strict]`` (without --captions, each clip gets three captions from its action
label, the file name). A clip that cannot be read is skipped with a warning naming it and
listed in conversion.json (exit status: see `data_prep.humanml3d_folder`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from data_prep.captions import action_captions
from data_prep.humanml3d_folder import (
    TARGET_FPS,
    CaptionSpan,
    ConvertedClip,
    FolderConversion,
    add_output_arguments,
    caption_problems,
    finish_conversion,
    read_captions_csv,
    skip_record,
    warn_skipped,
)
from mogeflow.configs import check_output_folder
from mogeflow.motion.rotations import axis_angle_to_quat, normalize, qinv, qmul, qrot
from mogeflow.motion.smpl_bvh import SMPL_BVH_JOINTS

URDF_SCALE = 0.25
# The frame layout after dt, root position and root quaternion.
JOINT_ORDER = ("chest", "neck", "right_hip", "right_knee", "right_ankle", "right_shoulder",
               "right_elbow", "left_hip", "left_knee", "left_ankle", "left_shoulder",
               "left_elbow")
REVOLUTE = ("right_knee", "right_elbow", "left_knee", "left_elbow")
FRAME_WIDTH = 1 + 3 + 4 + sum(1 if j in REVOLUTE else 4 for j in JOINT_ORDER)  # 44

# Action label of each shipped clip, from its file name (the captions key).
ACTIONS = {
    "humanoid3d_backflip": "backflip", "humanoid3d_cartwheel": "cartwheel",
    "humanoid3d_crawl": "crawl", "humanoid3d_dance_a": "dance", "humanoid3d_dance_b": "dance",
    "humanoid3d_getup_facedown": "get up face down", "humanoid3d_getup_faceup": "get up face up",
    "humanoid3d_jump": "jump", "humanoid3d_kick": "kick", "humanoid3d_punch": "punch",
    "humanoid3d_roll": "roll", "humanoid3d_run": "run", "humanoid3d_spin": "spin",
    "humanoid3d_spinkick": "spin kick", "humanoid3d_walk": "walk",
    "walker_0walk_forward": "walk forward", "walker_turn_left0": "turn left",
    "walker_turn_left1": "turn left", "walker_turn_right0": "turn right",
    "walker_turn_right1": "turn right",
}


@dataclass(frozen=True)
class DeepMimicBody:
    """The URDF body in metres.

    Attributes:
        parents: joint name -> parent joint name ("root" for the root's children).
        offsets: joint name -> (3,) origin in the parent's frame (incl. the wrists).
        axes: revolute joint name -> (3,) unit rotation axis.
        head_centre: (3,) centre of the head sphere in the neck's frame.
        foot_centre, foot_size: (3,) centre and size of the foot box in the ankle's frame.
    """

    parents: dict[str, str]
    offsets: dict[str, np.ndarray]
    axes: dict[str, np.ndarray]
    head_centre: np.ndarray
    foot_centre: np.ndarray
    foot_size: np.ndarray


def _xyz(element: ET.Element | None, attribute: str, where: str) -> np.ndarray:
    if element is None or element.get(attribute) is None:
        raise ValueError(f"humanoid URDF: {where} has no {attribute}")
    return np.array([float(v) for v in element.get(attribute).split()])


def read_urdf_body(path: str | Path) -> DeepMimicBody:
    """Read the DeepMimic humanoid URDF (joint origins, knee/elbow axes, head and foot shapes).

    Raises:
        ValueError: a joint or shape the DeepMimic clips need is missing.
    """
    path = Path(path)
    # The shipped file ends with a NUL byte after </robot>, which XML parsers reject.
    robot = ET.fromstring(path.read_bytes().rstrip(b"\x00 \t\r\n"))
    parents, offsets, axes = {}, {}, {}
    link_parent = {}
    for joint in robot.iter("joint"):
        name = joint.get("name")
        parent = joint.find("parent").get("link")
        child = joint.find("child").get("link")
        link_parent[child] = parent
        if name == "root":
            continue
        parents[name] = parent
        offsets[name] = _xyz(joint.find("origin"), "xyz", f"joint {name}") * URDF_SCALE
        if joint.get("type") == "revolute":
            axes[name] = normalize(_xyz(joint.find("axis"), "xyz", f"joint {name}"))
    needed = set(JOINT_ORDER) | {"right_wrist", "left_wrist"}
    missing = sorted(needed - set(offsets))
    if missing:
        raise ValueError(f"{path}: the DeepMimic humanoid needs joints {missing}")
    missing_axes = sorted(set(REVOLUTE) - set(axes))
    if missing_axes:
        raise ValueError(f"{path}: joints {missing_axes} must be revolute with an axis")

    def shape(link: str, kind: str) -> ET.Element:
        for node in robot.iter("link"):
            if node.get("name") == link:
                collision = node.find("collision")
                if collision is not None and collision.find(f"geometry/{kind}") is not None:
                    return collision
        raise ValueError(f"{path}: link {link!r} needs a {kind} collision shape")

    head = shape("neck", "sphere")
    foot = shape("right_ankle", "box")
    return DeepMimicBody(
        parents=parents, offsets=offsets, axes=axes,
        head_centre=_xyz(head.find("origin"), "xyz", "neck sphere") * URDF_SCALE,
        foot_centre=_xyz(foot.find("origin"), "xyz", "foot box") * URDF_SCALE,
        foot_size=_xyz(foot.find("geometry/box"), "size", "foot box") * URDF_SCALE)


@dataclass(frozen=True)
class DeepMimicClip:
    """A clip as rotations: frame times, root path and per-joint quaternions.

    Attributes:
        name: file stem.
        loop: the clip is a cycle ("wrap").
        times: (N,) seconds of each frame from 0.
        root_position: (N, 3) metres.
        rotations: (N, 13, 4) root (world) then `JOINT_ORDER` (local) quaternions (w, x, y, z);
            knees and elbows converted from their angle about the URDF axis.
        repetitions: how many cycles of the source the clip holds (after `tile_cycles`).
    """

    name: str
    loop: bool
    times: np.ndarray
    root_position: np.ndarray
    rotations: np.ndarray
    repetitions: int = 1

    @property
    def duration(self) -> float:
        return float(self.times[-1])


def read_deepmimic_clip(path: str | Path, body: DeepMimicBody) -> DeepMimicClip:
    """Parse one DeepMimic motion file.

    Raises:
        ValueError: not UTF-8 JSON, no Frames, frames of the wrong width, non-finite numbers,
            fewer than 2 frames, or negative durations (the message names the frame).
    """
    path = Path(path)
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as err:
        raise ValueError(f"{path} is not a DeepMimic JSON motion file: not UTF-8 text (byte "
                         f"{err.start} is {err.object[err.start:err.start + 1]!r})") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not a DeepMimic JSON motion file: {err}") from None
    if not isinstance(data, dict) or "Frames" not in data:
        raise ValueError(f"{path}: a DeepMimic motion needs a 'Frames' list")
    frames = data["Frames"]
    if not isinstance(frames, list) or len(frames) < 2:
        raise ValueError(f"{path}: need at least 2 frames")
    for i, frame in enumerate(frames):
        if not isinstance(frame, list) or len(frame) != FRAME_WIDTH:
            width = len(frame) if isinstance(frame, list) else type(frame).__name__
            raise ValueError(f"{path}: frame {i} has {width} values, DeepMimic humanoid "
                             f"frames have {FRAME_WIDTH}")
    values = np.array(frames, dtype=np.float64)
    if not np.isfinite(values).all():
        bad = int(np.nonzero(~np.isfinite(values).all(axis=1))[0][0])
        raise ValueError(f"{path}: frame {bad} holds NaN or inf")
    dt = values[:, 0]
    if np.any(dt[:-1] <= 0):
        raise ValueError(f"{path}: frame {int(np.argmax(dt[:-1] <= 0))} has a non-positive "
                         "duration")
    times = np.concatenate([[0.0], np.cumsum(dt[:-1])])
    quats = [normalize(values[:, 4:8])]
    col = 8
    for joint in JOINT_ORDER:
        if joint in REVOLUTE:
            quats.append(axis_angle_to_quat(values[:, col:col + 1] * body.axes[joint]))
            col += 1
        else:
            quats.append(normalize(values[:, col:col + 4]))
            col += 4
    return DeepMimicClip(name=path.stem, loop=data.get("Loop") == "wrap", times=times,
                         root_position=values[:, 1:4], rotations=np.stack(quats, axis=1))


def _heading(q: np.ndarray) -> np.ndarray:
    """(..., 4) root rotations -> (...,) yaw angle of the character's forward axis (+X)."""
    forward = qrot(q, np.array([1.0, 0.0, 0.0]))
    return np.arctan2(-forward[..., 2], forward[..., 0])


def _yaw(angle: float) -> np.ndarray:
    return axis_angle_to_quat(np.array([0.0, angle, 0.0]))


def close_loop(clip: DeepMimicClip) -> DeepMimicClip:
    """Make a cycle's last pose equal its first (up to the cycle's ground move and turn).

    The shipped loops do not close exactly: the last frame's joint rotations differ from the
    first frame's by 0-60 degrees (the simulator that plays them re-syncs each cycle). Each
    rotation q_i gets a correction that grows from none at the cycle start to the full
    mismatch e at its end, q_i' = q_i slerp(1, e, t_i / duration), so tiled cycles join
    without a jump; the root gets the same for what its heading turn does not explain.
    """
    turn = _yaw(float(_heading(clip.rotations[-1, 0]) - _heading(clip.rotations[0, 0])))
    first = clip.rotations[0].copy()
    first[0] = qmul(turn, first[0])
    error = qmul(qinv(clip.rotations[-1]), first)  # (13, 4): q_last e = q_first
    identity = np.broadcast_to([1.0, 0.0, 0.0, 0.0], error.shape)
    w = (clip.times / clip.duration)[:, None, None]
    correction = _slerp(np.broadcast_to(identity, clip.rotations.shape),
                        np.broadcast_to(error, clip.rotations.shape), w)
    return replace(clip, rotations=qmul(clip.rotations, correction))


def tile_cycles(clip: DeepMimicClip, min_seconds: float) -> DeepMimicClip:
    """Repeat a looping clip until it lasts at least `min_seconds` (non-looping clips and
    clips already long enough come back unchanged).

    The loop is closed first (`close_loop`); each cycle then starts where the previous one
    ended: the root moves by the cycle's ground displacement and turns by its change of
    heading, both carried into the next cycle.
    """
    if not clip.loop or clip.duration >= min_seconds:
        return clip
    cycles = math.ceil(min_seconds / clip.duration)
    clip = close_loop(clip)
    turn = _yaw(float(_heading(clip.rotations[-1, 0]) - _heading(clip.rotations[0, 0])))
    start, end = clip.root_position[0], clip.root_position[-1]
    ground = np.array([1.0, 0.0, 1.0])
    times, roots, rots = [clip.times], [clip.root_position], [clip.rotations]
    q_total = np.array([1.0, 0.0, 0.0, 0.0])
    anchor = start * ground
    for k in range(1, cycles):
        # Cycle k = cycle 0 turned k times about its start and placed at the previous end.
        anchor = anchor + qrot(q_total, (end - start) * ground)
        q_total = qmul(turn, q_total)
        root = qrot(q_total, (clip.root_position[1:] - start) * ground) + anchor
        root[:, 1] = clip.root_position[1:, 1]
        rot = clip.rotations[1:].copy()
        rot[:, 0] = qmul(np.broadcast_to(q_total, rot[:, 0].shape), rot[:, 0])
        times.append(clip.times[1:] + k * clip.duration)
        roots.append(root)
        rots.append(rot)
    return replace(clip, times=np.concatenate(times), root_position=np.concatenate(roots),
                   rotations=np.concatenate(rots), repetitions=cycles)


def _slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(..., 4), (..., 4), (..., 1) -> spherical interpolation on the shorter arc."""
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot).clip(max=1.0)
    angle = np.arccos(dot)
    small = angle < 1e-6
    sin = np.where(small, 1.0, np.sin(angle))
    a = np.where(small, 1 - w, np.sin((1 - w) * angle) / sin)
    b = np.where(small, w, np.sin(w * angle) / sin)
    return normalize(a * q0 + b * q1)


def resample_clip(clip: DeepMimicClip, fps: float = TARGET_FPS) -> DeepMimicClip:
    """Resample to a fixed rate: frames at k / fps within the clip (slerp, linear root)."""
    times = np.arange(0.0, clip.duration + 1e-9, 1.0 / fps)
    upper = np.clip(np.searchsorted(clip.times, times, side="right"), 1, len(clip.times) - 1)
    lower = upper - 1
    span = clip.times[upper] - clip.times[lower]
    w = np.clip((times - clip.times[lower]) / np.where(span > 0, span, 1.0), 0.0, 1.0)
    root = clip.root_position[lower] * (1 - w[:, None]) + clip.root_position[upper] * w[:, None]
    rots = _slerp(clip.rotations[lower], clip.rotations[upper], w[:, None, None])
    return replace(clip, times=times, root_position=root, rotations=rots)


def _spine_ratios() -> tuple[float, float]:
    """SMPL template ratios |pelvis-spine1|/|pelvis-spine2| and |spine2-spine3|/|spine2-neck|."""
    length = {row[0]: float(np.linalg.norm(row[3])) for row in SMPL_BVH_JOINTS}
    return (length["Spine"] / (length["Spine"] + length["Spine1"]),
            length["Spine2"] / (length["Spine2"] + length["Neck"]))


def humanml3d_joints(clip: DeepMimicClip, body: DeepMimicBody) -> np.ndarray:
    """FK of a clip and the mapping onto the 22 HumanML3D joints (module docstring).

    Returns:
        (N, 22, 3) metres, Y up, at the clip's frame times.
    """
    world_q = {"root": clip.rotations[:, 0]}
    pos = {"root": clip.root_position}
    for i, joint in enumerate(JOINT_ORDER, start=1):
        parent = body.parents[joint]
        pos[joint] = pos[parent] + qrot(world_q[parent], body.offsets[joint])
        world_q[joint] = qmul(world_q[parent], clip.rotations[:, i])
    for side in ("right", "left"):
        elbow = f"{side}_elbow"
        pos[f"{side}_wrist"] = pos[elbow] + qrot(world_q[elbow], body.offsets[f"{side}_wrist"])
    spine1_ratio, spine3_ratio = _spine_ratios()
    chest_q, neck_q = world_q["chest"], world_q["neck"]
    spine1 = pos["root"] + qrot(world_q["root"], spine1_ratio * body.offsets["chest"])
    spine3 = pos["chest"] + qrot(chest_q, spine3_ratio * body.offsets["neck"])
    collar = {s: (spine3 + pos["neck"] + 2 * pos[f"{s}_shoulder"]) / 4 for s in ("left", "right")}
    head = pos["neck"] + qrot(neck_q, 0.5 * body.head_centre)
    ball = body.foot_centre + np.array([0.75 * body.foot_size[0] / 2, 0.0, 0.0])
    foot = {s: pos[f"{s}_ankle"] + qrot(world_q[f"{s}_ankle"], ball) for s in ("left", "right")}
    joints = [pos["root"], pos["left_hip"], pos["right_hip"], spine1, pos["left_knee"],
              pos["right_knee"], pos["chest"], pos["left_ankle"], pos["right_ankle"], spine3,
              foot["left"], foot["right"], pos["neck"], collar["left"], collar["right"], head,
              pos["left_shoulder"], pos["right_shoulder"], pos["left_elbow"],
              pos["right_elbow"], pos["left_wrist"], pos["right_wrist"]]
    return np.stack(joints, axis=1)


def convert_clip(path: str | Path, body: DeepMimicBody, min_seconds: float = 2.0
                 ) -> tuple[np.ndarray, DeepMimicClip]:
    """One DeepMimic file -> ((T, 22, 3) joints at 20 fps, the tiled clip before resampling)."""
    clip = tile_cycles(read_deepmimic_clip(path, body), min_seconds)
    return humanml3d_joints(resample_clip(clip), body), clip


def action_of(name: str) -> str:
    """Action label of a shipped DeepMimic clip from its file stem."""
    if name not in ACTIONS:
        raise KeyError(f"no action label for DeepMimic clip {name!r}; known clips: "
                       f"{sorted(ACTIONS)} (pass --captions for others)")
    return ACTIONS[name]


def convert_folder(in_dir: str | Path, urdf: str | Path | None = None,
                   captions: dict[str, list[CaptionSpan]] | None = None,
                   min_seconds: float = 2.0) -> FolderConversion:
    """Every DeepMimic clip (``*.txt`` holding JSON frames) in a folder -> converted clips.

    Captions: from `captions` (keyed by file stem) when given, otherwise from each clip's
    action label. Clips with neither get none (the writer lists them). A clip that cannot be
    read or converted is skipped: one warning lists each such file and why, and the result's
    `skipped` holds them.

    Raises:
        FileNotFoundError: no clip in the folder. ValueError: an unusable humanoid URDF.
    """
    in_dir = Path(in_dir)
    body = read_urdf_body(urdf if urdf is not None else in_dir / "humanoid.urdf")
    paths = sorted(p for p in in_dir.glob("*.txt") if not p.name.startswith("LICENSE"))
    if not paths:
        raise FileNotFoundError(f"{in_dir} holds no DeepMimic clips (*.txt)")
    clips, skipped, frames = [], [], {}
    for path in paths:
        try:
            joints, clip = convert_clip(path, body, min_seconds)
        except (ValueError, OSError) as err:
            skipped.append(skip_record(path, err))
            continue
        frames[path.stem] = len(joints)
        if captions is not None:
            spans = captions.get(path.stem, [])
        elif path.stem in ACTIONS:
            spans = [CaptionSpan(t) for t in action_captions(ACTIONS[path.stem],
                                                             clip.repetitions)]
        else:
            spans = []
        clips.append(ConvertedClip(
            name=f"deepmimic_{path.stem}", joints=joints, captions=spans, source=str(path),
            meta={"source_fps": round(1.0 / float(np.median(np.diff(clip.times))), 3),
                  "repetitions": clip.repetitions, "loop": clip.loop}))
    warn_skipped(skipped, len(paths), "DeepMimic clips")
    return FolderConversion(clips, skipped, caption_problems(captions, frames))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m data_prep.deepmimic",
        description="Convert DeepMimic reference clips into a HumanML3D-layout folder.")
    parser.add_argument("in_dir", type=Path, help="folder of DeepMimic *.txt clips")
    parser.add_argument("out_dir", type=Path, help="output HumanML3D-layout folder")
    parser.add_argument("--captions", type=Path, help="CSV name,caption[,start,end]; default: "
                        "captions from each clip's action label")
    parser.add_argument("--urdf", type=Path, help="humanoid URDF (default IN_DIR/humanoid.urdf)")
    parser.add_argument("--min-seconds", type=float, default=2.0,
                        help="tile looping clips to at least this long (default 2)")
    add_output_arguments(parser)
    args = parser.parse_args(argv)
    try:
        inputs = tuple(p for p in (args.in_dir, args.captions, args.urdf) if p)
        check_output_folder(args.out_dir, args.overwrite, inputs)
        captions = read_captions_csv(args.captions) if args.captions else None
    except (FileExistsError, ValueError) as err:
        parser.error(str(err))
    conversion = convert_folder(args.in_dir, args.urdf, captions, args.min_seconds)
    return finish_conversion(conversion, args)


if __name__ == "__main__":
    sys.exit(main())
