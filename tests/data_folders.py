"""Small HumanML3D-layout folders made from the real fixture clip, for the data tests.

Clips are crops and the left/right mirror of the official clip 012314 (170 frames), with
caption lines in the official format; one caption is a sub-span.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mogeflow.motion import mirror

CAPTIONS = {
    "walk": ["a person walks forward and then stops.#a/DET person/NOUN walk/VERB forward/ADV "
             "and/CCONJ then/ADV stop/VERB#0.0#0.0",
             "someone takes a few steps forward.#someone/PRON take/VERB a/DET few/ADJ "
             "step/NOUN forward/ADV#0.0#0.0"],
    "walk_span": ["a man walks in a straight line.#a/DET man/NOUN walk/VERB in/ADP a/DET "
                  "straight/ADJ line/NOUN#0.0#0.0",
                  "the person raises both arms.#the/DET person/NOUN raise/VERB both/DET "
                  "arm/NOUN#1.0#4.5"],
    "short": ["a person steps once.#a/DET person/NOUN step/VERB once/ADV#0.0#0.0"],
}


def write_folder(root: Path, fixture_dir: Path, *, with_stats: bool = True) -> Path:
    """Write a 6-clip folder: train 3, val 1, test 2 (one of them too short to keep).

    Clips (frames): A 170 whole, B 0:130 with a 1.0-4.5 s sub-span, MA mirror of A,
    C 20:120 (100), D 0:30 (too short for the 40-frame minimum), E 0:90 (90).
    """
    full = np.load(fixture_dir / "new_joint_vecs" / "012314.npy")
    clips = {"A": (full, "walk"), "B": (full[:130], "walk_span"),
             "MA": (mirror(full), "walk"), "C": (full[20:120], "walk"),
             "D": (full[:30], "short"), "E": (full[:90], "walk")}
    (root / "new_joint_vecs").mkdir(parents=True)
    (root / "texts").mkdir()
    for name, (x, caps) in clips.items():
        np.save(root / "new_joint_vecs" / f"{name}.npy", x.astype(np.float32))
        (root / "texts" / f"{name}.txt").write_text("\n".join(CAPTIONS[caps]) + "\n")
    (root / "train.txt").write_text("A\nB\nMA\n")
    (root / "val.txt").write_text("C\n")
    (root / "test.txt").write_text("D\nE\n")
    if with_stats:
        for file in ("Mean.npy", "Std.npy"):
            (root / file).write_bytes((fixture_dir / file).read_bytes())
    return root


# KIT-ML joint -> nearest HumanML3D joint of the fixture clip (toes are extrapolated).
_KIT_FROM_SMPL = [0, 3, 9, 12, 15, 17, 19, 21, 16, 18, 20, 2, 5, 8, 11, -11, 1, 4, 7, 10, -10]


def kit_features(fixture_dir: Path) -> np.ndarray:
    """(169, 251) KIT-ML features of the fixture clip's joints placed on the KIT skeleton (mm)."""
    from mogeflow.motion import features_from_joints

    smpl = np.load(fixture_dir / "new_joints" / "012314.npy").astype(np.float64)
    kit = np.empty((len(smpl), 21, 3))
    for k, j in enumerate(_KIT_FROM_SMPL):
        if j >= 0:
            kit[:, k] = smpl[:, j]
        else:  # toe: half a foot length beyond the foot joint, away from the ankle
            kit[:, k] = smpl[:, -j] + 0.5 * (smpl[:, -j] - smpl[:, -j - 3])
    return features_from_joints(kit * 1000.0, "kit")


def write_kit_folder(root: Path, fixture_dir: Path) -> Path:
    """A 2-clip KIT-ML folder (251 dims): K1 the whole clip, K2 its first 30 frames."""
    from mogeflow.data import feature_statistics

    x = kit_features(fixture_dir)
    (root / "new_joint_vecs").mkdir(parents=True)
    (root / "texts").mkdir()
    for name, clip in (("K1", x), ("K2", x[:30])):
        np.save(root / "new_joint_vecs" / f"{name}.npy", clip)
        (root / "texts" / f"{name}.txt").write_text(CAPTIONS["walk"][0] + "\n")
    (root / "train.txt").write_text("K1\nK2\n")
    mean, std = feature_statistics(x, "kit")
    np.save(root / "Mean.npy", mean)
    np.save(root / "Std.npy", std)
    return root
