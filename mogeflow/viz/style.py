"""Colours and sizes of a skeleton drawing: one colour per joint and per bone.

Bones take the colour of the group their child joint belongs to: a PartVQ partition when one is
given (so a figure shows which codebook drives which limb), otherwise the skeleton's kinematic
chains. The palettes are colour-blind safe (Okabe-Ito) and print well in greyscale.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from mogeflow.motion.skeleton import Skeleton, get_skeleton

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
