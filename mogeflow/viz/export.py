"""Export a motion to the files researchers pass around: BVH for Blender, NPY joints
(T, 22, 3) as MoMask's generation scripts write them, and the set of BVH + MP4 + NPY at once
(the MP4 and GIF writers render, so they live with the renderer: `mogeflow.viz.renderer`)."""

from __future__ import annotations

from pathlib import Path

from mogeflow.motion.skeleton import get_skeleton
from mogeflow.viz.renderer import Renderer, to_mp4
from mogeflow.viz.scene import as_motion


def to_npy(motion, path: str | Path) -> Path:
    """Write the (T, J, 3) float32 joints (metres for HumanML3D)."""
    return as_motion(motion).to_npy(path)


def to_bvh(motion, path: str | Path) -> Path:
    """Write a BVH on the 22-joint SMPL hierarchy (HumanML3D skeleton only)."""
    return as_motion(motion).to_bvh(path)


def export_formats(motion, stem: str | Path, *, renderer: Renderer | None = None, step: int = 1
                   ) -> tuple[list[Path], list[str]]:
    """Write STEM.bvh, STEM.mp4 and STEM.npy: the written files, and one line for each format
    this motion's skeleton has no writer for (BVH: HumanML3D only, so not KIT-ML)."""
    m = as_motion(motion)
    stem = Path(stem)
    written, skipped = [], []
    if get_skeleton(m.skeleton).name == "humanml3d":
        written.append(to_bvh(m, stem.with_suffix(".bvh")))
    else:
        skipped.append(f"BVH export is not available for the {m.skeleton!r} skeleton (it writes "
                       "the 22-joint SMPL hierarchy); MP4 and NPY only")
    written.append(to_mp4(m, stem.with_suffix(".mp4"), renderer=renderer, step=step))
    written.append(to_npy(m, stem.with_suffix(".npy")))
    return written, skipped
