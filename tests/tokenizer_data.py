"""A small HumanML3D-layout folder cut from the real fixture clips, for tokenizer tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from conftest import fixture_path

from mogeflow.motion.features import mirror


def real_clips() -> list[np.ndarray]:
    """The two real feature clips of the fixtures and their mirror images, (T, 263) each."""
    a = np.load(fixture_path("humanml3d_sample/new_joint_vecs/012314.npy")).astype(np.float32)
    b = np.load(fixture_path("momask_example/000612.npy")).astype(np.float32)
    return [a, b, mirror(a), mirror(b)]


def make_folder(root: Path) -> Path:
    """12 clips (overlapping 100-frame pieces of the real clips): 8 train, 2 val, 2 test."""
    clips = []
    for c in real_clips():
        for start in (0, 35, 69):
            clips.append(c[start:start + 100])
    root.mkdir(parents=True, exist_ok=True)
    (root / "new_joint_vecs").mkdir(exist_ok=True)
    (root / "texts").mkdir(exist_ok=True)
    names = [f"{i:06d}" for i in range(len(clips))]
    for name, c in zip(names, clips, strict=True):
        np.save(root / "new_joint_vecs" / f"{name}.npy", c)
        (root / "texts" / f"{name}.txt").write_text("a person moves#a/DET person/NOUN "
                                                     "move/VERB#0.0#0.0\n")
    frames = np.concatenate(clips)
    np.save(root / "Mean.npy", frames.mean(0).astype(np.float32))
    np.save(root / "Std.npy", np.maximum(frames.std(0), 1e-3).astype(np.float32))
    order = [0, 1, 3, 5, 6, 7, 9, 11, 2, 8, 4, 10]
    for split, part in (("train", order[:8]), ("val", order[8:10]), ("test", order[10:])):
        (root / f"{split}.txt").write_text("".join(f"{names[i]}\n" for i in part))
    return root
