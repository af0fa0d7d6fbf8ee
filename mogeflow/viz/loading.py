"""Motions to draw, from files or from a dataset split."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mogeflow.motion.motion import Motion
from mogeflow.viz.scene import as_motion


def load_motion(path: str | Path, *, skeleton: str = "humanml3d") -> Motion:
    """Read a motion file: a mogeflow `.npz` (Motion.save), or a `.npy` of (T, J, 3) joints
    (MoMask's and HumanML3D's new_joints) or (T, D) features (new_joint_vecs). A .npy carries
    no caption: `text` is None and `meta["source"]` names the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no motion file at {path}")
    if path.suffix == ".npz":
        return Motion.load(path)
    if path.suffix != ".npy":
        raise ValueError(f"{path}: expected a .npy (joints or features) or .npz (Motion) file")
    array = np.load(path, allow_pickle=False)
    try:
        motion = as_motion(array, skeleton=skeleton)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None
    motion.meta["source"] = str(path)
    return motion


def dataset_motions(dataset, split: str = "test", count: int = 3) -> list[Motion]:
    """`count` samples of a `MotionDataset` split with distinct first captions (mirrored
    copies and repeated spans are skipped), as Motions; meta names the sample."""
    samples = dataset.split(split)
    if not samples:
        raise ValueError(f"split {split!r} of {dataset.name} has no samples")
    picked, seen = [], set()
    for s in samples:
        if s.texts[0] not in seen:
            seen.add(s.texts[0])
            picked.append(s)
        if len(picked) == count:
            break
    return [Motion.from_features(s.features, skeleton=dataset.skeleton.name, fps=dataset.fps,
                                 text=s.texts[0], meta={"sample": s.name}) for s in picked]
