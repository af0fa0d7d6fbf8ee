"""The rig conventions: how the joints of a BVH rig give the 22 HumanML3D joints.

One table for every direction BVH data moves: the importer (`data_prep.bvh_folder`, any rig ->
HumanML3D) and the retarget writer (`mogeflow.motion.bvh_retarget`, HumanML3D -> a user's
rig) resolve joints with the same mappings.

Joint names are matched with their namespace removed: ``mixamorig:Hips``, ``rig|Hips`` and,
when every joint carries it, a common ``PREFIX_`` (``Character1_Hips``) all match ``Hips``.

Joint mapping. Each of the 22 HumanML3D joints (`HUMANML3D_KEYS`) comes from one of

    "Name"               a BVH joint
    ["A", "B", w]        the point A + w (B - A) on the segment between two joints
    "Name/End Site"      the End Site of joint Name (a rig whose toe is only an End Site)
    "Name/derived toe"   (left_foot / right_foot only) a toe placed from ankle joint Name:
                         ahead of it and below it by fixed fractions of the shin, turned with
                         the ankle's rotation

Built in (`BUILTIN_MAPPINGS`): "cmu" (the cgspeed conversion of the CMU database), "humanik"
(MotionBuilder / HumanIK: Spine..Spine3, LeftToeBase), "mixamo" (Spine..Spine2, LeftToeBase),
"smpl" (the SMPL hierarchy MoMask and `write_bvh` export) and "biovision" (Hips/Ab/Chest/
LeftCollar/LeftHip naming, e.g. Boxing_Toes.bvh); the first whose joint names a file holds is
used. A rig that has every joint of a built-in mapping except the toes gets its feet from the
ankles' End Sites, or derived toes when the ankles have none; the mapping name says so. Other
rigs pass a JSON mapping file or the same content as a dict (`MAPPING_HELP` shows one). A
mapping whose joints give a zero-length bone (e.g. foot = ankle) is refused, naming the bone.

Up axis: the axis (y or z) along which the head sits above the ankles in the rest pose.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mogeflow.motion.bvh import BVH
from mogeflow.motion.rotations import qrot
from mogeflow.motion.skeleton import get_skeleton

# The 22 HumanML3D joints in index order, as mapping-file keys.
HUMANML3D_KEYS = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist",
)

JointSource = str | tuple[str, str, float]
END_SITE = "/End Site"
DERIVED_TOE = "/derived toe"
FOOT_KEYS = {"left_foot": ("left_ankle", "left_knee"), "right_foot": ("right_ankle", "right_knee")}
# A derived toe, in fractions of the shin: SMPL's template toe sits 0.30 shin ahead of the
# ankle and 0.14 shin below it.
TOE_AHEAD, TOE_BELOW = 0.30, 0.14

# The SMPL hierarchy's names (MoMask's export and `write_bvh`).
_SMPL_NAMES: dict[str, JointSource] = {
    "pelvis": "Hips", "left_hip": "LeftUpLeg", "right_hip": "RightUpLeg", "spine1": "Spine",
    "left_knee": "LeftLeg", "right_knee": "RightLeg", "spine2": "Spine1",
    "left_ankle": "LeftFoot", "right_ankle": "RightFoot", "spine3": "Spine2",
    "left_foot": "LeftToe", "right_foot": "RightToe", "neck": "Neck",
    "left_collar": "LeftShoulder", "right_collar": "RightShoulder", "head": "Head",
    "left_shoulder": "LeftArm", "right_shoulder": "RightArm", "left_elbow": "LeftForeArm",
    "right_elbow": "RightForeArm", "left_wrist": "LeftHand", "right_wrist": "RightHand",
}

BUILTIN_MAPPINGS: dict[str, dict[str, JointSource]] = {
    # cgspeed CMU: LowerBack, Neck and the shoulders sit at zero offset from their parents,
    # so spine points go on the Spine->Spine1 bone and collars halfway along the clavicle.
    "cmu": {
        "pelvis": "Hips", "left_hip": "LeftUpLeg", "right_hip": "RightUpLeg",
        "spine1": "Spine", "left_knee": "LeftLeg", "right_knee": "RightLeg",
        "spine2": ("Spine", "Spine1", 0.5), "left_ankle": "LeftFoot", "right_ankle": "RightFoot",
        "spine3": "Spine1", "left_foot": "LeftToeBase", "right_foot": "RightToeBase",
        "neck": "Neck1", "left_collar": ("LeftShoulder", "LeftArm", 0.5),
        "right_collar": ("RightShoulder", "RightArm", 0.5), "head": "Head",
        "left_shoulder": "LeftArm", "right_shoulder": "RightArm", "left_elbow": "LeftForeArm",
        "right_elbow": "RightForeArm", "left_wrist": "LeftHand", "right_wrist": "RightHand",
    },
    # MotionBuilder / HumanIK names four spine joints; spine2 sits between the middle two.
    "humanik": {**_SMPL_NAMES, "left_foot": "LeftToeBase", "right_foot": "RightToeBase",
                "spine2": ("Spine1", "Spine2", 0.5), "spine3": "Spine3"},
    "mixamo": {**_SMPL_NAMES, "left_foot": "LeftToeBase", "right_foot": "RightToeBase"},
    "smpl": _SMPL_NAMES,
    "biovision": {
        "pelvis": "Hips", "left_hip": "LeftHip", "right_hip": "RightHip", "spine1": "Ab",
        "left_knee": "LeftKnee", "right_knee": "RightKnee", "spine2": ("Ab", "Chest", 0.5),
        "left_ankle": "LeftAnkle", "right_ankle": "RightAnkle", "spine3": "Chest",
        "left_foot": "LeftToes", "right_foot": "RightToes", "neck": "Neck",
        "left_collar": "LeftCollar", "right_collar": "RightCollar", "head": "Head",
        "left_shoulder": "LeftShoulder", "right_shoulder": "RightShoulder",
        "left_elbow": "LeftElbow", "right_elbow": "RightElbow", "left_wrist": "LeftWrist",
        "right_wrist": "RightWrist",
    },
}

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": 0.0254 / 0.45}


MAPPING_HELP = """\
joint mapping file (--mapping): JSON with one source per HumanML3D joint

  {"joints": {"pelvis": "Hips", "left_hip": "LeftUpLeg", "right_hip": "RightUpLeg",
              "spine1": "Spine", "left_knee": "LeftLeg", "right_knee": "RightLeg",
              "spine2": ["Spine", "Chest", 0.5], "left_ankle": "LeftAnkle",
              "right_ankle": "RightAnkle", "spine3": "Chest",
              "left_foot": "LeftAnkle/End Site", "right_foot": "RightAnkle/derived toe",
              "neck": "Neck", "left_collar": "LeftCollar", "right_collar": "RightCollar",
              "head": "Head", "left_shoulder": "LeftShoulder",
              "right_shoulder": "RightShoulder", "left_elbow": "LeftElbow",
              "right_elbow": "RightElbow", "left_wrist": "LeftWrist",
              "right_wrist": "RightWrist"},
   "unit": "cm",
   "up": "y"}

  a source is a joint name, [A, B, w] (the point A + w (B - A)), "NAME/End Site" (the
  End Site of joint NAME) or, for left_foot / right_foot, "ANKLE/derived toe" (a toe placed
  from the ankle joint). Names match with namespaces removed (mixamorig:Hips -> Hips).
  "unit" (optional): m, cm, mm, inch, cmu, or metres per file unit; "up" (optional): y or z.
  Built-in mappings: cmu, humanik, mixamo, smpl, biovision (tried in that order).
"""


@dataclass(frozen=True)
class JointMapping:
    """How a rig's joints give the 22 HumanML3D joints, plus optional unit and up axis.

    Attributes:
        name: a built-in mapping's name or the mapping file's path.
        joints: HumanML3D key -> source: a BVH joint name, (A, B, w), "NAME/End Site" or
            "ANKLE/derived toe" (feet only; see the module docstring).
        unit: metres per file unit, or None to detect.
        up: "y", "z" or None to detect.
    """

    name: str
    joints: dict[str, JointSource]
    unit: float | None = None
    up: str | None = None

    def __post_init__(self) -> None:
        missing = [k for k in HUMANML3D_KEYS if k not in self.joints]
        unknown = sorted(set(self.joints) - set(HUMANML3D_KEYS))
        if missing or unknown:
            raise ValueError(f"joint mapping {self.name!r}: missing keys {missing}, unknown "
                             f"keys {unknown}; the keys are {list(HUMANML3D_KEYS)}")
        if self.up not in (None, "y", "z"):
            raise ValueError(f"joint mapping {self.name!r}: up must be 'y' or 'z', got "
                             f"{self.up!r}")
        for key, source in self.joints.items():
            if isinstance(source, str) and source.endswith(DERIVED_TOE):
                ankle = self.joints[FOOT_KEYS[key][0]] if key in FOOT_KEYS else None
                if ankle != source[:-len(DERIVED_TOE)]:
                    raise ValueError(
                        f"joint mapping {self.name!r}: {key!r} = {source!r}, but a derived toe "
                        "is only for left_foot / right_foot, from the joint that ankle maps "
                        f"to (here {ankle!r})")

    def bvh_names(self) -> set[str]:
        """The BVH joint names the mapping needs."""
        names = set()
        for source in self.joints.values():
            if isinstance(source, str):
                names.add(source.removesuffix(END_SITE).removesuffix(DERIVED_TOE))
            else:
                names.update(source[:2])
        return names


def parse_unit(value, where: str) -> float:
    """Metres per unit from a unit name (`UNITS`) or a positive number; `where` names the
    argument or file in the error."""
    if isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0:
        return float(value)
    if isinstance(value, str) and value in UNITS:
        return UNITS[value]
    raise ValueError(f"{where}: unit must be one of {sorted(UNITS)} or metres per unit (> 0), "
                     f"got {value!r}")


def mapping_from_dict(data, name: str) -> JointMapping:
    """A joint mapping from the content of a mapping file (format: `MAPPING_HELP`); `name`
    (the file, or what the dict came from) names it in every error.

    Raises:
        ValueError: no "joints" object, a value that is neither a name nor [A, B, w], a
            missing or unknown key, a bad unit or up axis.
    """
    if not isinstance(data, dict) or not isinstance(data.get("joints"), dict):
        raise ValueError(f"{name}: a joint mapping needs a 'joints' object")
    joints: dict[str, JointSource] = {}
    for key, value in data["joints"].items():
        if isinstance(value, str):
            joints[key] = value
        elif (isinstance(value, (list, tuple)) and len(value) == 3 and all(
                isinstance(v, str) for v in value[:2]) and isinstance(value[2], (int, float))):
            joints[key] = (value[0], value[1], float(value[2]))
        else:
            raise ValueError(f"{name}: joint {key!r} must be a BVH joint name, [name_a, "
                             f"name_b, weight], 'NAME/End Site' or 'ANKLE/derived toe', got "
                             f"{value!r}")
    unit = parse_unit(data["unit"], name) if data.get("unit") is not None else None
    return JointMapping(name=name, joints=joints, unit=unit, up=data.get("up"))


def load_mapping(path: str | Path) -> JointMapping:
    """Read a JSON joint-mapping file (format: `MAPPING_HELP`).

    Raises:
        ValueError: not JSON, or content `mapping_from_dict` refuses.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not a JSON joint mapping: {err}") from None
    return mapping_from_dict(data, str(path))


def plain_joint_names(names: list[str]) -> list[str]:
    """Joint names without namespaces: ``mixamorig:Hips`` / ``rig|Hips`` -> ``Hips``, and a
    ``PREFIX_`` that every joint carries (``Character1_Hips``) removed."""
    plain = [n.rsplit(":", 1)[-1].rsplit("|", 1)[-1] for n in names]
    common = os.path.commonprefix(plain)
    cut = common.rfind("_") + 1
    if len(plain) > 1 and cut:
        plain = [n[cut:] for n in plain]
    return plain


class RigJoints:
    """A BVH's joints looked up by name (exact, else without namespace) and its end sites."""

    def __init__(self, bvh: BVH, source: str):
        self.bvh = bvh
        self.source = source
        self.plain = plain_joint_names(bvh.joint_names)

    def find(self, name: str) -> int | None:
        for names in (self.bvh.joint_names, self.plain):
            if name in names:
                return names.index(name)
        return None

    def has(self, name: str) -> bool:
        return self.find(name) is not None

    def index(self, name: str, mapping: JointMapping) -> int:
        found = self.find(name)
        if found is not None:
            return found
        raise ValueError(f"{self.source}: joint mapping {mapping.name!r} names joint {name!r}, "
                         f"which the file does not have; its joints: {self.bvh.joint_names}")

    def end_site(self, joint: int, mapping: JointMapping) -> int:
        """Index of the first End Site of `joint` among the end sites."""
        found = np.nonzero(self.bvh.end_site_parents == joint)[0]
        if not len(found):
            raise ValueError(f"{self.source}: joint mapping {mapping.name!r} asks for the End "
                             f"Site of {self.bvh.joint_names[joint]!r}, which has none; use "
                             "'ANKLE/derived toe' or another joint")
        return int(found[0])


def _with_toe_fallback(rig: RigJoints, key: str, joints: dict[str, JointSource]
                       ) -> tuple[str, dict[str, JointSource]] | None:
    """A built-in mapping whose only missing joints are its toes, with feet from the ankles'
    End Sites (or derived toes when an ankle has none); None when more is missing."""
    out = dict(joints)
    how = set()
    for foot, (ankle, _) in FOOT_KEYS.items():
        if rig.has(str(out[foot])):
            continue
        name = out[ankle]
        index = rig.find(name) if isinstance(name, str) else None
        if index is None:
            return None
        if np.any(rig.bvh.end_site_parents == index):
            out[foot], kind = name + END_SITE, "End Sites"
        else:
            out[foot], kind = name + DERIVED_TOE, "derived toes"
        how.add(kind)
    if not how or not all(rig.has(n) for n in JointMapping(key, out).bvh_names()):
        return None
    return f"{key} (toes from {' and '.join(sorted(how))})", out


IMPORT_REMEDY = ("Write a JSON mapping file (format in `python -m data_prep.bvh_folder "
                 "--help`) and pass --mapping")


def missing_joints(rig: RigJoints, mapping: JointMapping) -> dict[str, JointSource]:
    """HumanML3D key -> source for every key whose source names a joint the rig lacks."""
    out = {}
    for key in HUMANML3D_KEYS:
        source = mapping.joints[key]
        names = source[:2] if not isinstance(source, str) else \
            [source.removesuffix(END_SITE).removesuffix(DERIVED_TOE)]
        if not all(rig.has(n) for n in names):
            out[key] = source
    return out


def detect_mapping(bvh: BVH, source: str = "BVH", remedy: str = IMPORT_REMEDY) -> JointMapping:
    """The first built-in mapping whose joint names the file holds (namespaces removed);
    failing that, the first that lacks only its toes, with feet from the ankles.

    Args:
        bvh: the rig.
        source: the file, for the error.
        remedy: the error's last sentence, what to do (the importer's names its --mapping).

    Raises:
        ValueError: none fits; the message lists the file's joint names and the closest
            built-in mapping with the names it lacks and the HumanML3D joints those give.
    """
    rig = RigJoints(bvh, source)
    lacking = {}
    for key, joints in BUILTIN_MAPPINGS.items():
        lacking[key] = sorted(n for n in JointMapping(key, joints).bvh_names() if not rig.has(n))
        if not lacking[key]:
            return JointMapping(key, joints)
    for key, joints in BUILTIN_MAPPINGS.items():
        fallback = _with_toe_fallback(rig, key, joints)
        if fallback is not None:
            return JointMapping(*fallback)
    closest = min(lacking, key=lambda k: len(lacking[k]))
    keys = list(missing_joints(rig, JointMapping(closest, BUILTIN_MAPPINGS[closest])))
    raise ValueError(
        f"{source}: no built-in joint mapping fits this rig. Its {bvh.num_joints} joints: "
        f"{bvh.joint_names}. Closest built-in mapping: {closest!r}, which lacks "
        f"{lacking[closest]} (for the HumanML3D joints {keys}). {remedy}")


def mapped_positions(world_q: np.ndarray, world_p: np.ndarray, rig: RigJoints,
                     mapping: JointMapping, up: str | None = None) -> np.ndarray:
    """(T, J, 4) world rotations and (T, J, 3) world positions of the BVH joints -> (T, 22, 3)
    HumanML3D joints by the mapping (derived toes along `up`, detected when None)."""
    bvh = rig.bvh
    out: dict[str, np.ndarray] = {}
    derived = []
    for key in HUMANML3D_KEYS:
        src = mapping.joints[key]
        if not isinstance(src, str):
            a, b = (world_p[:, rig.index(n, mapping)] for n in src[:2])
            out[key] = a + src[2] * (b - a)
        elif src.endswith(END_SITE):
            joint = rig.index(src[:-len(END_SITE)], mapping)
            offset = bvh.end_site_offsets[rig.end_site(joint, mapping)]
            out[key] = world_p[:, joint] + qrot(world_q[:, joint], offset[None])
        elif src.endswith(DERIVED_TOE):
            derived.append(key)
        else:
            out[key] = world_p[:, rig.index(src, mapping)]
    if derived:
        rest = rest_positions(rig, mapping, up)
        for key in derived:
            ankle = rig.index(str(mapping.joints[FOOT_KEYS[key][0]]), mapping)
            offset = rest[HUMANML3D_KEYS.index(key)] - rest[HUMANML3D_KEYS.index(FOOT_KEYS[key][0])]
            out[key] = world_p[:, ankle] + qrot(world_q[:, ankle], offset[None])
    return np.stack([out[k] for k in HUMANML3D_KEYS], axis=1)


def rest_transforms(bvh: BVH) -> tuple[np.ndarray, np.ndarray]:
    """(1, J, 4) identity rotations and (1, J, 3) positions with every joint at its OFFSET."""
    pos = np.zeros((bvh.num_joints, 3))
    for j, p in enumerate(bvh.parents):
        pos[j] = bvh.offsets[j] + (pos[p] if p >= 0 else 0.0)
    quats = np.zeros((1, bvh.num_joints, 4))
    quats[..., 0] = 1.0
    return quats, pos[None]


def rest_positions(rig: RigJoints, mapping: JointMapping, up: str | None) -> np.ndarray:
    """(22, 3) mapped rest pose, derived toes placed ahead of and below their ankles."""
    feet = {k: v for k, v in mapping.joints.items()
            if isinstance(v, str) and v.endswith(DERIVED_TOE)}
    # The rest pose without derived toes: feet stand in at the ankles until placed below.
    plain = JointMapping(mapping.name, {**mapping.joints, **{
        k: mapping.joints[FOOT_KEYS[k][0]] for k in feet}})
    rest = mapped_positions(*rest_transforms(rig.bvh), rig, plain)[0]
    axis = np.zeros(3)
    axis[1 if (up or detect_up_axis(rest)) == "y" else 2] = 1.0
    left = rest[HUMANML3D_KEYS.index("left_hip")] - rest[HUMANML3D_KEYS.index("right_hip")]
    ahead = np.cross(left, axis)
    norm = np.linalg.norm(ahead)
    if not norm > 0:
        raise ValueError(f"{rig.source}: cannot derive toes, the rest pose's hips coincide "
                         "or line up with the up axis")
    ahead /= norm
    for key in feet:
        ankle, knee = (HUMANML3D_KEYS.index(k) for k in FOOT_KEYS[key])
        shin = np.linalg.norm(rest[knee] - rest[ankle])
        rest[HUMANML3D_KEYS.index(key)] = rest[ankle] + shin * (TOE_AHEAD * ahead -
                                                                TOE_BELOW * axis)
    return rest


def check_bones(rest: np.ndarray, mapping: JointMapping, source: str) -> None:
    """Refuse a mapping whose rest pose has a zero-length HumanML3D bone, naming it.

    Raises:
        ValueError: a bone shorter than 0.1% of the ankle-to-head height.
    """
    parents = get_skeleton("humanml3d").parents
    lengths = np.linalg.norm(rest[1:] - rest[list(parents[1:])], axis=-1)
    size = np.linalg.norm(rest[15] - (rest[7] + rest[8]) / 2)
    for child, length in enumerate(lengths, 1):
        if not length > 1e-3 * size:
            parent, key = HUMANML3D_KEYS[parents[child]], HUMANML3D_KEYS[child]
            ankle = mapping.joints[parent] if isinstance(mapping.joints[parent], str) \
                else "ANKLE"
            hint = (f"; the rig has no toe joint: map {key} to the ankle's End Site "
                    f"('{ankle}{END_SITE}') or a derived toe ('{ankle}{DERIVED_TOE}')"
                    if key in FOOT_KEYS else "")
            raise ValueError(
                f"{source}: joint mapping {mapping.name!r} gives a zero-length bone "
                f"{parent} -> {key} ({mapping.joints[parent]!r} -> {mapping.joints[key]!r}, "
                f"{length:.3g} file units){hint}")


def detect_up_axis(rest: np.ndarray) -> str:
    """Up axis ("y" or "z") of a (22, 3) rest pose: where the head is above the ankles."""
    rise = rest[15] - (rest[7] + rest[8]) / 2
    return "y" if abs(rise[1]) >= abs(rise[2]) else "z"




def from_y_up(joints: np.ndarray, up: str) -> np.ndarray:
    """(..., 3) from Y up into a Y-up or Z-up frame, the inverse of `to_y_up`."""
    if up == "y":
        return joints
    # Y up -> Z up: rotate +90 degrees about X, (x, y, z) -> (x, -z, y).
    return np.stack([joints[..., 0], -joints[..., 2], joints[..., 1]], axis=-1)


def to_y_up(joints: np.ndarray, up: str) -> np.ndarray:
    """(..., 3) from a Y-up or Z-up frame into Y up by a proper rotation (x kept)."""
    if up == "y":
        return joints
    # Z up -> Y up: rotate -90 degrees about X, (x, y, z) -> (x, z, -y).
    return np.stack([joints[..., 0], joints[..., 2], -joints[..., 1]], axis=-1)
