"""Plain HumanML3D- and KIT-ML-layout folders made from the built-in tiny corpus.

They carry none of the built-in corpus's extras (no attributes/, manifest.json, real.txt or
real-mocap clips), so they stand for a user's own HumanML3D / KIT-ML download:

    new_joint_vecs/NAME.npy  new_joints/NAME.npy  texts/NAME.txt  Mean.npy  Std.npy
    train.txt  val.txt  test.txt  train_val.txt  all.txt

The HumanML3D folder adds the official clip 012314 (features and joints as published) to the
test split, with captions in the official `caption#tokens#start#end` format.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from data_folders import _KIT_FROM_SMPL, CAPTIONS

from mogeflow.data import MotionDataset, feature_statistics
from mogeflow.motion import features_from_joints, joints_from_features
from mogeflow.motion.skeleton import KIT

OFFICIAL_CLIP = "012314"
SPLITS = ("train", "val", "test")


def _plain_clips(builtin: MotionDataset) -> dict[str, list[str]]:
    """Split -> the built-in corpus's synthetic clips (the real-mocap subset left out)."""
    real = set(builtin.real_names)
    return {split: [n for n in builtin.folder.split_names(split)[0] if n not in real]
            for split in SPLITS}


def _write_splits(root: Path, splits: dict[str, list[str]]) -> None:
    for split, names in splits.items():
        (root / f"{split}.txt").write_text("\n".join(names) + "\n")
    (root / "train_val.txt").write_text("\n".join(splits["train"] + splits["val"]) + "\n")
    (root / "all.txt").write_text("\n".join(n for s in SPLITS for n in splits[s]) + "\n")


def write_humanml3d_folder(root: Path, builtin: MotionDataset, fixture_dir: Path) -> Path:
    """The built-in clips and the official clip 012314, in the exact HumanML3D layout."""
    splits = _plain_clips(builtin)
    for sub in ("new_joint_vecs", "new_joints", "texts"):
        (root / sub).mkdir(parents=True)
        for names in splits.values():
            for name in names:
                suffix = ".txt" if sub == "texts" else ".npy"
                (root / sub / f"{name}{suffix}").write_bytes(
                    (builtin.path / sub / f"{name}{suffix}").read_bytes())
        if sub != "texts":
            (root / sub / f"{OFFICIAL_CLIP}.npy").write_bytes(
                (fixture_dir / sub / f"{OFFICIAL_CLIP}.npy").read_bytes())
    (root / "texts" / f"{OFFICIAL_CLIP}.txt").write_text("\n".join(CAPTIONS["walk"]) + "\n")
    splits["test"].append(OFFICIAL_CLIP)
    _write_splits(root, splits)
    for file in ("Mean.npy", "Std.npy"):
        (root / file).write_bytes((builtin.path / file).read_bytes())
    return root


def kit_joints(smpl_joints: np.ndarray, fps: float) -> np.ndarray:
    """(T, 22, 3) HumanML3D joints (m) at `fps` -> (T', 21, 3) KIT-ML joints (mm) at 12.5 fps.

    Each KIT joint takes its nearest SMPL joint (toes half a foot beyond the foot joint), and
    the frames are resampled linearly to KIT-ML's frame rate.
    """
    smpl = np.asarray(smpl_joints, dtype=np.float64)
    kit = np.empty((len(smpl), KIT.num_joints, 3))
    for k, j in enumerate(_KIT_FROM_SMPL):
        kit[:, k] = smpl[:, j] if j >= 0 else smpl[:, -j] + 0.5 * (smpl[:, -j] - smpl[:, -j - 3])
    t_old = np.arange(len(kit)) / fps
    t_new = np.arange(int(t_old[-1] * KIT.fps) + 1) / KIT.fps
    flat = kit.reshape(len(kit), -1)
    resampled = np.stack([np.interp(t_new, t_old, flat[:, c]) for c in range(flat.shape[1])], 1)
    return resampled.reshape(len(t_new), KIT.num_joints, 3) * 1000.0


def write_kit_folder(root: Path, builtin: MotionDataset) -> Path:
    """The built-in synthetic clips retargeted to KIT-ML (251 dims, 21 joints, mm, 12.5 fps)."""
    splits = _plain_clips(builtin)
    for sub in ("new_joint_vecs", "new_joints", "texts"):
        (root / sub).mkdir(parents=True)
    train_features = []
    for split, names in splits.items():
        for name in names:
            joints = kit_joints(np.load(builtin.path / "new_joints" / f"{name}.npy"),
                                builtin.fps)
            features = features_from_joints(joints, "kit").astype(np.float32)
            np.save(root / "new_joints" / f"{name}.npy",
                    joints_from_features(features, "kit").astype(np.float32))
            np.save(root / "new_joint_vecs" / f"{name}.npy", features)
            (root / "texts" / f"{name}.txt").write_bytes(
                (builtin.path / "texts" / f"{name}.txt").read_bytes())
            if split == "train":
                train_features.append(features)
    _write_splits(root, splits)
    mean, std = feature_statistics(np.concatenate(train_features), "kit")
    np.save(root / "Mean.npy", mean)
    np.save(root / "Std.npy", std)
    return root
