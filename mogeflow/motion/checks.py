"""The checks every motion array passes where it enters or leaves the library.

`check_motion_array` refuses a wrong type, a wrong shape, too few frames and NaN/inf values,
naming the array, the clip or file, the bad frames and what to do; `check_bones` refuses a
pose the feature procedure would divide by zero on (a zero-length bone, no height).
"""

from __future__ import annotations

import numpy as np
import torch

from mogeflow.motion.skeleton import Skeleton

# A bone shorter than this fraction of the uniform skeleton's is taken as collapsed: far below
# any real body (0.1 mm of a 10 cm bone), far above float rounding.
MIN_BONE_FRACTION = 1e-3
# A clip whose vertical extent never reaches this fraction of the rest pose's height is flat.
MIN_HEIGHT_FRACTION = 0.05


def _frames_text(frames: np.ndarray) -> str:
    shown = ", ".join(str(int(f)) for f in frames[:10])
    more = f" and {len(frames) - 10} more" if len(frames) > 10 else ""
    return f"{'frame' if len(frames) == 1 else 'frames'} {shown}{more}"


def _prefix(clip: str | None) -> str:
    return f"{clip}: " if clip else ""


def check_motion_array(x, *, name: str, trailing: tuple[int, ...], min_frames: int = 1,
                       batched: bool = False, clip: str | None = None,
                       hint: str = "") -> np.ndarray | torch.Tensor:
    """Validate a motion array and return it (lists become float64 numpy arrays).

    Args:
        x: a numpy array or torch tensor of shape (T, *trailing), or (..., T, *trailing)
            with `batched`; a (nested) list or tuple of numbers is converted.
        name: what the array is, for messages ("joints", "features").
        trailing: the sizes after the frame axis, e.g. (22, 3) or (263,).
        min_frames: fewest frames accepted.
        clip: the clip or file the array belongs to, named in every message.
        hint: what the caller should do about non-finite values.
    """
    where = _prefix(clip)
    if isinstance(x, (list, tuple)):
        try:
            x = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{where}{name} is a {type(x).__name__} that is not a regular grid "
                             f"of numbers ({err}); pass a numpy array of shape "
                             f"(T, {', '.join(map(str, trailing))})") from None
    if not isinstance(x, (np.ndarray, torch.Tensor)):
        raise TypeError(f"{where}{name} must be a numpy array or torch tensor, got "
                        f"{type(x).__name__}")
    shape = tuple(x.shape)
    expected = f"({'..., ' if batched else ''}T, {', '.join(map(str, trailing))})"
    k = len(trailing)
    if len(shape) < k + 1 or (not batched and len(shape) != k + 1) or shape[-k:] != trailing:
        raise ValueError(f"{where}{name} must have shape {expected}, got {shape}")
    if isinstance(x, np.ndarray) and not (np.issubdtype(x.dtype, np.floating)
                                          or np.issubdtype(x.dtype, np.integer)):
        raise ValueError(f"{where}{name} must hold numbers, got dtype {x.dtype}")
    frames = shape[-k - 1]
    if frames < min_frames:
        raise ValueError(f"{where}{name} has {frames} frame{'' if frames == 1 else 's'}; "
                         f"at least {min_frames} {'is' if min_frames == 1 else 'are'} needed")
    finite = torch.isfinite(x) if isinstance(x, torch.Tensor) else np.isfinite(x)
    if not bool(finite.all()):
        bad = finite.logical_not() if isinstance(x, torch.Tensor) else ~finite
        per_frame = bad.reshape(-1, frames, int(np.prod(trailing)))
        per_frame = per_frame.any(-1).any(0)
        per_frame = per_frame.cpu().numpy() if isinstance(per_frame, torch.Tensor) else per_frame
        count = int(bad.sum())
        frames_text = _frames_text(np.flatnonzero(per_frame))
        raise ValueError(f"{where}{name} has NaN or inf at {frames_text} ({count} values); "
                         f"{hint or 'fix or drop those frames first'}")
    return x


def check_bones(joints: np.ndarray, skeleton: Skeleton, *, clip: str | None = None) -> None:
    """Refuse (T, J, 3) joints whose bones collapse or whose body has no height.

    The feature procedure divides by bone and leg lengths (IK directions, the retarget's
    stride scale), so such a pose would come out as NaN features.
    """
    where = _prefix(clip)
    lengths = skeleton.bone_lengths_of(joints)
    floor = MIN_BONE_FRACTION * skeleton.bone_lengths[1:]
    collapsed = lengths < floor
    if collapsed.any():
        frames_per_bone = collapsed.sum(0)
        bone = int(np.argmax(frames_per_bone)) + 1
        parent = skeleton.parents[bone]
        names = [f"{skeleton.joint_names[skeleton.parents[b + 1]]} -> "
                 f"{skeleton.joint_names[b + 1]}" for b in np.flatnonzero(frames_per_bone)]
        raise ValueError(
            f"{where}joints have a zero-length bone: {skeleton.joint_names[parent]} -> "
            f"{skeleton.joint_names[bone]} is {lengths[:, bone - 1].min():.3g} long at "
            f"{_frames_text(np.flatnonzero(collapsed[:, bone - 1]))} (collapsed bones: "
            f"{', '.join(names[:6])}{' ...' if len(names) > 6 else ''}); every bone of the "
            f"{skeleton.name} skeleton needs its own two joints: check the joint mapping "
            "(e.g. a foot mapped onto its ankle) or drop the clip")
    height = (joints[..., 1].max(-1) - joints[..., 1].min(-1)).max()
    rest_height = np.ptp(_rest_pose(skeleton)[:, 1])
    if height < MIN_HEIGHT_FRACTION * rest_height:
        raise ValueError(
            f"{where}joints have no height: the body spans at most {height:.3g} along Y in "
            f"every frame (the {skeleton.name} rest pose spans {rest_height:.3g}); the "
            "features need Y-up joints: check the up axis and the unit of the capture")


def _rest_pose(skeleton: Skeleton) -> np.ndarray:
    """(J, 3) joints of the uniform skeleton's rest pose, root at the origin."""
    offsets = skeleton.rest_offsets
    joints = np.zeros_like(offsets)
    for j in range(1, skeleton.num_joints):
        joints[j] = joints[skeleton.parents[j]] + offsets[j]
    return joints
