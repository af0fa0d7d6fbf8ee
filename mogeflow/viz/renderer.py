"""The renderer API every backend shares (frames, stills, animations, strips and grids), which
backend you get, and rendering a motion to a GIF or MP4 with it.

A backend implements only `_draw`, which turns metre joints and per-frame cameras into
images; everything composed from frames (files, contact sheets, side-by-side grids) lives here
so the pyvista and matplotlib renderers behave the same.

`get_renderer` prefers pyvista when an off-screen OpenGL context can be made, else matplotlib.
Its probe renders one tiny frame in a child process, because a VTK build that cannot open a
context may abort the whole process (a notebook kernel would die) rather than raise.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
import warnings
from abc import ABC, abstractmethod
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mogeflow.motion.motion import Motion
from mogeflow.motion.skeleton import get_skeleton
from mogeflow.viz import media
from mogeflow.viz.scene import (
    CameraView,
    RenderStyle,
    SkeletonColours,
    as_motion,
    as_motion_list,
    camera_views,
    joints_in_metres,
    project,
    skeleton_colours,
)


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
        ghosts: earlier frames drawn faded behind every drawn frame (pose overlays).
    """

    joints: np.ndarray
    parents: tuple[int, ...]
    colours: SkeletonColours
    frames: list[int]
    views: list[CameraView]
    overlay: str | None
    fps: float
    ghosts: tuple[int, ...] = ()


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
                      views=camera_views(joints, self.style, headroom=overlay is not None),
                      overlay=overlay, fps=m.fps)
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

    def overlay(self, motion, *, num: int = 6, path: str | Path | None = None,
                caption: str | bool | None = None, label: str | None = None,
                partition=None) -> np.ndarray:
        """One still with `num` evenly spaced poses of the clip in one scene, earlier poses
        fainter, seen by a static camera framing the whole path (the classic figure of a
        motion's progress). Returns (H, W, 3); PNG when `path` is given."""
        m = as_motion(motion)
        picks = np.unique(np.linspace(0, m.num_frames - 1, max(1, num)).round().astype(int))
        static = type(self)(replace(self.style, follow=False, trail=True),
                            partition=self.partition)
        job, _ = static._job(m, [int(picks[-1])], caption, partition, label)
        image = static._draw(replace(job, ghosts=tuple(int(p) for p in picks[:-1])))[0]
        if path is not None:
            media.write_png(image, path)
        return image

    def strip(self, motions, *, num: int = 6, labels: list[str] | None = None,
              path: str | Path | None = None, caption: str | bool | None = None,
              partition=None) -> np.ndarray:
        """Contact sheet: `num` evenly spaced poses per motion side by side, one row per motion
        under a heading "label: caption", each tile stamped with its time.
        Returns (H, W, 3); PNG when `path` is given."""
        motions = as_motion_list(motions)
        tiles = type(self)(replace(self.style, frame_label=True), partition=self.partition)
        rows = []
        for m, label in zip(motions, _labels(labels, len(motions)), strict=True):
            picks = np.unique(np.linspace(0, m.num_frames - 1, num).round().astype(int))
            row = media.tile(list(tiles.frames(m, frames=picks, caption=False,
                                               partition=partition)),
                             gap=2, background=self.style.background)
            text = m.text if caption is None else (caption or None)
            rows.append(self._heading(row, label, text))
        image = media.tile(rows, cols=1, gap=8, background=self.style.background)
        if path is not None:
            media.write_png(image, path)
        return image

    def grid(self, motions, *, labels: list[str] | None = None, frame: int | None = None,
             cols: int | None = None, path: str | Path | None = None,
             caption: str | bool | None = None, partition=None) -> np.ndarray:
        """Stills of several motions side by side (e.g. ground truth vs generated, several
        seeds); `frame` None takes each motion's middle frame. PNG when `path` is given.
        A caption all motions share goes above the grid, others into their tiles."""
        motions = as_motion_list(motions)
        stacks = [self.frames(m, frames=[m.num_frames // 2 if frame is None
                                         else min(frame, m.num_frames - 1)], **kw)
                  for m, kw in self._tile_overlays(motions, labels, caption, partition)]
        image = self._grid_heading(media.tile([s[0] for s in stacks], cols=cols,
                                              background=self.style.background),
                                   motions, caption)
        if path is not None:
            media.write_png(image, path)
        return image

    def grid_frames(self, motions, *, labels: list[str] | None = None, cols: int | None = None,
                    step: int = 1, caption: str | bool | None = None,
                    partition=None) -> np.ndarray:
        """Animated grid (N, H, W, 3); shorter motions hold their last pose."""
        motions = as_motion_list(motions)
        stacks = [self.frames(m, step=step, **kw)
                  for m, kw in self._tile_overlays(motions, labels, caption, partition)]
        return self._grid_heading(media.tile(stacks, cols=cols,
                                             background=self.style.background),
                                  motions, caption)

    def _tile_overlays(self, motions, labels, caption, partition):
        """(motion, frames() keywords) per tile: the label, plus the caption unless shared."""
        shared = _shared_caption(motions, caption)
        for m, label in zip(motions, _labels(labels, len(motions)), strict=True):
            yield m, {"label": label, "caption": False if shared else caption,
                      "partition": partition}

    def _grid_heading(self, image: np.ndarray, motions, caption) -> np.ndarray:
        shared = _shared_caption(motions, caption)
        return self._heading(image, None, shared) if shared else image

    def _heading(self, image: np.ndarray, label: str | None, text: str | None) -> np.ndarray:
        """Put a one-line "label: text" band above (H, W, 3) or (N, H, W, 3) frames."""
        if not label and not text:
            return image
        band = media.text_band(image.shape[-2], label, text,
                               height=max(20, self.style.height // 12),
                               background=self.style.background)
        if image.ndim == 4:
            band = np.broadcast_to(band, (image.shape[0], *band.shape))
        padded = media.pad_to_block(np.concatenate([band, image], axis=-3),
                                    self.style.background)
        return padded[0] if image.ndim == 3 else padded

    def grid_animation(self, motions, path: str | Path, *, step: int = 1, **kwargs) -> Path:
        """Write an animated side-by-side grid as GIF or MP4."""
        media.animation_format(path)
        motions = as_motion_list(motions)
        frames = self.grid_frames(motions, step=step, **kwargs)
        return media.write_animation(frames, path, motions[0].fps / step)

    def project(self, motion, frame: int = 0, *, caption: str | bool | None = None,
                label: str | None = None) -> np.ndarray:
        """(J, 2) pixel (column, row) of each joint in `frame`, as this renderer draws it with
        the same caption and label (an overlay moves the camera, see `camera_views`)."""
        job, _ = self._job(motion, [frame], caption, None, label)
        view = job.views[frame]
        return project(job.joints[frame], view, self.style.width, self.style.height)


def _shared_caption(motions, caption) -> str | None:
    """The caption every tile would show, when they would all show the same one."""
    if caption is False:
        return None
    texts = {caption if caption is not None else m.text for m in motions}
    return texts.pop() if len(texts) == 1 and len(motions) > 1 else None


def _labels(labels, n: int) -> list:
    if labels is None:
        return [None] * n
    labels = list(labels)
    if len(labels) != n:
        raise ValueError(f"got {len(labels)} labels for {n} motions")
    return labels


# ---------------------------------------------------------------- choosing a renderer
BACKENDS = ("auto", "pyvista", "matplotlib")

_PROBE = """
import os
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
import pyvista as pv
p = pv.Plotter(off_screen=True, window_size=(16, 16))
p.add_mesh(pv.Sphere(), color="red")
img = p.screenshot(return_img=True)
p.close()
assert img.shape == (16, 16, 3) and img.max() > 0
"""


@functools.cache
def pyvista_status() -> tuple[bool, str]:
    """(works, reason): whether pyvista can render off-screen here, and why not."""
    env = dict(os.environ)
    env.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                              text=True, timeout=120)
    except subprocess.TimeoutExpired:
        return False, "the off-screen render probe timed out"
    if done.returncode == 0:
        return True, "ok"
    last = (done.stderr.strip().splitlines() or [f"exit status {done.returncode}"])[-1]
    return False, last


def get_renderer(backend: str = "auto", **kwargs) -> Renderer:
    """A renderer by name; "auto" (or $MOGEFLOW_VIZ_BACKEND) prefers pyvista and falls back to
    matplotlib with one warning when no off-screen OpenGL context can be made.

    Keyword arguments go to the renderer (`RenderStyle` fields, `partition`).
    """
    backend = os.environ.get("MOGEFLOW_VIZ_BACKEND", backend) if backend == "auto" else backend
    if backend not in BACKENDS:
        raise ValueError(f"unknown renderer backend {backend!r}; choose one of {BACKENDS}")
    if backend in ("auto", "pyvista"):
        works, reason = pyvista_status()
        if works:
            from mogeflow.viz.pyvista_renderer import PyVistaRenderer

            return PyVistaRenderer(**kwargs)
        if backend == "pyvista":
            raise RuntimeError(
                f"pyvista cannot render off-screen here ({reason}). On Debian/Ubuntu install "
                "the Mesa EGL driver: apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri; or "
                "use backend='matplotlib'")
        warnings.warn(f"pyvista cannot render off-screen ({reason}); using the matplotlib "
                      "renderer (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri for 3D)",
                      RuntimeWarning, stacklevel=2)
    from mogeflow.viz.matplotlib_renderer import MatplotlibRenderer

    return MatplotlibRenderer(**kwargs)


# ------------------------------------------------------- a motion to a GIF or an MP4
def _renderer(renderer: Renderer | None) -> Renderer:
    return renderer if renderer is not None else get_renderer()


def to_mp4(motion, path: str | Path, *, renderer: Renderer | None = None, step: int = 1,
           **kwargs) -> Path:
    """Render and write an H.264 MP4 (frame size a multiple of 16)."""
    path = Path(path)
    if path.suffix.lower() != ".mp4":
        raise ValueError(f"to_mp4 writes .mp4 files, got {path}")
    return _renderer(renderer).animation(motion, path, step=step, **kwargs)


def to_gif(motion, path: str | Path, *, renderer: Renderer | None = None, step: int = 1,
           **kwargs) -> Path:
    """Render and write a looping GIF."""
    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"to_gif writes .gif files, got {path}")
    return _renderer(renderer).animation(motion, path, step=step, **kwargs)
