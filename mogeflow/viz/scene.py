"""Renderer-independent scene: what to draw, in which colours and sizes, and where the camera
looks.

Both renderers take their camera from `camera_views`, so a pyvista frame and a matplotlib frame
of the same motion show the same view, and tests can project joints to pixels with plain
pinhole maths (`project`) without asking the renderer.

Colours: one per joint and per bone. Bones take the colour of the group their child joint
belongs to: a PartVQ partition when one is given (so a figure shows which codebook drives which
limb), otherwise the skeleton's kinematic chains. The palettes are colour-blind safe
(Okabe-Ito) and print well in greyscale.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from mogeflow.motion.motion import Motion
from mogeflow.motion.skeleton import Skeleton, get_skeleton

# ------------------------------------------------------------------- colours and sizes
# Okabe-Ito, ordered so that neighbouring groups contrast.
GROUP_PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#882255",
                 "#44AA99")

# HumanML3D chain order: right leg, left leg, spine+head, right arm, left arm. Right side warm,
# left side cool, the trunk a dark slate, as in most motion-generation figures.
CHAIN_PALETTE = ("#D55E00", "#0072B2", "#3F4E6B", "#E69F00", "#56B4E9")
CHAIN_NAMES = ("right leg", "left leg", "spine", "right arm", "left arm")


def hex_to_rgb(colour: str) -> tuple[float, float, float]:
    """'#RRGGBB' -> (r, g, b) in [0, 1]."""
    colour = colour.lstrip("#")
    if len(colour) != 6:
        raise ValueError(f"colour must be '#RRGGBB', got {colour!r}")
    return tuple(int(colour[i:i + 2], 16) / 255.0 for i in (0, 2, 4))


@dataclass(frozen=True)
class JointGroups:
    """Joint groups as the renderers need them.

    Attributes:
        groups: joint indices of each group.
        names: one display name per group.
    """

    groups: tuple[tuple[int, ...], ...]
    names: tuple[str, ...]

    @classmethod
    def coerce(cls, partition, num_joints: int) -> JointGroups:
        """Accept JointGroups; a tokenizer `Partition` (or any object with `.joints` or
        `.groups`, and `.names`); its `to_dict()` form {"joints"/"groups": ..., "names": ...};
        a {name: joint indices} dict; or a plain list of joint-index lists.

        Every joint must be in at least one group (the first one wins for colouring).
        """
        if isinstance(partition, Mapping):
            key = next((k for k in ("groups", "joints") if k in partition), None)
            if key is None:
                names, groups = list(partition.keys()), list(partition.values())
            else:
                groups, names = partition[key], partition.get("names")
        elif hasattr(partition, "groups") or hasattr(partition, "joints"):
            groups = getattr(partition, "groups", None) or partition.joints
            names = getattr(partition, "names", None)
        elif isinstance(partition, Sequence) and not isinstance(partition, str):
            groups, names = partition, None
        else:
            raise TypeError(f"cannot read joint groups from {type(partition).__name__}; pass a "
                            "list of joint-index lists or a {name: joint indices} dict")
        names = names or [f"group {i}" for i in range(len(groups))]
        groups = tuple(tuple(int(j) for j in g) for g in groups)
        names = tuple(str(n) for n in names)
        if len(names) != len(groups):
            raise ValueError(f"partition has {len(groups)} groups but {len(names)} names")
        covered = {j for g in groups for j in g}
        outside = sorted(j for j in covered if not 0 <= j < num_joints)
        if outside:
            raise ValueError(f"partition refers to joints {outside} outside 0..{num_joints - 1}")
        missing = sorted(set(range(num_joints)) - covered)
        if missing:
            raise ValueError(f"partition leaves joints {missing} in no group; every joint "
                             "needs a group to be coloured")
        return cls(groups=groups, names=names)

    def group_of_joint(self, num_joints: int) -> np.ndarray:
        """(J,) index of the first group holding each joint."""
        owner = np.full(num_joints, -1, dtype=np.int64)
        for g, joints in enumerate(self.groups):
            for j in joints:
                if owner[j] < 0:
                    owner[j] = g
        return owner


@dataclass(frozen=True)
class SkeletonColours:
    """Resolved colours of one skeleton drawing.

    Attributes:
        joint: (J, 3) RGB in [0, 1] per joint.
        bone: (J, 3) RGB per bone, indexed by the bone's child joint (row 0 unused).
        legend: (name, '#RRGGBB') per group, in group order.
    """

    joint: np.ndarray
    bone: np.ndarray
    legend: tuple[tuple[str, str], ...]


def skeleton_colours(skeleton: str | Skeleton = "humanml3d", partition=None) -> SkeletonColours:
    """Colour every joint and bone by partition group, or by kinematic chain without one."""
    skel = get_skeleton(skeleton)
    j = skel.num_joints
    if partition is not None:
        part = JointGroups.coerce(partition, j)
        owner = part.group_of_joint(j)
        hexes = [GROUP_PALETTE[g % len(GROUP_PALETTE)] for g in range(len(part.groups))]
        names = part.names
    else:
        owner = np.zeros(j, dtype=np.int64)
        # A joint belongs to the chain in which it is not the starting (hanging) joint.
        for c, chain in enumerate(skel.chains):
            for joint in chain[1:]:
                owner[joint] = c
        # The root takes the colour of the trunk: the chain of its most upward child.
        children = [k for k in range(j) if skel.parents[k] == 0]
        owner[0] = owner[max(children, key=lambda k: skel.rest_directions[k][1])]
        hexes = [CHAIN_PALETTE[c % len(CHAIN_PALETTE)] for c in range(len(skel.chains))]
        names = (CHAIN_NAMES if skel.name == "humanml3d"
                 else tuple(f"chain {c}" for c in range(len(skel.chains))))
    rgb = np.array([hex_to_rgb(h) for h in hexes])
    joint = rgb[owner]
    return SkeletonColours(joint=joint, bone=joint.copy(),
                           legend=tuple(zip(names, hexes, strict=True)))


@dataclass(frozen=True)
class RenderStyle:
    """Sizes and scene settings shared by every renderer (metres unless stated).

    Attributes:
        width, height: frame size in pixels, rounded up to multiples of 16 (video codecs).
        joint_radius, bone_radius: sphere and tube radii.
        background: '#RRGGBB' behind the scene.
        floor_light, floor_dark: the two checker colours of the ground grid.
        checker_size: side of one ground square.
        trail_colour: colour of the root trajectory on the ground.
        view_azimuth: camera direction around the vertical axis, degrees from +Z (the facing
            direction of a canonical HumanML3D clip), counter-clockwise seen from above.
        view_elevation: degrees above the horizon.
        view_extent: metres of scene the camera frames vertically.
        view_angle: vertical field of view, degrees.
        follow: camera follows the (smoothed) root; False frames the whole trajectory.
        trail: draw the root trajectory.
        shadow: draw a flattened soft shadow of the bones on the ground.
        legend: draw the group legend.
        frame_label: draw the time stamp of each frame.
    """

    width: int = 480
    height: int = 480
    joint_radius: float = 0.032
    bone_radius: float = 0.022
    background: str = "#FFFFFF"
    floor_light: str = "#F2F2F2"
    floor_dark: str = "#DCDCDC"
    checker_size: float = 0.5
    trail_colour: str = "#404040"
    view_azimuth: float = 40.0
    view_elevation: float = 18.0
    view_extent: float = 2.3
    view_angle: float = 30.0
    follow: bool = True
    trail: bool = True
    shadow: bool = True
    legend: bool = False
    frame_label: bool = False

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16:
            raise ValueError(f"frame size must be at least 16x16 pixels, got "
                             f"{self.width}x{self.height}")
        object.__setattr__(self, "width", _round_up(self.width, 16))
        object.__setattr__(self, "height", _round_up(self.height, 16))


def _round_up(n: int, multiple: int) -> int:
    return int(-(-int(n) // multiple) * multiple)


# ---------------------------------------------------------------- geometry and camera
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
