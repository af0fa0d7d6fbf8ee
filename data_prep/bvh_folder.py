"""BVH files of any rig -> HumanML3D 22-joint motions in metres, Y up, 20 fps.

Steps per file: read (`mogeflow.motion.bvh.read_bvh`), forward kinematics, map joints onto
the 22 HumanML3D joints, detect the unit and the up axis, convert to metres and Y up,
resample to 20 fps, cut into windows of at most 9.8 s.

Joint mappings (names with namespaces removed, [A, B, w] points, End Sites, derived toes) and
the built-in rig conventions (CMU, HumanIK, Mixamo, SMPL, Biovision) are
`mogeflow.motion.rigs`, the table the retarget writer uses too.

Unit detection: the rest-pose height from the mid-ankle to the head joint is compared with
an adult's (1.45 m for SMPL's head joint above its ankles) for each candidate unit, and the
closest one in log scale wins: metres, centimetres, millimetres, inches, or the CMU unit
(the cgspeed files keep the ASF convention of 1 unit = 1/0.45 inch = 5.64 cm).
Up axis: the axis (y or z) along which the head sits above the ankles in the rest pose.

Command line:
``python -m data_prep.bvh_folder IN_DIR OUT_DIR [--captions captions.csv] [--mapping map.json]
[--overwrite] [--strict]``; a file that fails is skipped with a warning and listed in
conversion.json (exit status: see `data_prep.humanml3d_folder`).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from data_prep.humanml3d_folder import (
    MAX_SECONDS,
    TARGET_FPS,
    CaptionSpan,
    FolderConversion,
    add_output_arguments,
    caption_problems,
    finish_conversion,
    read_captions_csv,
    resample,
    skip_record,
    warn_skipped,
    windowed_clips,
)
from mogeflow.configs import check_output_folder
from mogeflow.motion.bvh import read_bvh
from mogeflow.motion.rigs import (
    MAPPING_HELP,
    UNITS,
    JointMapping,
    RigJoints,
    check_bones,
    detect_mapping,
    detect_up_axis,
    load_mapping,
    mapped_positions,
    parse_unit,
    rest_transforms,
    to_y_up,
)

HEAD_ABOVE_ANKLES_M = 1.45


def detect_unit(rest: np.ndarray, up: str) -> tuple[str, float]:
    """(name, metres per unit) whose head-above-ankles height is closest to an adult's."""
    axis = 1 if up == "y" else 2
    height = abs(rest[15, axis] - (rest[7, axis] + rest[8, axis]) / 2)
    if not height > 0:
        raise ValueError("the rest pose has the head level with the ankles; cannot detect "
                         "the unit, pass it explicitly")
    name = min(UNITS, key=lambda u: abs(math.log(height * UNITS[u] / HEAD_ABOVE_ANKLES_M)))
    return name, UNITS[name]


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

    Raises:
        BVHError: a malformed file. ValueError: no mapping fits, a mapped joint is missing,
            or a mapped bone has zero length (each message names the file).
    """
    path = Path(path)
    bvh = read_bvh(path)
    mapping = mapping if mapping is not None else detect_mapping(bvh, str(path))
    rig = RigJoints(bvh, str(path))
    up = up or mapping.up
    if up not in (None, "y", "z"):
        raise ValueError(f"up must be 'y' or 'z', got {up!r}")
    rest = mapped_positions(*rest_transforms(bvh), rig, mapping, up)[0]
    up = up or detect_up_axis(rest)
    check_bones(rest, mapping, str(path))
    if unit is not None:
        scale = parse_unit(unit, "unit")
        unit_name = unit if isinstance(unit, str) else f"{scale} m"
    elif mapping.unit is not None:
        scale, unit_name = mapping.unit, f"{mapping.unit} m (mapping)"
    else:
        unit_name, scale = detect_unit(rest, up)
    joints = to_y_up(mapped_positions(*bvh.global_transforms(), rig, mapping, up), up) * scale
    return BVHConversion(joints=resample(joints, bvh.fps, TARGET_FPS), mapping=mapping.name,
                         unit=scale, unit_name=unit_name, up=up, source_fps=bvh.fps)


def convert_folder(in_dir: str | Path, mapping: JointMapping | None = None,
                   captions: dict[str, list[CaptionSpan]] | None = None,
                   unit: float | str | None = None, up: str | None = None,
                   max_seconds: float = MAX_SECONDS) -> FolderConversion:
    """Every ``*.bvh`` under a folder (recursively) -> windows of at most `max_seconds`.

    A file that fails to convert is skipped: one warning lists each such file and why, and
    the result's `skipped` holds them; caption rows no converted file uses are warned about
    and kept in `caption_problems`.

    Raises:
        FileNotFoundError: the folder holds no .bvh file.
    """
    in_dir = Path(in_dir)
    paths = sorted(in_dir.rglob("*.bvh"))
    if not paths:
        raise FileNotFoundError(f"{in_dir} holds no .bvh files")
    clips, skipped, frames = [], [], {}
    for path in tqdm(paths, desc="converting BVH", unit="file", leave=False):
        try:
            result = convert_bvh(path, mapping, unit, up)
        except (ValueError, OSError) as err:  # BVHError is a ValueError
            skipped.append(skip_record(path, err))
            continue
        spans = (captions or {}).get(path.stem, [])
        frames[path.stem] = len(result.joints)
        meta = {"mapping": result.mapping, "unit": result.unit_name, "up": result.up,
                "source_fps": round(result.source_fps, 3)}
        stem = "_".join(path.relative_to(in_dir).with_suffix("").parts)
        clips.extend(windowed_clips(stem, result.joints, spans, str(path), meta, max_seconds))
    warn_skipped(skipped, len(paths), "BVH files")
    return FolderConversion(clips, skipped, caption_problems(captions, frames))


def unit_argument(text: str) -> str | float:
    """argparse type of --unit: a name of `UNITS` or metres per unit."""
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m data_prep.bvh_folder",
        description="Convert a folder of BVH files into a HumanML3D-layout folder.",
        epilog=MAPPING_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("in_dir", type=Path, help="folder searched recursively for *.bvh")
    parser.add_argument("out_dir", type=Path, help="output HumanML3D-layout folder")
    parser.add_argument("--captions", type=Path,
                        help="CSV name,caption[,start,end] keyed by BVH file stem")
    parser.add_argument("--mapping", type=Path,
                        help="JSON joint mapping for rigs no built-in mapping fits (format "
                        "below)")
    parser.add_argument("--unit", type=unit_argument,
                        help=f"file unit: {', '.join(UNITS)} or metres per unit (default: "
                        "detect)")
    parser.add_argument("--up", choices=["y", "z"], help="up axis (default: detect)")
    parser.add_argument("--max-seconds", type=float, default=MAX_SECONDS,
                        help="longest window (default 9.8 s)")
    add_output_arguments(parser)
    args = parser.parse_args(argv)
    try:
        inputs = tuple(p for p in (args.in_dir, args.mapping, args.captions) if p)
        check_output_folder(args.out_dir, args.overwrite, inputs)
        mapping = load_mapping(args.mapping) if args.mapping else None
        captions = read_captions_csv(args.captions) if args.captions else None
    except (FileExistsError, ValueError) as err:
        parser.error(str(err))
    conversion = convert_folder(args.in_dir, mapping, captions, args.unit, args.up,
                                args.max_seconds)
    return finish_conversion(conversion, args)


if __name__ == "__main__":
    sys.exit(main())
