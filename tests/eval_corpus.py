"""A small HumanML3D-layout corpus for the evaluation tests, made from the real fixture clip.

Four motion variants of the official clip 012314 (as recorded, mirrored left/right, played
backwards, slowed to half speed), each cropped at random offsets and lengths, with captions
that name the variant. Features are computed by `features_from_joints`, so the files are what a
real HumanML3D folder holds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import fixture_path

from mogeflow.data import MotionDataset
from mogeflow.motion import features_from_joints, mirror_joints

CAPTIONS = {
    "plain": [("a person walks forward", "a/DET person/NOUN walk/VERB forward/ADV"),
              ("someone walks ahead", "someone/PRON walk/VERB ahead/ADV")],
    "mirror": [("a person walks forward mirrored", "a/DET person/NOUN walk/VERB forward/ADV "
                "mirrored/ADJ"),
               ("the mirrored walk", "the/DET mirrored/ADJ walk/NOUN")],
    "reverse": [("a person walks backward", "a/DET person/NOUN walk/VERB backward/ADV"),
                ("someone moves back in reverse", "someone/PRON move/VERB back/ADV in/ADP "
                 "reverse/NOUN")],
    "slow": [("a person walks slowly", "a/DET person/NOUN walk/VERB slowly/ADV"),
             ("someone moves very slowly xqzzy", "someone/PRON move/VERB very/ADV slowly/ADV "
              "xqzzy/NOUN")],
}


def variant_joints(joints: np.ndarray, variant: str) -> np.ndarray:
    """(T, 22, 3) -> the named variant of the clip."""
    if variant == "plain":
        return joints
    if variant == "mirror":
        return mirror_joints(joints)
    if variant == "reverse":
        return joints[::-1].copy()
    t = np.arange(0, len(joints) - 1, 0.5)
    i, w = np.floor(t).astype(int), (t % 1)[:, None, None]
    return (1 - w) * joints[i] + w * joints[i + 1]


def write_fixture_corpus(root: Path, joints: np.ndarray, *, clips: dict[str, int],
                         seed: int = 0) -> Path:
    """Write the corpus to `root`; `clips` gives the number of clips per split."""
    rng = np.random.default_rng(seed)
    for sub in ("new_joint_vecs", "new_joints", "texts"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    variants = {v: variant_joints(joints, v) for v in CAPTIONS}
    all_features = []
    k = 0
    for split, n in clips.items():
        names = []
        for _ in range(n):
            variant = list(CAPTIONS)[k % len(CAPTIONS)]
            src = variants[variant]
            length = int(rng.integers(48, min(130, len(src) - 1)))
            start = int(rng.integers(0, len(src) - length))
            clip = src[start:start + length + 1]
            feats = features_from_joints(clip)
            name = f"{k:06d}"
            np.save(root / "new_joints" / f"{name}.npy", clip[:-1].astype(np.float32))
            np.save(root / "new_joint_vecs" / f"{name}.npy", feats)
            lines = [f"{text}#{tokens}#0.0#0.0" for text, tokens in CAPTIONS[variant]]
            (root / "texts" / f"{name}.txt").write_text("\n".join(lines) + "\n")
            names.append(name)
            all_features.append(feats)
            k += 1
        (root / f"{split}.txt").write_text("\n".join(names) + "\n")
    stacked = np.concatenate(all_features)
    np.save(root / "Mean.npy", stacked.mean(0).astype(np.float32))
    np.save(root / "Std.npy", np.maximum(stacked.std(0), 1e-3).astype(np.float32))
    return root


@pytest.fixture(scope="session")
def fixture_corpus(tmp_path_factory):
    """A `MotionDataset` over the fixture-derived corpus (train 96, val 32, test 72 clips)."""
    joints = np.load(fixture_path("humanml3d_sample/new_joints/012314.npy"))
    root = write_fixture_corpus(tmp_path_factory.mktemp("eval_corpus"), joints,
                                clips={"train": 96, "val": 32, "test": 72})
    return MotionDataset(root, use_cache=False, progress=False)


@pytest.fixture
def one_thread():
    """Run a test's torch work on one thread: on a shared 2-core machine, intra-op threads
    spin against other processes and make small models many times slower."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
