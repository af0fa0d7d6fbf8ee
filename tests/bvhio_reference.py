"""The independent BVH reader the tests compare against (bvhio, when installed)."""

from __future__ import annotations

import numpy as np


def worst_position_error(bvhio, path, ours) -> float:
    """Largest |bvhio's world joint position - ours| over every joint and frame of `path`
    (`ours`: our reader's motion of the same file); also checks both see the same joints."""
    root = bvhio.readAsHierarchy(str(path))
    layout = [joint for joint, _, _ in root.layout()]
    assert sorted(j.Name for j in layout) == sorted(ours.joint_names)
    positions = ours.global_positions()
    index = [ours.joint_index(j.Name) for j in layout]
    worst = 0.0
    for frame in range(ours.num_frames):
        root.loadPose(frame)
        ref = np.array([np.array(j.PositionWorld) for j in layout])
        worst = max(worst, float(np.abs(ref - positions[frame, index]).max()))
    return worst
