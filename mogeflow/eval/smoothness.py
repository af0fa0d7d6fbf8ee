"""How smooth a motion is: facing jitter (yaw travel, raw against about 1 s averaged) and joint
jerk, measured on HumanML3D-style features.

Facing: the root's yaw angle integrated from feature dim 0. Dim 0 holds the y component of the
per-frame turn quaternion through arcsin, i.e. HALF the yaw step, and the standard recovery
builds the heading quaternion (cos a, 0, sin a, 0) from its running sum a, a rotation by 2a; so
the facing angle is 2 * a.

Yaw travel: the total absolute change of the facing angle over a clip (degrees). A clip that
turns 90 degrees smoothly travels 90 degrees raw and after averaging the angle over about one
second; per-frame facing noise adds travel that the averaging removes, so
raw - smoothed ("jitter") measures the facing change a viewer sees as shaking, not turning. The
average is a centred moving average over an odd number of frames (21 at 20 fps), with the
angle extended past each end by point reflection about the end value, which leaves a constant
turn rate unchanged up to the clip's ends.

Jerk: the third difference of world joint positions (`joints_from_features`), times fps^3, in
metres per second cubed; averaged over frames and joints (norm of the 3-vector).

Code change rate: of a tokenizer's code sequences rather than features, the fraction of
consecutive latent frames whose code changes, per group; a prior whose codes flicker decodes
to jerkier motion than one that holds them.

Shapes: T frames, D feature dims, J joints.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from mogeflow.motion.features import joints_from_features
from mogeflow.motion.skeleton import Skeleton, get_skeleton

SMOOTHING_SECONDS = 1.0
MIN_FRAMES = 4  # the third difference needs four frames
# Protocol columns: absolute per row, and ratios to real motion of the same draw.
ABSOLUTE = ("yaw_travel", "yaw_travel_1s", "jitter", "jerk")
RATIOS = ("yaw_travel_ratio", "jerk_ratio")


def facing_yaw(features: np.ndarray) -> np.ndarray:
    """(T, D) unnormalised features -> (T,) facing angle in radians, 0 at frame 0."""
    half = np.zeros(features.shape[0], np.float64)
    half[1:] = np.cumsum(features[:-1, 0], dtype=np.float64)
    return 2.0 * half


def smoothing_window(fps: float, seconds: float = SMOOTHING_SECONDS) -> int:
    """Odd number of frames closest to `seconds` at `fps` (21 at 20 fps, 13 at 12.5 fps)."""
    return 2 * int(round(fps * seconds / 2)) + 1


def smoothed(angle: np.ndarray, window: int) -> np.ndarray:
    """(T,) -> (T,) centred moving average over `window` (odd) frames, point-reflected ends."""
    if window % 2 != 1 or window < 1:
        raise ValueError(f"window must be a positive odd number of frames, got {window}")
    half = min(window // 2, len(angle) - 1)
    if half <= 0:
        return angle.copy()
    window = 2 * half + 1
    head = 2 * angle[0] - angle[half:0:-1]
    tail = 2 * angle[-1] - angle[-2:-half - 2:-1]
    padded = np.concatenate([head, angle, tail])
    return np.convolve(padded, np.ones(window) / window, mode="valid")


def travel_degrees(angle: np.ndarray) -> float:
    """Total absolute change of an angle series (radians, unwrapped) in degrees."""
    return float(np.degrees(np.abs(np.diff(angle)).sum()))


def joint_jerk(joints: np.ndarray, fps: float, unit_scale: float = 1.0) -> np.ndarray:
    """(T, J, 3) positions -> (T-3, J) jerk magnitudes in metres / s^3 (`unit_scale` m/unit)."""
    if joints.ndim != 3 or joints.shape[-1] != 3:
        raise ValueError(f"joints must be (T, J, 3), got {joints.shape}")
    if joints.shape[0] < MIN_FRAMES:
        raise ValueError(f"jerk needs at least {MIN_FRAMES} frames, got {joints.shape[0]}")
    third = np.diff(np.asarray(joints, np.float64), n=3, axis=0)
    return np.linalg.norm(third, axis=-1) * fps ** 3 * unit_scale


@dataclass(frozen=True)
class ClipSmoothness:
    """One clip's measures.

    yaw_travel: raw facing travel (degrees); yaw_travel_1s: after the ~1 s average (degrees);
    jerk_sum: sum of jerk magnitudes over frames and joints (m/s^3), jerk_count: their number;
    seconds: duration between the first and last frame.
    """

    yaw_travel: float
    yaw_travel_1s: float
    jerk_sum: float
    jerk_count: int
    seconds: float

    @property
    def jitter(self) -> float:
        """Facing travel removed by the average (degrees)."""
        return self.yaw_travel - self.yaw_travel_1s

    @property
    def jerk(self) -> float:
        """Mean jerk magnitude (m/s^3)."""
        return self.jerk_sum / self.jerk_count


def frame_jerk(features: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """(T, D) unnormalised features -> (T-3, J) joint jerk magnitudes (m/s^3)."""
    return joint_jerk(joints_from_features(features, skeleton), skeleton.fps,
                      skeleton.unit_scale)


def clip_smoothness(features: np.ndarray, skeleton: str | Skeleton = "humanml3d"
                    ) -> ClipSmoothness:
    """(T, D) unnormalised features of one clip -> its `ClipSmoothness`."""
    skeleton = get_skeleton(skeleton)
    features = np.asarray(features, np.float32)
    if features.ndim != 2 or features.shape[1] != skeleton.feature_dim:
        raise ValueError(f"features must be (T, {skeleton.feature_dim}) for skeleton "
                         f"{skeleton.name!r}, got {features.shape}")
    if features.shape[0] < MIN_FRAMES:
        raise ValueError(f"a clip needs at least {MIN_FRAMES} frames for smoothness measures, "
                         f"got {features.shape[0]}")
    yaw = facing_yaw(features)
    jerk = frame_jerk(features, skeleton)
    return ClipSmoothness(
        yaw_travel=travel_degrees(yaw),
        yaw_travel_1s=travel_degrees(smoothed(yaw, smoothing_window(skeleton.fps))),
        jerk_sum=float(jerk.sum()), jerk_count=int(jerk.size),
        seconds=(features.shape[0] - 1) / skeleton.fps)


def smoothness_scores(motions: Sequence[np.ndarray], skeleton: str | Skeleton = "humanml3d"
                      ) -> dict[str, float]:
    """Clips [(T_i, D)] -> one row's absolute measures.

    yaw_travel, yaw_travel_1s, jitter: degrees per second over all clips (total travel / total
    duration); jerk: mean jerk magnitude over all frames and joints (m/s^3).
    """
    if not motions:
        raise ValueError("smoothness_scores needs at least one clip")
    clips = [clip_smoothness(m, skeleton) for m in motions]
    seconds = sum(c.seconds for c in clips)
    raw = sum(c.yaw_travel for c in clips) / seconds
    smooth = sum(c.yaw_travel_1s for c in clips) / seconds
    return {"yaw_travel": raw, "yaw_travel_1s": smooth, "jitter": raw - smooth,
            "jerk": sum(c.jerk_sum for c in clips) / sum(c.jerk_count for c in clips)}


def code_change_rate(codes: Sequence[np.ndarray]) -> np.ndarray:
    """Code sequences [(T_i, G) int] -> (G,) fraction of consecutive frames whose code changes."""
    pairs = [np.diff(np.asarray(c), axis=0) != 0 for c in codes if len(c) > 1]
    if not pairs:
        raise ValueError("code_change_rate needs at least one sequence of two or more frames")
    return np.concatenate(pairs).mean(axis=0)


def smoothness_ratios(scores: Mapping[str, float], real: Mapping[str, float]
                      ) -> dict[str, float]:
    """Raw yaw travel and jerk of a row as multiples of real motion's (same captions, lengths)."""
    return {"yaw_travel_ratio": _ratio(scores["yaw_travel"], real["yaw_travel"]),
            "jerk_ratio": _ratio(scores["jerk"], real["jerk"])}


def _ratio(value: float, reference: float) -> float:
    return value / reference if reference > 0 else float("nan")
