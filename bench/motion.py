"""Throughput of the motion representation.

Targets (issue 2): `features_from_joints` >= 20,000 frames/s on one core for a 10,000-frame
clip; `joints_from_features` <= 10 ms for a (64, 196, 263) batch on 2 cores.
"""

from __future__ import annotations

import numpy as np
import torch

from bench.common import best_of, write_result
from mogeflow.motion import HUMANML3D, features_from_joints, joints_from_features
from mogeflow.motion import rotations as R
from mogeflow.motion.kinematics import forward_kinematics


def long_clip(frames: int = 10_000, seed: int = 0) -> np.ndarray:
    """A smooth 10,000-frame walk-like motion on the uniform skeleton, (frames, 22, 3)."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None] / 20.0
    aa = 0.4 * np.sin(2 * np.pi * t + rng.uniform(0, 2 * np.pi, (1, 22, 3)))
    aa[:, 0] = [0.0, 0.0, 0.0]
    aa[:, 0, 1] = 0.1 * t[:, 0, 0]
    root = np.stack([np.sin(0.1 * t[:, 0, 0]), np.full(frames, 0.93), 1.2 * t[:, 0, 0]], -1)
    return forward_kinematics(R.axis_angle_to_quat(aa), root, HUMANML3D, official=False)


def main() -> None:
    clip = long_clip()
    torch.set_num_threads(1)
    t_features = best_of(lambda: features_from_joints(clip), repeats=3)
    torch.set_num_threads(2)
    features = torch.from_numpy(np.tile(features_from_joints(clip[:197]), (64, 1, 1)))
    with torch.no_grad():
        t_recover = best_of(lambda: joints_from_features(features), repeats=20, warmup=3)
    write_result("motion", {
        "features_from_joints": {"frames": len(clip), "threads": 1, "seconds": t_features,
                                 "frames_per_second": len(clip) / t_features,
                                 "target_frames_per_second": 20_000},
        "joints_from_features": {"batch": list(features.shape), "threads": 2,
                                 "milliseconds": 1000 * t_recover, "target_milliseconds": 10},
    })


if __name__ == "__main__":
    main()
