"""The real motion capture among the shared fixtures, as clips ready for the built-in corpus.

`real_fixture_clips(fixtures_dir)` converts every fixture clip into 20-fps HumanML3D joints
(metres, Y up) with three captions from its action label:

- the 20 DeepMimic clips (`data_prep.deepmimic`; looping clips tiled to at least 2 s, so a
  counted action such as a backflip is captioned with its number of repetitions);
- the two CMU clips (`data_prep.bvh_folder`), cut into the spans listed in `CMU_SEGMENTS`.
  The CMU files are 23 s and 38 s, longer than HumanML3D's 9.8 s limit, and their content
  changes over time, so each span was chosen by reading the motion (root height, foot
  heights, heading per second) and labelled with what happens in it. The parts of 01_03
  outside its two climbing spans (walking about and reaching up) are not used, since no
  label describes them reliably.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from data_prep.bvh_folder import convert_bvh
from data_prep.captions import action_captions
from data_prep.deepmimic import ACTIONS, convert_clip, read_urdf_body
from data_prep.humanml3d_folder import TARGET_FPS


@dataclass(frozen=True)
class RealClip:
    """One real mocap clip on the HumanML3D skeleton.

    Attributes:
        name: unique clip name, e.g. "deepmimic_humanoid3d_walk", "cmu_01_01_00".
        joints: (T, 22, 3) float32 positions, metres, Y up, 20 fps.
        captions: three captions from the action label.
        action: the action label (a key of `data_prep.captions.ACTION_CAPTIONS`).
        source: "deepmimic" or "cmu".
    """

    name: str
    joints: np.ndarray
    captions: list[str]
    action: str
    source: str


# (file stem, start s, end s, action label) of the CMU spans; see the module docstring.
CMU_SEGMENTS: tuple[tuple[str, float, float, str], ...] = (
    ("01_01", 0.5, 10.3, "jump forward and turn around"),
    ("01_01", 10.3, 18.3, "jump forward and turn around"),
    ("01_01", 18.3, 22.9, "jump forward"),
    ("01_03", 2.5, 12.3, "climb up and down"),
    ("01_03", 19.5, 28.0, "climb up and down"),
)


def real_fixture_clips(fixtures_dir: str | Path) -> list[RealClip]:
    """Every real mocap clip of the shared fixtures, converted (20 DeepMimic + 5 CMU spans).

    Args:
        fixtures_dir: the shared fixtures folder (holding ``mocap/deepmimic`` and
            ``mocap/cmu_bvh``).

    Raises:
        FileNotFoundError: a fixture file is missing (the message names it).
    """
    root = Path(fixtures_dir)
    deepmimic_dir = root / "mocap" / "deepmimic"
    cmu_dir = root / "mocap" / "cmu_bvh"
    needed = [deepmimic_dir / "humanoid.urdf"] + \
        [deepmimic_dir / f"{stem}.txt" for stem in ACTIONS] + \
        [cmu_dir / f"{stem}.bvh" for stem in sorted({s[0] for s in CMU_SEGMENTS})]
    missing = [str(p) for p in needed if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"real mocap fixtures missing: {missing}")
    body = read_urdf_body(deepmimic_dir / "humanoid.urdf")
    clips = []
    for stem, action in ACTIONS.items():
        joints, clip = convert_clip(deepmimic_dir / f"{stem}.txt", body)
        clips.append(RealClip(name=f"deepmimic_{stem}", joints=joints.astype(np.float32),
                              captions=action_captions(action, clip.repetitions),
                              action=action, source="deepmimic"))
    converted = {}
    for i, (stem, start, end, action) in enumerate(CMU_SEGMENTS):
        if stem not in converted:
            converted[stem] = convert_bvh(cmu_dir / f"{stem}.bvh").joints
        joints = converted[stem]
        a, b = round(start * TARGET_FPS), min(round(end * TARGET_FPS), len(joints))
        index = sum(1 for s in CMU_SEGMENTS[:i] if s[0] == stem)
        clips.append(RealClip(name=f"cmu_{stem}_{index:02d}",
                              joints=joints[a:b].astype(np.float32),
                              captions=action_captions(action), action=action, source="cmu"))
    return clips
