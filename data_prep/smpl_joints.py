"""SMPL-family joint positions -> a HumanML3D-layout folder (the AMASS route HumanML3D takes).

Input: a folder of ``NAME.npy`` arrays (T, J, 3) with J >= 22 joints in SMPL order (SMPL,
SMPL-H and SMPL-X share their first 22 joints: pelvis, hips, spine, knees, ..., wrists), in
metres, or ``NAME.npz`` files holding such an array under "joints" (optionally with the
frame rate under "fps" or "mocap_framerate", as AMASS stores it). Only the first 22 joints
are kept. Clips are turned to Y up (AMASS bodies are Z up: pass ``--up z``), resampled to
20 fps and cut into windows of at most 9.8 s.

Command line:
``python -m data_prep.smpl_joints IN_DIR OUT_DIR --fps 120 [--up z] [--captions captions.csv]``
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from data_prep.bvh_folder import to_y_up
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

FPS_KEYS = ("fps", "mocap_framerate")


def load_joint_file(path: str | Path, fps: float | None = None) -> tuple[np.ndarray, float]:
    """Read one joint-position file.

    Args:
        path: ``.npy`` (T, J, 3) or ``.npz`` with "joints" (and optionally "fps" /
            "mocap_framerate").
        fps: frame rate; required for .npy, overrides the .npz's own when given.

    Returns:
        ((T, 22, 3) float64 positions, fps).

    Raises:
        ValueError: wrong shape, fewer than 22 joints, NaN/inf, fewer than 2 frames, or no
            frame rate; the message names the file.
    """
    path = Path(path)
    file_fps = None
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as data:
            if "joints" not in data:
                raise ValueError(f"{path}: an .npz joint file needs a 'joints' array, found "
                                 f"{sorted(data.files)}")
            joints = data["joints"]
            for key in FPS_KEYS:
                if key in data:
                    file_fps = float(data[key])
                    break
    else:
        joints = np.load(path, allow_pickle=False)
    rate = fps if fps is not None else file_fps
    if rate is None or not rate > 0:
        raise ValueError(f"{path}: no frame rate; pass --fps (or store 'fps' in the .npz)")
    if joints.ndim != 3 or joints.shape[-1] != 3 or joints.shape[1] < 22:
        raise ValueError(f"{path}: joints must be (T, J >= 22, 3) SMPL-order positions, got "
                         f"{joints.shape}")
    if joints.shape[0] < 2:
        raise ValueError(f"{path}: need at least 2 frames, got {joints.shape[0]}")
    joints = joints[:, :22].astype(np.float64)
    if not np.isfinite(joints).all():
        bad = np.unique(np.nonzero(~np.isfinite(joints))[0])
        raise ValueError(f"{path}: NaN or inf at frames {bad[:10].tolist()}")
    return joints, float(rate)


def convert_folder(in_dir: str | Path, fps: float | None = None, up: str = "y",
                   captions: dict[str, list[CaptionSpan]] | None = None,
                   max_seconds: float = MAX_SECONDS) -> list[ConvertedClip]:
    """Every ``*.npy``/``*.npz`` under a folder -> 20-fps Y-up windows.

    Files that fail to load are skipped with one warning listing each file and its error.
    """
    if up not in ("y", "z"):
        raise ValueError(f"up must be 'y' or 'z', got {up!r}")
    in_dir = Path(in_dir)
    paths = sorted(p for p in in_dir.rglob("*") if p.suffix in (".npy", ".npz"))
    if not paths:
        raise FileNotFoundError(f"{in_dir} holds no .npy/.npz joint files")
    clips, failed = [], []
    for path in tqdm(paths, desc="converting joints", unit="file", leave=False):
        try:
            joints, rate = load_joint_file(path, fps)
        except ValueError as err:
            failed.append(str(err))
            continue
        joints = resample(to_y_up(joints, up), rate, TARGET_FPS)
        stem = "_".join(path.relative_to(in_dir).with_suffix("").parts)
        spans = (captions or {}).get(path.stem, [])
        clips.extend(windowed_clips(stem, joints, spans, str(path),
                                    {"source_fps": rate, "up": up}, max_seconds))
    if failed:
        warnings.warn(f"skipped {len(failed)} of {len(paths)} joint files:\n" +
                      "\n".join(failed), stacklevel=2)
    if not clips:
        raise ValueError(f"none of the {len(paths)} joint files under {in_dir} converted")
    return clips


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m data_prep.smpl_joints",
        description="Convert SMPL-order joint positions into a HumanML3D-layout folder.")
    parser.add_argument("in_dir", type=Path, help="folder of NAME.npy (T, J>=22, 3) or .npz")
    parser.add_argument("out_dir", type=Path, help="output HumanML3D-layout folder")
    parser.add_argument("--fps", type=float, help="source frame rate (required for .npy)")
    parser.add_argument("--up", choices=["y", "z"], default="y",
                        help="up axis of the input (AMASS: z; default y)")
    parser.add_argument("--captions", type=Path,
                        help="CSV name,caption[,start,end] keyed by file stem")
    parser.add_argument("--max-seconds", type=float, default=MAX_SECONDS)
    parser.add_argument("--split", default="auto", choices=["auto", "train", "val", "test"])
    parser.add_argument("--mirror", action="store_true", help="also write M-prefixed mirrors")
    args = parser.parse_args(argv)
    captions = read_captions_csv(args.captions) if args.captions else None
    clips = convert_folder(args.in_dir, args.fps, args.up, captions, args.max_seconds)
    out = write_humanml3d_folder(clips, args.out_dir, split=args.split, mirror=args.mirror)
    print(f"wrote {len(clips)} clips to {out}")


if __name__ == "__main__":
    main()
