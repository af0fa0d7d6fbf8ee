"""BVH export onto a user's rig: how well the motion survives the trip, and how fast.

Per template rig and motion: write the motion onto the rig (`retarget_to_rig`), read it back
through the BVH importer with the rig's own mapping, and compare the directions of the bones
the writer aims (median / p95 / max degrees, and the worst bone); the floor (lowest foot point
over the clip, and how far the per-frame lowest foot strays from the motion's, both in leg
lengths); seconds per 100 frames (best of 5, the template already read).

Templates: two characters made from MoMask's SMPL template by `tests.data.make_rigs`
(Mixamo A-pose in cm; HumanIK Z-up in inches with bent rest knees and six channels per
joint) and three real rigs: MoMask's SMPL template, the cgspeed CMU rig of 01_01.bvh and the
Biovision rig of Boxing_Toes.bvh. Motions: HumanML3D clip 012314 (real capture) and MoMask's
generated 000612. Needs ../shared/fixtures.
"""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import numpy as np

from bench.common import best_of, write_result
from data_prep.bvh_folder import convert_bvh
from mogeflow.motion.bvh import read_bvh, save_bvh
from mogeflow.motion.bvh_retarget import LEG_BONES, retarget_to_rig
from mogeflow.motion.features import joints_from_features
from mogeflow.motion.rigs import HUMANML3D_KEYS, detect_mapping

FIXTURES = Path(__file__).resolve().parents[2] / "shared" / "fixtures"
FEET = [7, 8, 10, 11]


def _leg(points: np.ndarray) -> float:
    return float(sum(np.linalg.norm(points[:, b] - points[:, a], axis=-1).mean()
                     for a, b in LEG_BONES) / 2)


def measure(joints: np.ndarray, template: Path, out: Path) -> dict:
    """One motion onto one template, read back: the errors of the module docstring."""
    result = retarget_to_rig(joints, template)
    path = save_bvh(result.bvh, out)
    back = convert_bvh(path, detect_mapping(read_bvh(template)), unit=1.0).joints
    errors = []
    for a, b in result.bones:
        u, v = joints[:, b] - joints[:, a], back[:, b] - back[:, a]
        cos = np.sum(u * v, -1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
        errors.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    errors = np.array(errors)
    worst = int(np.argmax(errors.max(axis=1)))
    rig_low = back[:, FEET, 1].min(axis=1) / _leg(back)
    motion_low = joints[:, FEET, 1].min(axis=1) / _leg(joints)
    rig = read_bvh(template)  # timed without parsing the file (a mocap file holds its motion)
    seconds = best_of(lambda: retarget_to_rig(joints, rig), repeats=5)
    return {
        "mapping": result.mapping, "up": result.up, "bones_measured": len(result.bones),
        "bone_direction_deg": {"median": float(np.median(errors)),
                               "p95": float(np.percentile(errors, 95)),
                               "max": float(errors.max()),
                               "worst_bone": "{} -> {}".format(
                                   *(HUMANML3D_KEYS[k] for k in result.bones[worst]))},
        "floor_legs": {"lowest_foot_over_clip": float(rig_low.min()),
                       "lowest_foot_tracking_max": float(
                           np.abs(rig_low - (motion_low - motion_low.min())).max())},
        "root_scale_template_units_per_m": result.scale,
        "seconds_per_100_frames": 100 * seconds / len(joints),
    }


def main() -> None:
    from tests.data.make_rigs import write_templates

    motions = {
        "012314_real": np.load(FIXTURES / "humanml3d_sample" / "new_joints" / "012314.npy"
                               ).astype(np.float64),
        "000612_momask_generated": joints_from_features(
            np.load(FIXTURES / "momask_example" / "000612.npy")),
    }
    results = {}
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Boxing_Toes's frame-count defect
        templates = {**write_templates(tmp, FIXTURES),
                     "smpl_momask": FIXTURES / "momask_example" / "smpl_template.bvh",
                     "cmu_cgspeed": FIXTURES / "mocap" / "cmu_bvh" / "01_01.bvh",
                     "biovision_boxing": FIXTURES / "mocap" / "bvh_edge_cases" /
                     "Boxing_Toes.bvh"}
        for name, template in templates.items():
            results[name] = {motion: measure(joints, template, Path(tmp) / f"{name}.bvh")
                             for motion, joints in motions.items()}
    write_result("bvh_rig", {
        "what": "motion -> template rig -> BVH importer with the rig's mapping; directions of "
                "the bones the writer aims, floor in leg lengths, seconds per 100 frames",
        "frames": {name: len(j) for name, j in motions.items()},
        "templates": results})


if __name__ == "__main__":
    main()
