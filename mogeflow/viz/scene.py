"""Renderer-independent scene geometry: what to draw and where the camera looks.

Both renderers take their camera from `camera_views`, so a pyvista frame and a matplotlib frame
of the same motion show the same view, and tests can project joints to pixels with plain
pinhole maths (`project`) without asking the renderer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from mogeflow.motion.motion import Motion
from mogeflow.motion.skeleton import get_skeleton
from mogeflow.viz.style import RenderStyle


def as_motion(motion, *, skeleton: str = "humanml3d", fps: float | None = None,
              text: str | None = None) -> Motion:
    """Accept a Motion, (T, J, 3) joints or (T, D) features; return a Motion.

    Joints are taken in metres (KIT millimetres are scaled to metres by the renderers).
    """
    if isinstance(motion, Motion):
        if text is not None and motion.text != text:
            return Motion(joints=motion.joints, features=motion.features, fps=motion.fps,
                          skeleton=motion.skeleton, text=text, codes=motion.codes,
                          meta=motion.meta)
        return motion
    skel = get_skeleton(skeleton)
    array = np.asarray(motion)
    fps = skel.fps if fps is None else fps
    if array.ndim == 3 and array.shape[1:] == (skel.num_joints, 3):
        return Motion(joints=array.astype(np.float32), fps=fps, skeleton=skel.name, text=text)
    if array.ndim == 2 and array.shape[1] == skel.feature_dim:
        return Motion.from_features(array, fps=fps, skeleton=skel.name, text=text)
    raise ValueError(
        f"cannot draw an array of shape {array.shape}: expected joints (T, {skel.num_joints}, 3) "
        f"or features (T, {skel.feature_dim}) for skeleton {skel.name!r}")


def as_motion_list(motions) -> list[Motion]:
    """One motion (Motion or array) or a sequence of them -> a non-empty list of Motions."""
    if isinstance(motions, Motion) or (isinstance(motions, np.ndarray) and motions.ndim in (2, 3)
                                       and motions.dtype != object):
        return [as_motion(motions)]
    motions = [as_motion(m) for m in motions]
    if not motions:
        raise ValueError("need at least one motion to draw")
    return motions


def joints_in_metres(motion: Motion) -> np.ndarray:
    """(T, J, 3) float64 joints in metres, Y up; refuses NaN/inf with the bad frames named."""
    joints = np.asarray(motion.joints, dtype=np.float64) * get_skeleton(motion.skeleton).unit_scale
    if joints.shape[0] == 0:
        raise ValueError("cannot draw a motion with 0 frames")
    if not np.isfinite(joints).all():
        bad = np.unique(np.nonzero(~np.isfinite(joints))[0])
        raise ValueError(f"motion has NaN or inf joints at frames {bad[:10].tolist()}")
    return joints


@dataclass(frozen=True)
class CameraView:
    """A perspective camera: position, the point it looks at, its up vector, vertical FOV."""

    position: np.ndarray
    focal_point: np.ndarray
    view_up: np.ndarray
    view_angle: float


def camera_views(joints: np.ndarray, style: RenderStyle, *,
                 headroom: bool = False) -> list[CameraView]:
    """One camera per frame of (T, J, 3) metre joints.

    Following: the focal point tracks the root's ground position smoothed over about half a
    second, so the body stays centred without the camera shaking at every step. Static: the
    camera frames the bounding box of the whole clip. `headroom` aims higher so the body
    sits low in the frame, leaving the top free for a caption overlay.
    """
    t = joints.shape[0]
    floor = float(joints[..., 1].min())
    height = float(np.median(joints[..., 1].max(axis=1) - floor))
    centre_y = floor + 0.5 * max(height, 0.5) + (0.12 * style.view_extent if headroom else 0.0)
    root = joints[:, 0, :]
    extent = style.view_extent
    if style.follow:
        focus = gaussian_filter1d(root, sigma=5.0, axis=0, mode="nearest") if t > 1 else root
        focus = np.stack([focus[:, 0], np.full(t, centre_y), focus[:, 2]], axis=1)
    else:
        lo, hi = joints.reshape(-1, 3).min(axis=0), joints.reshape(-1, 3).max(axis=0)
        middle = 0.5 * (lo + hi)
        focus = np.tile([middle[0], centre_y, middle[2]], (t, 1))
        extent = max(extent, float(np.max(hi - lo)) + 0.8)
    az, el = np.radians(style.view_azimuth), np.radians(style.view_elevation)
    direction = np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])
    distance = 0.5 * extent / np.tan(np.radians(style.view_angle) / 2)
    up = np.array([0.0, 1.0, 0.0])
    return [CameraView(position=f + distance * direction, focal_point=f.copy(), view_up=up,
                       view_angle=style.view_angle) for f in focus]


def project(points: np.ndarray, view: CameraView, width: int, height: int) -> np.ndarray:
    """(N, 3) world points -> (N, 2) pixel (column, row), row 0 at the top of the image."""
    forward = view.focal_point - view.position
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, view.view_up)
    right = right / np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = np.asarray(points, dtype=np.float64) - view.position
    x, y, z = rel @ right, rel @ up, rel @ forward
    focal = 0.5 * height / np.tan(np.radians(view.view_angle) / 2)
    col = 0.5 * width + focal * x / z
    row = 0.5 * height - focal * y / z
    return np.stack([col, row], axis=1)


def ground_extent(joints: np.ndarray, margin: float,
                  checker: float) -> tuple[np.ndarray, np.ndarray]:
    """x/z corners (2,) lo and hi of a floor covering the clip's path plus a margin, snapped to
    the checker size so squares stay world-aligned."""
    xz = joints[..., [0, 2]].reshape(-1, 2)
    lo = np.floor((xz.min(axis=0) - margin) / checker) * checker
    hi = np.ceil((xz.max(axis=0) + margin) / checker) * checker
    return lo, hi


def wrap_caption(text: str, width: int = 48) -> str:
    """Break each line of a caption into lines of at most `width` characters at word
    boundaries (existing line breaks are kept)."""
    out = []
    for paragraph in text.splitlines():
        line = ""
        for word in paragraph.split():
            if line and len(line) + 1 + len(word) > width:
                out.append(line)
                line = word
            else:
                line = f"{line} {word}".strip()
        out.append(line)
    return "\n".join(out).strip("\n")
