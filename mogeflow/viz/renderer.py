"""The renderer API every backend shares: frames, stills, animations, strips and grids.

A backend implements only `_draw`, which turns metre joints and per-frame cameras into
images; everything composed from frames (files, contact sheets, side-by-side grids) lives here
so the pyvista and matplotlib renderers behave the same.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mogeflow.motion.motion import Motion
from mogeflow.motion.skeleton import get_skeleton
from mogeflow.viz import media
from mogeflow.viz.scene import (
    CameraView,
    as_motion,
    as_motion_list,
    camera_views,
    joints_in_metres,
    project,
)
from mogeflow.viz.style import RenderStyle, SkeletonColours, skeleton_colours


@dataclass(frozen=True)
class DrawJob:
    """Everything a backend needs to draw some frames of one motion.

    Attributes:
        joints: (T, J, 3) metres, Y up, the whole clip (the trail and floor need all of it).
        parents: parent index per joint.
        colours: joint and bone colours.
        frames: indices of the frames to draw.
        views: one camera per frame of the clip.
        overlay: text in the upper-left corner, or None.
        fps: frame rate, for time stamps.
    """

    joints: np.ndarray
    parents: tuple[int, ...]
    colours: SkeletonColours
    frames: list[int]
    views: list[CameraView]
    overlay: str | None
    fps: float


class Renderer(ABC):
    """Draws HumanML3D-style skeletons. Motions may be `Motion`s, (T, J, 3) joints in metres
    (KIT: millimetres) or (T, D) features.

    Args:
        style: sizes, colours and camera; keyword overrides replace single fields,
            e.g. `Renderer(width=640, follow=False)`.
        partition: default colouring by joint groups (see `style.JointGroups.coerce`).
    """

    name = "base"

    def __init__(self, style: RenderStyle | None = None, *, partition=None, **overrides):
        self.style = replace(style or RenderStyle(), **overrides)
        self.partition = partition

    @abstractmethod
    def _draw(self, job: DrawJob) -> np.ndarray:
        """Return (len(job.frames), H, W, 3) uint8."""

    def _job(self, motion, frames, caption, partition, label) -> tuple[DrawJob, Motion]:
        m = as_motion(motion)
        joints = joints_in_metres(m)
        t = joints.shape[0]
        frames = list(range(t)) if frames is None else [int(f) for f in frames]
        bad = [f for f in frames if not 0 <= f < t]
        if bad:
            raise IndexError(f"frames {bad[:5]} outside the motion's 0..{t - 1}")
        text = m.text if caption is None else (caption or None)
        overlay = "\n".join(s for s in (label, text) if s) or None
        part = self.partition if partition is None else partition
        skel = get_skeleton(m.skeleton)
        job = DrawJob(joints=joints, parents=skel.parents,
                      colours=skeleton_colours(skel, part), frames=frames,
                      views=camera_views(joints, self.style), overlay=overlay, fps=m.fps)
        return job, m

    def frames(self, motion, *, frames=None, step: int = 1, caption: str | bool | None = None,
               partition=None, label: str | None = None) -> np.ndarray:
        """Render frames of one motion -> (N, H, W, 3) uint8.

        Args:
            frames: indices to draw (default every `step`-th frame).
            caption: overlay text; None uses `motion.text`, False draws none.
            partition: colour by these joint groups instead of the renderer's default.
            label: a title line above the caption (e.g. "ground truth", "seed 3").
        """
        if frames is None and step != 1:
            frames = range(0, as_motion(motion).num_frames, max(1, int(step)))
        job, _ = self._job(motion, frames, caption, partition, label)
        return self._draw(job)

    def still(self, motion, frame: int = 0, path: str | Path | None = None,
              **kwargs) -> np.ndarray:
        """One (H, W, 3) frame; written as PNG when `path` is given."""
        image = self.frames(motion, frames=[frame], **kwargs)[0]
        if path is not None:
            media.write_png(image, path)
        return image

    def animation(self, motion, path: str | Path, *, step: int = 1, **kwargs) -> Path:
        """Write a GIF or MP4 (by suffix) of every `step`-th frame at the motion's pace."""
        media.animation_format(path)
        m = as_motion(motion)
        return media.write_animation(self.frames(m, step=step, **kwargs), path, m.fps / step)

    def strip(self, motions, *, num: int = 6, labels: list[str] | None = None,
              path: str | Path | None = None, caption: str | bool | None = None,
              partition=None) -> np.ndarray:
        """Contact sheet: `num` evenly spaced poses per motion side by side, one row per motion,
        each tile stamped with its time. Returns (H, W, 3); PNG when `path` is given."""
        motions = as_motion_list(motions)
        labels = _labels(labels, len(motions))
        rows = []
        for m, label in zip(motions, labels, strict=True):
            picks = np.unique(np.linspace(0, m.num_frames - 1, num).round().astype(int))
            tiles = replace(self.style, frame_label=True)
            renderer = type(self)(tiles, partition=self.partition)
            # Only the first tile of a row carries the caption; later tiles show just the time.
            first = renderer.frames(m, frames=picks[:1], caption=caption, partition=partition,
                                    label=label)
            rest = (renderer.frames(m, frames=picks[1:], caption=False, partition=partition)
                    if len(picks) > 1 else first[:0])
            rows.append(media.tile([first[0], *rest], gap=2, background=self.style.background))
        image = media.tile(rows, cols=1, gap=8, background=self.style.background)
        if path is not None:
            media.write_png(image, path)
        return image

    def grid(self, motions, *, labels: list[str] | None = None, frame: int | None = None,
             cols: int | None = None, path: str | Path | None = None, **kwargs) -> np.ndarray:
        """Stills of several motions side by side (e.g. ground truth vs generated, several
        seeds); `frame` None takes each motion's middle frame. PNG when `path` is given."""
        motions = as_motion_list(motions)
        images = [self.still(m, frame=m.num_frames // 2 if frame is None
                             else min(frame, m.num_frames - 1), label=label, **kwargs)
                  for m, label in zip(motions, _labels(labels, len(motions)), strict=True)]
        image = media.tile(images, cols=cols, background=self.style.background)
        if path is not None:
            media.write_png(image, path)
        return image

    def grid_frames(self, motions, *, labels: list[str] | None = None, cols: int | None = None,
                    step: int = 1, **kwargs) -> np.ndarray:
        """Animated grid (N, H, W, 3); shorter motions hold their last pose."""
        motions = as_motion_list(motions)
        stacks = [self.frames(m, step=step, label=label, **kwargs)
                  for m, label in zip(motions, _labels(labels, len(motions)), strict=True)]
        return media.tile(stacks, cols=cols, background=self.style.background)

    def grid_animation(self, motions, path: str | Path, *, step: int = 1, **kwargs) -> Path:
        """Write an animated side-by-side grid as GIF or MP4."""
        media.animation_format(path)
        motions = as_motion_list(motions)
        frames = self.grid_frames(motions, step=step, **kwargs)
        return media.write_animation(frames, path, motions[0].fps / step)

    def project(self, motion, frame: int = 0) -> np.ndarray:
        """(J, 2) pixel (column, row) of each joint in `frame`, as this renderer draws it."""
        m = as_motion(motion)
        joints = joints_in_metres(m)
        view = camera_views(joints, self.style)[frame]
        return project(joints[frame], view, self.style.width, self.style.height)


def _labels(labels, n: int) -> list:
    if labels is None:
        return [None] * n
    labels = list(labels)
    if len(labels) != n:
        raise ValueError(f"got {len(labels)} labels for {n} motions")
    return labels
