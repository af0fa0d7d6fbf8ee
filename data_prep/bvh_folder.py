"""BVH files of any rig -> HumanML3D 22-joint motions in metres, Y up, 20 fps.

Steps per file: read (`mogeflow.motion.bvh.read_bvh`), forward kinematics, map joints onto
the 22 HumanML3D joints, detect the unit and the up axis, convert to metres and Y up,
resample to 20 fps, cut into windows of at most 9.8 s.

Joint mapping. Each of the 22 HumanML3D joints is either a BVH joint name or a point on the
segment between two BVH joints, ``[A, B, w]`` = A + w (B - A). Built in: "cmu" (the cgspeed
conversion of the CMU database), "smpl" (the SMPL hierarchy MoMask and `write_bvh` export)
and "biovision" (Hips/Ab/Chest/LeftCollar/LeftHip naming, e.g. Boxing_Toes.bvh); the first
whose joint names a file holds is used. Other rigs pass a JSON mapping file:

    {"joints": {"pelvis": "Hips", "left_hip": "LeftUpLeg", ...,
                "spine2": ["Spine", "Spine1", 0.5], ...},
     "unit": "cm",      optional: m, cm, mm, inch, cmu, or metres per file unit as a number
     "up": "y"}         optional: y or z

with the 22 keys of `HUMANML3D_KEYS`. Points placed between joints that rotate together
keep constant bone lengths; the built-in maps pick such points.

Unit detection: the rest-pose height from the mid-ankle to the head joint is compared with
an adult's (1.45 m for SMPL's head joint above its ankles) for each candidate unit, and the
closest one in log scale wins: metres, centimetres, millimetres, inches, or the CMU unit
(the cgspeed files keep the ASF convention of 1 unit = 1/0.45 inch = 5.64 cm).
Up axis: the axis (y or z) along which the head sits above the ankles in the rest pose.

Command line:
``python -m data_prep.bvh_folder IN_DIR OUT_DIR [--captions captions.csv] [--mapping map.json]``
"""

from __future__ import annotations

import argparse
import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from data_prep.humanml3d_folder import (
    MAX_SECONDS,
    TARGET_FPS,
    CaptionSpan,
    ConvertedClip,
    read_captions_csv,
    resample,
    windowed_clips,
    write_humanml3d_folder,
)
from mogeflow.motion.bvh import BVH, read_bvh

# The 22 HumanML3D joints in index order, as mapping-file keys.
HUMANML3D_KEYS = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist",
)

JointSource = str | tuple[str, str, float]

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
    "smpl": {
        "pelvis": "Hips", "left_hip": "LeftUpLeg", "right_hip": "RightUpLeg", "spine1": "Spine",
        "left_knee": "LeftLeg", "right_knee": "RightLeg", "spine2": "Spine1",
        "left_ankle": "LeftFoot", "right_ankle": "RightFoot", "spine3": "Spine2",
        "left_foot": "LeftToe", "right_foot": "RightToe", "neck": "Neck",
        "left_collar": "LeftShoulder", "right_collar": "RightShoulder", "head": "Head",
        "left_shoulder": "LeftArm", "right_shoulder": "RightArm", "left_elbow": "LeftForeArm",
        "right_elbow": "RightForeArm", "left_wrist": "LeftHand", "right_wrist": "RightHand",
    },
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
HEAD_ABOVE_ANKLES_M = 1.45


@dataclass(frozen=True)
class JointMapping:
    """How a rig's joints give the 22 HumanML3D joints, plus optional unit and up axis.

    Attributes:
        name: "cmu", "smpl", "biovision" or the mapping file's path.
        joints: HumanML3D key -> BVH joint name or (A, B, w).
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

    def bvh_names(self) -> set[str]:
        names = set()
        for source in self.joints.values():
            names.update([source] if isinstance(source, str) else source[:2])
        return names


def _parse_unit(value, where: str) -> float:
    if isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0:
        return float(value)
    if isinstance(value, str) and value in UNITS:
        return UNITS[value]
    raise ValueError(f"{where}: unit must be one of {sorted(UNITS)} or metres per unit (> 0), "
                     f"got {value!r}")


def load_mapping(path: str | Path) -> JointMapping:
    """Read a JSON joint-mapping file (format in the module docstring).

    Raises:
        ValueError: not JSON, no "joints", a value that is neither a name nor [A, B, w].
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not a JSON joint mapping: {err}") from None
    if not isinstance(data, dict) or not isinstance(data.get("joints"), dict):
        raise ValueError(f"{path}: a joint mapping needs a 'joints' object")
    joints: dict[str, JointSource] = {}
    for key, value in data["joints"].items():
        if isinstance(value, str):
            joints[key] = value
        elif (isinstance(value, list) and len(value) == 3 and all(isinstance(v, str)
              for v in value[:2]) and isinstance(value[2], (int, float))):
            joints[key] = (value[0], value[1], float(value[2]))
        else:
            raise ValueError(f"{path}: joint {key!r} must be a BVH joint name or "
                             f"[name_a, name_b, weight], got {value!r}")
    unit = _parse_unit(data["unit"], str(path)) if data.get("unit") is not None else None
    return JointMapping(name=str(path), joints=joints, unit=unit, up=data.get("up"))


def detect_mapping(bvh: BVH, source: str = "BVH") -> JointMapping:
    """The first built-in mapping whose joint names the file holds.

    Raises:
        ValueError: none fits; the message lists each mapping's missing names.
    """
    names = set(bvh.joint_names)
    missing = {}
    for key, joints in BUILTIN_MAPPINGS.items():
        mapping = JointMapping(key, joints)
        lacking = sorted(mapping.bvh_names() - names)
        if not lacking:
            return mapping
        missing[key] = lacking
    raise ValueError(f"{source}: no built-in joint mapping fits this rig (missing per mapping: "
                     f"{missing}); write a JSON mapping file (see data_prep.bvh_folder) and "
                     "pass --mapping")


def _mapped(positions: np.ndarray, bvh: BVH, mapping: JointMapping, source: str) -> np.ndarray:
    """(T, J_bvh, 3) -> (T, 22, 3) by the mapping."""
    def index(name: str) -> int:
        if name not in bvh.joint_names:
            raise ValueError(f"{source}: joint mapping {mapping.name!r} names joint {name!r}, "
                             f"which the file does not have; its joints: {bvh.joint_names}")
        return bvh.joint_names.index(name)

    out = []
    for key in HUMANML3D_KEYS:
        src = mapping.joints[key]
        if isinstance(src, str):
            out.append(positions[:, index(src)])
        else:
            a, b, w = positions[:, index(src[0])], positions[:, index(src[1])], src[2]
            out.append(a + w * (b - a))
    return np.stack(out, axis=1)


def _rest_pose(bvh: BVH) -> np.ndarray:
    """(J, 3) joint positions with every rotation zero and every joint at its OFFSET."""
    pos = np.zeros((bvh.num_joints, 3))
    for j, p in enumerate(bvh.parents):
        pos[j] = bvh.offsets[j] + (pos[p] if p >= 0 else 0.0)
    return pos


def detect_up_axis(rest: np.ndarray) -> str:
    """Up axis ("y" or "z") of a (22, 3) rest pose: where the head is above the ankles."""
    rise = rest[15] - (rest[7] + rest[8]) / 2
    return "y" if abs(rise[1]) >= abs(rise[2]) else "z"


def detect_unit(rest: np.ndarray, up: str) -> tuple[str, float]:
    """(name, metres per unit) whose head-above-ankles height is closest to an adult's."""
    axis = 1 if up == "y" else 2
    height = abs(rest[15, axis] - (rest[7, axis] + rest[8, axis]) / 2)
    if not height > 0:
        raise ValueError("the rest pose has the head level with the ankles; cannot detect "
                         "the unit, pass it explicitly")
    name = min(UNITS, key=lambda u: abs(math.log(height * UNITS[u] / HEAD_ABOVE_ANKLES_M)))
    return name, UNITS[name]


def to_y_up(joints: np.ndarray, up: str) -> np.ndarray:
    """(..., 3) from a Y-up or Z-up frame into Y up by a proper rotation (x kept)."""
    if up == "y":
        return joints
    # Z up -> Y up: rotate -90 degrees about X, (x, y, z) -> (x, z, -y).
    return np.stack([joints[..., 0], joints[..., 2], -joints[..., 1]], axis=-1)


@dataclass(frozen=True)
class BVHConversion:
    """A converted BVH file before windowing: (T, 22, 3) metres, Y up, 20 fps + what was used."""

    joints: np.ndarray
    mapping: str
    unit: float
    unit_name: str
    up: str
    source_fps: float


def convert_bvh(path: str | Path, mapping: JointMapping | None = None,
                unit: float | str | None = None, up: str | None = None) -> BVHConversion:
    """One BVH file -> HumanML3D joints at 20 fps in metres, Y up.

    Args:
        path: the BVH file.
        mapping: joint mapping; default the built-in one that fits the joint names.
        unit: metres per unit (or a unit name); default the mapping's, else detected.
        up: "y" or "z"; default the mapping's, else detected.
    """
    path = Path(path)
    bvh = read_bvh(path)
    mapping = mapping if mapping is not None else detect_mapping(bvh, str(path))
    rest = _mapped(_rest_pose(bvh)[None], bvh, mapping, str(path))[0]
    up = up or mapping.up or detect_up_axis(rest)
    if up not in ("y", "z"):
        raise ValueError(f"up must be 'y' or 'z', got {up!r}")
    if unit is not None:
        scale = _parse_unit(unit, "unit")
        unit_name = unit if isinstance(unit, str) else f"{scale} m"
    elif mapping.unit is not None:
        scale, unit_name = mapping.unit, f"{mapping.unit} m (mapping)"
    else:
        unit_name, scale = detect_unit(rest, up)
    joints = to_y_up(_mapped(bvh.global_positions(), bvh, mapping, str(path)), up) * scale
    return BVHConversion(joints=resample(joints, bvh.fps, TARGET_FPS), mapping=mapping.name,
                         unit=scale, unit_name=unit_name, up=up, source_fps=bvh.fps)


def convert_folder(in_dir: str | Path, mapping: JointMapping | None = None,
                   captions: dict[str, list[CaptionSpan]] | None = None,
                   unit: float | str | None = None, up: str | None = None,
                   max_seconds: float = MAX_SECONDS) -> list[ConvertedClip]:
    """Every ``*.bvh`` under a folder (recursively) -> windows of at most `max_seconds`.

    Files that fail to convert are skipped with one warning listing each file and its error.
    """
    in_dir = Path(in_dir)
    paths = sorted(in_dir.rglob("*.bvh"))
    if not paths:
        raise FileNotFoundError(f"{in_dir} holds no .bvh files")
    clips, failed = [], []
    for path in tqdm(paths, desc="converting BVH", unit="file", leave=False):
        try:
            result = convert_bvh(path, mapping, unit, up)
        except ValueError as err:  # BVHError is a ValueError
            failed.append(f"{path}: {err}")
            continue
        spans = (captions or {}).get(path.stem, [])
        meta = {"mapping": result.mapping, "unit": result.unit_name, "up": result.up,
                "source_fps": round(result.source_fps, 3)}
        stem = "_".join(path.relative_to(in_dir).with_suffix("").parts)
        clips.extend(windowed_clips(stem, result.joints, spans, str(path), meta, max_seconds))
    if failed:
        warnings.warn(f"skipped {len(failed)} of {len(paths)} BVH files:\n" + "\n".join(failed),
                      stacklevel=2)
    if not clips:
        raise ValueError(f"none of the {len(paths)} BVH files under {in_dir} converted")
    return clips


def _unit_argument(text: str) -> str | float:
    if text in UNITS:
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"unit must be one of {sorted(UNITS)} or metres per "
                                         f"unit, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"metres per unit must be positive, got {value}")
    return value


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m data_prep.bvh_folder",
        description="Convert a folder of BVH files into a HumanML3D-layout folder.")
    parser.add_argument("in_dir", type=Path, help="folder searched recursively for *.bvh")
    parser.add_argument("out_dir", type=Path, help="output HumanML3D-layout folder")
    parser.add_argument("--captions", type=Path,
                        help="CSV name,caption[,start,end] keyed by BVH file stem")
    parser.add_argument("--mapping", type=Path, help="JSON joint mapping for other rigs")
    parser.add_argument("--unit", type=_unit_argument,
                        help=f"file unit: {', '.join(UNITS)} or metres per unit (default: "
                        "detect)")
    parser.add_argument("--up", choices=["y", "z"], help="up axis (default: detect)")
    parser.add_argument("--max-seconds", type=float, default=MAX_SECONDS,
                        help="longest window (default 9.8 s)")
    parser.add_argument("--split", default="auto", choices=["auto", "train", "val", "test"])
    parser.add_argument("--mirror", action="store_true", help="also write M-prefixed mirrors")
    args = parser.parse_args(argv)
    mapping = load_mapping(args.mapping) if args.mapping else None
    captions = read_captions_csv(args.captions) if args.captions else None
    clips = convert_folder(args.in_dir, mapping, captions, args.unit, args.up, args.max_seconds)
    out = write_humanml3d_folder(clips, args.out_dir, split=args.split, mirror=args.mirror)
    print(f"wrote {len(clips)} clips to {out}")


if __name__ == "__main__":
    main()
