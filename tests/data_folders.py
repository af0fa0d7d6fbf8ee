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
