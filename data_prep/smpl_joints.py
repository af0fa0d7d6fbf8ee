"""SMPL-family joint positions -> a HumanML3D-layout folder (the AMASS route HumanML3D takes).

Input: a folder of joint-position files, (T, J, 3) per clip (or (T, 3J) flattened):

- ``NAME.npy``: the array;
- ``NAME.npz``: the array under "joints" (or ``--key``), optionally the frame rate under "fps"
  or "mocap_framerate", as AMASS stores it;
- ``NAME.pt`` / ``NAME.pth``: a tensor, or a dict of tensors holding it under "joints" (or
  ``--key``), read with ``torch.load(weights_only=True)`` (no pickled objects run).

``--key`` picks an entry and/or a slice of its joint axis (axis 1): ``--key body``,
``--key "joints[0:22]"``, ``--key "[0:66]"`` (columns 0..65 of a flattened (T, 3J) array).

Joint order (``--joint-order``): "smpl24", "smplh52" and "smplx55" check the joint count and
take the first 22 joints, which the three models share (pelvis, hips, spine, knees, ...,
wrists); a JSON file holding a list of 22 indices (the file's joint for each HumanML3D joint,
in HumanML3D order) reads any other order. Without it, any J >= 22 is read as SMPL order.

Units (``--unit``, default metres) and up axis (``--up``, default y; AMASS bodies are Z up)
are converted to metres, Y up. Before writing, each clip must look like a human body, or it
is refused with an error suggesting ``--joint-order`` / ``--up`` / ``--unit``:

- every bone is rigid: in 95% of frames its length is within `MAX_BONE_STRETCH` of its median
  (the other 5% allow for frames interpolated across fast motion, which shorten a bone);
- the standing height (ankle-to-head chain plus `ANKLE_AND_CROWN_M`) is within
  `STANDING_HEIGHT_M`;
- after the usual floor alignment (floor = the clip's lowest joint), a foot joint comes
  within `MAX_FOOT_LIFT_M` of the floor in some frame.

Clips are resampled to 20 fps and cut into windows of at most 9.8 s. A file that fails is
skipped with a warning and listed in conversion.json (exit status: `data_prep.humanml3d_folder`).

Command line:
``python -m data_prep.smpl_joints IN_DIR OUT_DIR --fps 120 [--up z] [--unit m]
[--joint-order smplh52] [--key joints] [--captions captions.csv] [--overwrite] [--strict]``
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import zipfile
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from data_prep.bvh_folder import UNITS, parse_unit, to_y_up, unit_argument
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
from mogeflow.motion.skeleton import get_skeleton

FPS_KEYS = ("fps", "mocap_framerate")
SUFFIXES = (".npy", ".npz", ".pt", ".pth")
# SMPL, SMPL-H and SMPL-X put the same 22 body joints first.
JOINT_ORDERS = {"smpl24": 24, "smplh52": 52, "smplx55": 55}
MAX_BONE_STRETCH = 0.05
# Real clips measured: ankle-to-head chains of 1.40 (CMU) to 1.58 m (HumanML3D 012314); the
# ankle joint sits ~8 cm above the sole and the crown ~12 cm above the head joint.
ANKLE_AND_CROWN_M = 0.2
STANDING_HEIGHT_M = (1.2, 2.2)
# The highest lowest-foot among the real fixture clips is 5.7 cm (DeepMimic's get-up from
# face down, which starts lying on the floor).
MAX_FOOT_LIFT_M = 0.075
_KEY = re.compile(r"^(?P<entry>[^\[\]]*)(\[(?P<start>-?\d*):(?P<stop>-?\d*)\])?$")
_HINT = ("check --joint-order (are the file's joints in SMPL order?), --up (AMASS is z) and "
         "--unit (m, cm, mm)")


def parse_key(key: str | None) -> tuple[str | None, slice]:
    """``ENTRY``, ``ENTRY[A:B]`` or ``[A:B]`` -> (entry or None, slice of the joint axis)."""
    if key is None:
        return None, slice(None)
    match = _KEY.match(key.strip())
    if match is None:
        raise ValueError(f"--key must be ENTRY, ENTRY[START:STOP] or [START:STOP], got {key!r}")
    bound = [int(v) if v else None for v in (match["start"], match["stop"])]
    return match["entry"] or None, slice(*bound)


def _as_array(value, path: Path, what: str) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().numpy()
    if isinstance(value, np.ndarray):
        return value
    raise ValueError(f"{path}: {what} is a {type(value).__name__}, not an array/tensor")


def _load_numpy(path: Path):
    """np.load without pickles; a damaged file is a ValueError naming it."""
    try:
        data = np.load(path, allow_pickle=False)
        return {k: data[k] for k in data.files} if path.suffix == ".npz" else data
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as err:
        raise ValueError(f"{path}: not a readable {path.suffix} array file ({err})") from None


def _entries(path: Path) -> dict:
    """A .npz or .pt/.pth file's entries; a .pt/.pth holding one tensor is {"": tensor}."""
    if path.suffix == ".npz":
        return _load_numpy(path)
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises UnpicklingError / RuntimeError for foreign files
        raise ValueError(f"{path}: not a tensor file torch.load(weights_only=True) can read "
                         f"({type(err).__name__}: {err}); save plain tensors or a dict of "
                         "tensors") from None
    return data if isinstance(data, dict) else {"": data}


def joint_indices(order: str | None, num_joints: int, path: str | Path) -> list[int]:
    """Indices of the 22 HumanML3D joints among a file's `num_joints` for a joint order.

    Args:
        order: None (SMPL order, any J >= 22), "smpl24" / "smplh52" / "smplx55", or the path
            of a JSON list of 22 indices.

    Raises:
        ValueError: the count does not match the order, or a bad index file.
    """
    if order is None or order in JOINT_ORDERS:
        expected = JOINT_ORDERS.get(order)
        if num_joints < 22 or (expected is not None and num_joints != expected):
            need = f"{expected}" if expected is not None else ">= 22"
            raise ValueError(f"{path}: has {num_joints} joints, joint order "
                             f"{order or 'smpl'} needs {need}; {_HINT}")
        return list(range(22))
    file = Path(order)
    try:
        data = json.loads(file.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"--joint-order {order}: not one of {sorted(JOINT_ORDERS)} and not a "
                         f"readable JSON list of 22 joint indices ({err})") from None
    if not (isinstance(data, list) and len(data) == 22 and
            all(isinstance(i, int) and not isinstance(i, bool) for i in data)):
        raise ValueError(f"{file}: a joint order file is a JSON list of 22 integer indices "
                         "(the file's joint for each HumanML3D joint, in HumanML3D order)")
    bad = [i for i in data if not 0 <= i < num_joints]
    if bad:
        raise ValueError(f"{path}: joint order {file} names indices {bad}, but the file has "
                         f"{num_joints} joints")
    return data


def load_joint_file(path: str | Path, fps: float | None = None, key: str | None = None,
                    joint_order: str | None = None) -> tuple[np.ndarray, float]:
    """Read one joint-position file (formats in the module docstring).

    Args:
        path: ``.npy``, ``.npz``, ``.pt`` or ``.pth``.
        fps: frame rate; required unless the file stores one, overrides it when given.
        key: entry and/or joint slice (`parse_key`); default entry "joints".
        joint_order: see `joint_indices`.

    Returns:
        ((T, 22, 3) float64 positions in file units and axes, fps).

    Raises:
        ValueError: a missing entry, wrong shape, NaN/inf, fewer than 2 frames, or no frame
            rate; the message names the file.
    """
    path = Path(path)
    entry, columns = parse_key(key)
    file_fps = None
    if path.suffix == ".npy":
        if entry is not None:
            raise ValueError(f"{path}: an .npy file holds one array, --key can only slice it "
                             f"([START:STOP]), got entry {entry!r}")
        joints = _load_numpy(path)
    else:
        data = _entries(path)
        name = entry if entry is not None else ("" if "" in data else "joints")
        if name not in data:
            raise ValueError(f"{path}: no entry {name!r}; it holds {sorted(map(str, data))}. "
                             "Pass --key ENTRY")
        joints = _as_array(data[name], path, f"entry {name!r}")
        for k in FPS_KEYS:
            if k in data:
                value = data[k]
                file_fps = float(value.item() if hasattr(value, "item") else value)
                break
    rate = fps if fps is not None else file_fps
    if rate is None or not rate > 0:
        raise ValueError(f"{path}: no frame rate; pass --fps (or store 'fps' in the file)")
    if joints.ndim >= 2:
        joints = joints[:, columns]
    if joints.ndim == 2 and joints.shape[1] % 3 == 0:
        joints = joints.reshape(len(joints), -1, 3)
    if joints.ndim != 3 or joints.shape[-1] != 3:
        raise ValueError(f"{path}: joints must be (T, J, 3) or (T, 3J) positions, got "
                         f"{joints.shape}")
    if joints.shape[0] < 2:
        raise ValueError(f"{path}: need at least 2 frames, got {joints.shape[0]}")
    joints = joints[:, joint_indices(joint_order, joints.shape[1], path)].astype(np.float64)
    if not np.isfinite(joints).all():
        bad = np.unique(np.nonzero(~np.isfinite(joints))[0])
        raise ValueError(f"{path}: NaN or inf at frames {bad[:10].tolist()}")
    return joints, float(rate)


def check_plausible(joints: np.ndarray, path: str | Path) -> None:
    """Refuse (T, 22, 3) metres, Y up that do not look like a human body (module docstring).

    Raises:
        ValueError: a zero-length or stretching bone, a standing height outside
            `STANDING_HEIGHT_M`, or feet that never come near the floor; the message names
            the file and suggests --joint-order / --up / --unit.
    """
    parents = np.asarray(get_skeleton("humanml3d").parents)
    lengths = np.linalg.norm(joints[:, 1:] - joints[:, parents[1:]], axis=-1)  # (T, 21)
    median = np.median(lengths, axis=0)
    zero = np.nonzero(~(median > 1e-4))[0]
    if len(zero):
        child = int(zero[0]) + 1
        raise ValueError(f"{path}: bone {parents[child]} -> {child} has zero length "
                         f"({median[child - 1]:.2g} m); {_HINT}")
    stretch = np.percentile(np.abs(lengths - median) / median, 95, axis=0)
    worst = int(np.argmax(stretch))
    if stretch[worst] > MAX_BONE_STRETCH:
        raise ValueError(f"{path}: bone {parents[worst + 1]} -> {worst + 1} changes length by "
                         f"{stretch[worst]:.0%} in 5% of the frames (a body's bones are rigid "
                         f"within {MAX_BONE_STRETCH:.0%}); {_HINT}")
    # Ankle -> knee -> hip -> pelvis (mean of both legs), then the spine to the head joint.
    leg = (median[[6, 3, 0]].sum() + median[[7, 4, 1]].sum()) / 2
    height = leg + median[[2, 5, 8, 11, 14]].sum() + ANKLE_AND_CROWN_M
    low, high = STANDING_HEIGHT_M
    if not low <= height <= high:
        raise ValueError(f"{path}: the body would stand {height:.2f} m tall, outside "
                         f"{low}-{high} m; {_HINT}")
    floor = joints[..., 1].min()
    lift = (joints[:, [7, 8, 10, 11], 1].min(axis=1) - floor).min()
    if lift > MAX_FOOT_LIFT_M:
        raise ValueError(f"{path}: after floor alignment the feet never come within "
                         f"{MAX_FOOT_LIFT_M * 100:.1f} cm of the floor (closest "
                         f"{lift * 100:.1f} cm); another joint is lowest; {_HINT}")


def convert_folder(in_dir: str | Path, fps: float | None = None, up: str = "y",
                   captions: dict[str, list[CaptionSpan]] | None = None,
                   max_seconds: float = MAX_SECONDS, unit: float | str = "m",
                   key: str | None = None, joint_order: str | None = None
                   ) -> FolderConversion:
    """Every joint file (``.npy``/``.npz``/``.pt``/``.pth``) under a folder -> 20-fps Y-up
    windows in metres.

    A file that fails to load or to pass `check_plausible` is skipped: one warning lists each
    such file and why, and the result's `skipped` holds them.

    Raises:
        FileNotFoundError: the folder holds no joint file. ValueError: a bad `up` or `unit`.
    """
    if up not in ("y", "z"):
        raise ValueError(f"up must be 'y' or 'z', got {up!r}")
    scale = parse_unit(unit, "unit")
    parse_key(key)
    in_dir = Path(in_dir)
    paths = sorted(p for p in in_dir.rglob("*") if p.suffix in SUFFIXES)
    if not paths:
        raise FileNotFoundError(f"{in_dir} holds no {'/'.join(SUFFIXES)} joint files")
    clips, skipped, frames = [], [], {}
    for path in tqdm(paths, desc="converting joints", unit="file", leave=False):
        try:
            joints, rate = load_joint_file(path, fps, key, joint_order)
            joints = to_y_up(joints, up) * scale
            check_plausible(joints, path)
        except (ValueError, OSError) as err:
            skipped.append(skip_record(path, err))
            continue
        joints = resample(joints, rate, TARGET_FPS)
        stem = "_".join(path.relative_to(in_dir).with_suffix("").parts)
        frames[path.stem] = len(joints)
        spans = (captions or {}).get(path.stem, [])
        meta = {"source_fps": rate, "up": up, "unit": unit,
                "joint_order": joint_order or "smpl (first 22 joints)"}
        clips.extend(windowed_clips(stem, joints, spans, str(path), meta, max_seconds))
    warn_skipped(skipped, len(paths), "joint files")
    return FolderConversion(clips, skipped, caption_problems(captions, frames))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m data_prep.smpl_joints",
        description="Convert SMPL-order joint positions into a HumanML3D-layout folder.")
    parser.add_argument("in_dir", type=Path,
                        help="folder of NAME.npy / .npz / .pt / .pth joint positions")
    parser.add_argument("out_dir", type=Path, help="output HumanML3D-layout folder")
    parser.add_argument("--fps", type=float, help="source frame rate (required unless the "
                        "files store one)")
    parser.add_argument("--up", choices=["y", "z"], default="y",
                        help="up axis of the input (AMASS: z; default y)")
    parser.add_argument("--unit", type=unit_argument, default="m",
                        help=f"input unit: {', '.join(UNITS)} or metres per unit (default m)")
    parser.add_argument("--joint-order", metavar="ORDER",
                        help=f"{' | '.join(JOINT_ORDERS)} | FILE.json (a list of 22 indices); "
                        "default: SMPL order, any J >= 22")
    parser.add_argument("--key", help="entry of a .npz/.pt dict and/or a joint slice: "
                        "ENTRY, ENTRY[START:STOP] or [START:STOP] (default entry 'joints')")
    parser.add_argument("--captions", type=Path,
                        help="CSV name,caption[,start,end] keyed by file stem")
    parser.add_argument("--max-seconds", type=float, default=MAX_SECONDS)
    add_output_arguments(parser)
    args = parser.parse_args(argv)
    try:
        order_file = None if args.joint_order in JOINT_ORDERS else args.joint_order
        inputs = tuple(p for p in (args.in_dir, args.captions, order_file) if p)
        check_output_folder(args.out_dir, args.overwrite, inputs)
        parse_key(args.key)
        captions = read_captions_csv(args.captions) if args.captions else None
    except (FileExistsError, ValueError) as err:
        parser.error(str(err))
    conversion = convert_folder(args.in_dir, args.fps, args.up, captions, args.max_seconds,
                                args.unit, args.key, args.joint_order)
    return finish_conversion(conversion, args)


if __name__ == "__main__":
    sys.exit(main())
