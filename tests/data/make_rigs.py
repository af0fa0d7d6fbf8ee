"""Realistic BVH rigs the fixtures do not contain, made from the real fixture files.

    python -m tests.data.make_rigs OUT_DIR

writes

- ``biovision_19_toe_end_sites.bvh``: Boxing_Toes.bvh (biovision naming) with its two toe
  joints removed and put back as End Sites of the ankles, the layout of 19-joint rigs whose
  toes are not animated; the first 3 s.
- ``biovision_19_bare_ankles.bvh``: the same without any End Site under the ankles.
- ``mixamo_55.bvh``: the official HumanML3D clip 012314 on the SMPL rig, renamed to Mixamo's
  ``mixamorig:`` joint names (LeftToeBase, ...) and extended to Mixamo's 55 joints: three
  joints per finger, HeadTop_End and the toe ends, all carrying rotation channels.
- ``humanik_character1.bvh``: the same clip with MotionBuilder / HumanIK naming under the
  ``Character1_`` namespace, four spine joints (Spine..Spine3) as HumanIK rigs have.

and, as targets of the retarget writer (`character_templates`), characters built on MoMask's
real SMPL template (its rest offsets), each with a rest pose and proportions of its own:

- ``mixamo_apose_cm``: Mixamo's 55 ``mixamorig:`` joints in centimetres, legs 12% longer,
  arms 8% longer and spine 10% shorter than SMPL, arms in an A-pose (40 degrees down), elbows
  bent 25 degrees forward at rest, every joint's rotation channels in X Y Z order.
- ``humanik_zup``: HumanIK naming (``Character1_``, Spine..Spine3), Z up, inches, legs 10%
  shorter, knees bent 15 degrees at rest, six channels on every joint (Blender's layout) with
  rotations in Y Z X order.

The fixtures are read-only and are not copied into the repository; tests call `write_rigs`
into a temporary folder, so these derived files exist only while the tests run.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np

from mogeflow.motion.bvh import BVH, read_bvh, save_bvh
from mogeflow.motion.rigs import from_y_up
from mogeflow.motion.rotations import axis_angle_to_quat, qrot
from mogeflow.motion.smpl_bvh import smpl_bvh_from_joints

FINGERS = ("Thumb", "Index", "Middle", "Ring", "Pinky")


def _columns(bvh: BVH) -> list[list[int]]:
    columns, start = [], 0
    for chans in bvh.channels:
        columns.append(list(range(start, start + len(chans))))
        start += len(chans)
    return columns


def drop_leaf_joints(bvh: BVH, names: set[str], keep_as_end_site: bool) -> BVH:
    """Remove leaf joints (and their End Sites); optionally keep each as an End Site of its
    parent at the joint's OFFSET."""
    drop = [bvh.joint_index(n) for n in names]
    if any(j in bvh.parents for j in drop):
        raise ValueError(f"only leaf joints can be dropped, got {sorted(names)}")
    keep = [j for j in range(bvh.num_joints) if j not in drop]
    new_index = {old: new for new, old in enumerate(keep)}
    columns = _columns(bvh)
    ends = [(new_index[p], o) for p, o in zip(bvh.end_site_parents, bvh.end_site_offsets,
                                              strict=True) if p not in drop]
    if keep_as_end_site:
        ends += [(new_index[int(bvh.parents[j])], bvh.offsets[j]) for j in drop]
    return BVH(joint_names=[bvh.joint_names[j] for j in keep],
               parents=np.array([-1 if bvh.parents[j] < 0 else new_index[int(bvh.parents[j])]
                                 for j in keep]),
               offsets=bvh.offsets[keep], channels=[bvh.channels[j] for j in keep],
               end_site_parents=np.array([p for p, _ in ends], dtype=np.int64),
               end_site_offsets=np.array([o for _, o in ends]).reshape(-1, 3),
               frame_time=bvh.frame_time,
               motion=bvh.motion[:, [c for j in keep for c in columns[j]]])


def append_joints(bvh: BVH, joints: list[tuple[str, str, tuple[float, float, float]]]) -> BVH:
    """Add still joints (name, parent name, OFFSET) with three zero rotation channels each,
    after all existing joints (parents must already exist)."""
    names, parents = list(bvh.joint_names), list(bvh.parents)
    offsets, channels = list(bvh.offsets), list(bvh.channels)
    for name, parent, offset in joints:
        names.append(name)
        parents.append(names.index(parent))
        offsets.append(np.array(offset))
        channels.append(("zrotation", "yrotation", "xrotation"))
    zeros = np.zeros((bvh.num_frames, 3 * len(joints)))
    # End Sites stay with their joints; BVH requires parents before children, which holds.
    return BVH(names, np.array(parents), np.array(offsets), channels, bvh.end_site_parents,
               bvh.end_site_offsets, bvh.frame_time, np.concatenate([bvh.motion, zeros], 1))


def renamed(bvh: BVH, names: dict[str, str], prefix: str) -> BVH:
    return BVH([prefix + names.get(n, n) for n in bvh.joint_names], bvh.parents, bvh.offsets,
               bvh.channels, bvh.end_site_parents, bvh.end_site_offsets, bvh.frame_time,
               bvh.motion)


def split_joint(bvh: BVH, name: str, new_name: str) -> BVH:
    """Insert a still joint `new_name` halfway along the bone into joint `name`, which then
    hangs from it; positions of every joint stay the same."""
    j = bvh.joint_index(name)
    order = list(range(bvh.num_joints))
    order.insert(j, -1)  # the new joint goes right before `name`, after its parent
    old_to_new = {old: new for new, old in enumerate(order) if old >= 0}
    parents, offsets, channels, names = [], [], [], []
    columns = _columns(bvh)
    motion_cols: list[np.ndarray] = []
    for old in order:
        if old < 0:
            names.append(new_name)
            parents.append(old_to_new[int(bvh.parents[j])])
            offsets.append(bvh.offsets[j] / 2)
            channels.append(("zrotation", "yrotation", "xrotation"))
            motion_cols.append(np.zeros((bvh.num_frames, 3)))
            continue
        names.append(bvh.joint_names[old])
        if old == j:
            parents.append(old_to_new[j] - 1)
            offsets.append(bvh.offsets[j] / 2)
        else:
            p = int(bvh.parents[old])
            parents.append(-1 if p < 0 else old_to_new[p])
            offsets.append(bvh.offsets[old])
        channels.append(bvh.channels[old])
        motion_cols.append(bvh.motion[:, columns[old]])
    return BVH(names, np.array(parents), np.array(offsets), channels,
               np.array([old_to_new[int(p)] for p in bvh.end_site_parents], dtype=np.int64),
               bvh.end_site_offsets, bvh.frame_time, np.concatenate(motion_cols, axis=1))


def _smpl_rig(fixtures: Path) -> BVH:
    joints = np.load(fixtures / "humanml3d_sample" / "new_joints" / "012314.npy")
    return smpl_bvh_from_joints(joints[:80].astype(np.float64), fps=20)


def _mixamo_extras() -> list[tuple[str, str, tuple[float, float, float]]]:
    """Mixamo's joints beyond SMPL's: HeadTop_End, toe ends, three joints per finger."""
    extra = [("HeadTop_End", "Head", (0.0, 0.18, 0.0)),
             ("LeftToe_End", "LeftToeBase", (0.0, 0.0, 0.05)),
             ("RightToe_End", "RightToeBase", (0.0, 0.0, 0.05))]
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        for k, finger in enumerate(FINGERS):
            parent = f"{side}Hand"
            for i in range(1, 4):
                name = f"{side}Hand{finger}{i}"
                offset = (sign * (0.08 if i == 1 else 0.025), 0.0, 0.02 * (2 - k) if i == 1
                          else 0.0)
                extra.append((name, parent, offset))
                parent = name
    return extra


def mixamo_rig(fixtures: Path) -> BVH:
    bvh = renamed(_smpl_rig(fixtures), {"LeftToe": "LeftToeBase", "RightToe": "RightToeBase"},
                  "")
    extra = _mixamo_extras()
    bvh = append_joints(bvh, extra)
    return renamed(bvh, {}, "mixamorig:")


def humanik_rig(fixtures: Path) -> BVH:
    bvh = renamed(_smpl_rig(fixtures), {"LeftToe": "LeftToeBase", "RightToe": "RightToeBase",
                                        "Spine2": "Spine3"}, "")
    return renamed(split_joint(bvh, "Spine3", "Spine2"), {}, "Character1_")


def subtree(bvh: BVH, joint: int) -> list[int]:
    """`joint` and every joint below it."""
    below = [joint]
    for j in range(joint + 1, bvh.num_joints):
        if int(bvh.parents[j]) in below:
            below.append(j)
    return below


def rest_reshaped(bvh: BVH, name: str, turn=None, scale: float = 1.0) -> BVH:
    """The rest pose with everything below joint `name` turned by the (4,) quaternion `turn`
    about it and its bones below scaled by `scale` (the joint's own OFFSET is kept)."""
    below = subtree(bvh, bvh.joint_index(name))[1:]
    offsets, ends = bvh.offsets.copy(), bvh.end_site_offsets.copy()
    owned = [e for e, p in enumerate(bvh.end_site_parents) if p in [bvh.joint_index(name),
                                                                     *below]]
    for array, rows in ((offsets, below), (ends, owned)):
        if turn is not None and rows:
            array[rows] = qrot(np.asarray(turn, dtype=np.float64)[None], array[rows])
        array[rows] *= scale
    return BVH(bvh.joint_names, bvh.parents, offsets, bvh.channels, bvh.end_site_parents,
               ends, bvh.frame_time, bvh.motion)


def as_template(bvh: BVH, rotation_order: str, six_channels: bool = False, unit: float = 1.0,
                up: str = "y") -> BVH:
    """The rig alone: one frame of zero channels, `rotation_order` on every joint, the root
    (or every joint) with position channels, offsets in `unit` (file units per metre) and
    rotated into Z up when `up` is "z"."""
    rotations = tuple(f"{a}rotation" for a in rotation_order)
    positions = ("xposition", "yposition", "zposition")
    channels = [positions + rotations if six_channels or j == 0 else rotations
                for j in range(bvh.num_joints)]
    offsets, ends = bvh.offsets * unit, bvh.end_site_offsets * unit
    if up == "z":
        offsets, ends = from_y_up(offsets, "z"), from_y_up(ends, "z")
    width = sum(len(c) for c in channels)
    return BVH(bvh.joint_names, bvh.parents, offsets, channels, bvh.end_site_parents, ends,
               bvh.frame_time, np.zeros((1, width)))


def _turn(axis: str, degrees: float) -> np.ndarray:
    vector = np.zeros(3)
    vector["xyz".index(axis)] = np.radians(degrees)
    return axis_angle_to_quat(vector)


def character_templates(fixtures: str | Path) -> dict[str, BVH]:
    """The retarget targets of the module docstring, from MoMask's SMPL template."""
    smpl = read_bvh(Path(fixtures) / "momask_example" / "smpl_template.bvh")
    names = {"LeftToe": "LeftToeBase", "RightToe": "RightToeBase"}
    mixamo = renamed(smpl, names, "")
    mixamo = append_joints(mixamo, _mixamo_extras())
    for name, factor in (("LeftUpLeg", 1.12), ("RightUpLeg", 1.12), ("LeftArm", 1.08),
                         ("RightArm", 1.08)):
        mixamo = rest_reshaped(mixamo, name, scale=factor)
    mixamo = rest_reshaped(mixamo, "Spine", scale=0.9)
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        mixamo = rest_reshaped(mixamo, f"{side}Arm", turn=_turn("z", -40.0 * sign))
        mixamo = rest_reshaped(mixamo, f"{side}ForeArm", turn=_turn("y", -25.0 * sign))
    mixamo = renamed(as_template(mixamo, "xyz", unit=100.0), {}, "mixamorig:")

    humanik = renamed(smpl, {**names, "Spine2": "Spine3"}, "")
    humanik = split_joint(humanik, "Spine3", "Spine2")
    for name in ("LeftUpLeg", "RightUpLeg"):
        humanik = rest_reshaped(humanik, name, scale=0.9)
    for name in ("LeftLeg", "RightLeg"):
        humanik = rest_reshaped(humanik, name, turn=_turn("x", 15.0))
    humanik = renamed(as_template(humanik, "yzx", six_channels=True, unit=1 / 0.0254, up="z"),
                      {}, "Character1_")
    return {"mixamo_apose_cm": mixamo, "humanik_zup": humanik}


def write_rigs(out_dir: str | Path, fixtures: str | Path) -> dict[str, Path]:
    """Write the rigs of the module docstring into `out_dir`; returns name -> path."""
    out, fixtures = Path(out_dir), Path(fixtures)
    out.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Boxing_Toes's frame-count defect, tested elsewhere
        boxing = read_bvh(fixtures / "mocap" / "bvh_edge_cases" / "Boxing_Toes.bvh")
    seconds = int(round(3.0 * boxing.fps))
    boxing = BVH(boxing.joint_names, boxing.parents, boxing.offsets, boxing.channels,
                 boxing.end_site_parents, boxing.end_site_offsets, boxing.frame_time,
                 boxing.motion[:seconds])
    toes = {"LeftToes", "RightToes"}
    rigs = {
        "biovision_19_toe_end_sites": drop_leaf_joints(boxing, toes, keep_as_end_site=True),
        "biovision_19_bare_ankles": drop_leaf_joints(boxing, toes, keep_as_end_site=False),
        "mixamo_55": mixamo_rig(fixtures),
        "humanik_character1": humanik_rig(fixtures),
    }
    return {name: save_bvh(bvh, out / f"{name}.bvh", precision=4) for name, bvh in rigs.items()}


def write_templates(out_dir: str | Path, fixtures: str | Path) -> dict[str, Path]:
    """Write `character_templates` into `out_dir`; returns name -> path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return {name: save_bvh(bvh, out / f"{name}.bvh")
            for name, bvh in character_templates(fixtures).items()}


if __name__ == "__main__":
    root = Path(__file__).resolve().parents[2]
    fixtures = root.parent / "shared" / "fixtures"
    written = {**write_rigs(sys.argv[1], fixtures), **write_templates(sys.argv[1], fixtures)}
    for name, path in written.items():
        print(f"{name}: {path}")
