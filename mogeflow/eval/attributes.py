"""Attribute checks: measure from joint positions what a motion does, compare with ground truth.

A learned evaluator can be fooled; geometry cannot. For clips of the built-in corpus the
ground truth is ``attributes/NAME.json`` (written by ``data_prep.builtin``):

    {"name", "fps", "num_frames", "segments": [{"action", "params", "start", "end",
     "measured"?: {"speed_mps", "distance_m", ...}, "upper"?: {"action", "params"}}, ...]}

Each segment is checked over its frame span (scaled to the motion's length when a generated
motion is shorter or longer). Attributes, by action:

- travel direction (forward / backward / left / right / in place) and distance of the root,
  in the body frame at the segment's start; speed class (slowly / normally / quickly) from the
  travelled distance per second against the action's class boundaries;
- turn direction (left = counterclockwise seen from above) and angle of the heading;
- jumps and hops: the number of airborne phases (every foot joint off the floor);
- which foot kicks, and how often; which hand waves, punches, raises or throws;
- squat depth (pelvis drop), sitting (pelvis down to knee height), kneeling side, bowing,
  reaching the floor, claps and other repetitions.

Thresholds are module constants, calibrated on the real (procedural ground-truth) test motions
of the built-in ``small`` corpus, where the overall score is >= 0.95 (bench/results/
eval_attributes.json). Real motion-capture clips carry only an action label and are not
checked. Foot skating and ground penetration (`mogeflow.motion.physics`) are reported beside;
they need only joints, so a dataset without ground truth (a HumanML3D or KIT-ML folder) gets
them for all its whole clips, and a note instead of checks.

Shapes: T frames, J = 22 joints, metres, Y up (physics: any skeleton, in its unit).
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import find_peaks

from mogeflow.eval.protocol import Reconstruction
from mogeflow.motion import joints_from_features
from mogeflow.motion.kinematics import facing_direction
from mogeflow.motion.physics import foot_skating, ground_penetration
from mogeflow.motion.skeleton import HUMANML3D, Skeleton, get_skeleton

PELVIS, L_KNEE, R_KNEE, HEAD = 0, 4, 5, 15
L_SHOULDER, R_SHOULDER, L_WRIST, R_WRIST = 16, 17, 20, 21
FOOT_JOINTS = (7, 10, 8, 11)  # left ankle, left toe, right ankle, right toe
SIDE_FOOT = {"left": (7, 10), "right": (8, 11)}
SIDE_WRIST = {"left": L_WRIST, "right": R_WRIST}
SIDE_SHOULDER = {"left": L_SHOULDER, "right": R_SHOULDER}
SIDE_KNEE = {"left": L_KNEE, "right": R_KNEE}

IN_PLACE_METRES = 0.5        # less travel than this is "in place"
DISTANCE_TOLERANCE = (0.4, 0.3)  # |error| <= max(0.4 m, 30 % of the true distance)
TURN_TOLERANCE_DEG = 30.0
FULL_TURN_TOLERANCE_DEG = 60.0
AIRBORNE_CLEARANCE = 0.04    # every foot joint this far above the clip's floor level
KICK_HEIGHT = 0.35           # foot joint above the floor level (m)
PUNCH_REACH = 0.38           # wrist ahead of its shoulder along the heading (m)
RAISED_HAND = 0.05           # wrist above its shoulder (m)
RAISED_SHARE = 0.2           # share of the segment a raised hand stays up
CLAP_DISTANCE = 0.38         # wrists closer than this (m; the hands' centres, so not 0)
SQUAT_DROP = 0.15            # pelvis below its standing height (m)
SIT_DROP = 0.25
KNEEL_HEIGHT = 0.2           # knee this close to the floor (m)
BOW_DROP = 0.12              # head drop (m) with the pelvis staying up
FLOOR_REACH = 0.55           # a wrist this low (m)
PEAK_PROMINENCE = {"kick": 0.1, "punch": 0.12, "squat": 0.08}  # m, between repetitions
SPEED_WINDOW_S = 1.0         # travel speed = the fastest 1 s of the segment (a full stride)
# Speed-class boundaries (m/s) per locomotion action: slowly | normally | quickly. Midpoints of
# the built-in corpus's class ranges, times 0.985: the windowed speed measured on its test
# motions is 0.985 +- 0.01 of the generated speed (gait bob and easing).
SPEED_BOUNDARIES = {"walk": (1.06, 1.42), "jog": (2.17, 2.47), "run": (3.11, 3.8),
                    "walk_backward": (0.56, 0.81), "side_step": (0.42, 0.59)}
SPEED_CLASSES = ("slowly", "normally", "quickly")

LOCOMOTION = ("walk", "jog", "run", "walk_backward", "side_step")


@dataclass(frozen=True)
class AttributeCheck:
    """One comparison: what the ground truth says and what was measured."""

    clip: str
    segment: int
    attribute: str
    expected: object
    measured: object
    ok: bool


@dataclass
class AttributeReport:
    """All checks of a set of motions, with physical metrics.

    `note` says why there are no checks when the motions have no ground truth.
    """

    checks: list[AttributeCheck]
    physics: dict[str, float] = field(default_factory=dict)
    unchecked: list[str] = field(default_factory=list)
    note: str | None = None

    def per_attribute(self) -> dict[str, float]:
        """Attribute -> share of its checks that passed."""
        by: dict[str, list[bool]] = defaultdict(list)
        for c in self.checks:
            by[c.attribute].append(c.ok)
        return {a: float(np.mean(v)) for a, v in sorted(by.items())}

    def counts(self) -> dict[str, int]:
        by: dict[str, int] = defaultdict(int)
        for c in self.checks:
            by[c.attribute] += 1
        return dict(sorted(by.items()))

    @property
    def overall(self) -> float:
        """Share of all checks that passed (nan when there were none)."""
        return float(np.mean([c.ok for c in self.checks])) if self.checks else float("nan")

    def failures(self) -> list[AttributeCheck]:
        return [c for c in self.checks if not c.ok]

    def to_dict(self) -> dict:
        return {"overall": self.overall if self.checks else None,
                "per_attribute": self.per_attribute(), "checks_per_attribute": self.counts(),
                "physics": self.physics,
                "unchecked_clips": self.unchecked, "note": self.note}

    def headline(self) -> str:
        """One line: the overall pass rate and its number of checks (if any), and physics."""
        physics = ", ".join(f"{k} {v:.4g}" for k, v in self.physics.items())
        if not self.checks:
            return f"no attribute checks; physics: {physics}"
        return f"overall {self.overall:.3f} over {len(self.checks)} checks; physics: {physics}"

    def table(self) -> str:
        """Markdown accuracy per attribute; the note alone when there were no checks."""
        if not self.checks and self.note:
            return self.note
        lines = ["| attribute | accuracy | checks |", "|---|---|---|"]
        counts = self.counts()
        for a, acc in self.per_attribute().items():
            lines.append(f"| {a} | {acc:.3f} | {counts[a]} |")
        lines.append(f"| **overall** | {self.overall:.3f} | {len(self.checks)} |")
        return "\n".join(lines)


# -- measurements ------------------------------------------------------------------------------


def heading_yaw(joints: np.ndarray) -> np.ndarray:
    """(T, J, 3) -> (T,) unwrapped heading angle (rad); increasing = turning left."""
    f = facing_direction(joints, HUMANML3D, official=False)
    return np.unwrap(np.arctan2(f[:, 0], f[:, 2]))


def _body_frame(yaw: float) -> tuple[np.ndarray, np.ndarray]:
    forward = np.array([np.sin(yaw), np.cos(yaw)])
    left = np.array([np.cos(yaw), -np.sin(yaw)])
    return forward, left


def travel(joints: np.ndarray, yaw: np.ndarray, a: int, b: int) -> tuple[str, float]:
    """Direction class and distance (m) of the root between frames a and b-1."""
    d = joints[b - 1, PELVIS, [0, 2]] - joints[a, PELVIS, [0, 2]]
    dist = float(np.linalg.norm(d))
    if dist < IN_PLACE_METRES:
        return "in place", dist
    forward, left = _body_frame(float(yaw[a]))
    fwd, lft = float(d @ forward), float(d @ left)
    if abs(fwd) >= abs(lft):
        return ("forward" if fwd > 0 else "backward"), dist
    return ("left" if lft > 0 else "right"), dist


def _count_rises(signal: np.ndarray, high: float, low: float) -> int:
    """Times `signal` rises above `high` after having been below `low` (hysteresis)."""
    count, armed = 0, True
    for v in signal:
        if armed and v > high:
            count, armed = count + 1, False
        elif not armed and v < low:
            armed = True
    return count


def _count_peaks(signal: np.ndarray, height: float, prominence: float) -> int:
    """Peaks of `signal` at least `height` high that stand `prominence` above their bases."""
    padded = np.pad(signal, 1, constant_values=min(float(signal.min()), height) - prominence)
    return len(find_peaks(padded, height=height, prominence=prominence)[0])


def travel_speed(joints: np.ndarray, a: int, b: int, fps: float) -> float:
    """The fastest root travel (m/s) over a window of `SPEED_WINDOW_S` within frames a..b-1."""
    x = joints[a:b, PELVIS][:, [0, 2]]
    w = max(1, min(int(round(SPEED_WINDOW_S * fps)), len(x) - 1))
    return float((np.linalg.norm(x[w:] - x[:-w], axis=-1) / (w / fps)).max())


def _smooth(x: np.ndarray, width: int = 3) -> np.ndarray:
    if len(x) < width:
        return x
    kernel = np.ones(width) / width
    return np.convolve(np.pad(x, (width // 2, width // 2), mode="edge"), kernel, mode="valid")


@dataclass
class _Clip:
    """Per-clip quantities shared by the checks."""

    joints: np.ndarray
    yaw: np.ndarray
    floor: float
    standing_pelvis: float
    standing_head: float
    fps: float

    @classmethod
    def measure(cls, joints: np.ndarray, fps: float) -> _Clip:
        lowest_foot = joints[:, FOOT_JOINTS, 1].min(1)
        return cls(joints, heading_yaw(joints), float(np.percentile(lowest_foot, 5)),
                   float(np.percentile(joints[:, PELVIS, 1], 75)),
                   float(np.percentile(joints[:, HEAD, 1], 75)), fps)

    def airborne_phases(self, a: int, b: int) -> int:
        lowest = self.joints[a:b, FOOT_JOINTS, 1].min(1) - self.floor
        return _count_rises(_smooth(lowest), AIRBORNE_CLEARANCE, AIRBORNE_CLEARANCE / 2)

    def pelvis_drop(self, a: int, b: int) -> np.ndarray:
        return self.standing_pelvis - self.joints[a:b, PELVIS, 1]

    def reach(self, side: str, a: int, b: int) -> np.ndarray:
        """(b-a,) wrist ahead of its shoulder along the heading (m)."""
        rel = self.joints[a:b, SIDE_WRIST[side], :] - self.joints[a:b, SIDE_SHOULDER[side], :]
        forward = np.stack([np.sin(self.yaw[a:b]), np.cos(self.yaw[a:b])], -1)
        return (rel[:, [0, 2]] * forward).sum(-1)

    def hand_raised(self, side: str, a: int, b: int) -> float:
        """Share of frames with the wrist above its shoulder."""
        up = self.joints[a:b, SIDE_WRIST[side], 1] - self.joints[a:b, SIDE_SHOULDER[side], 1]
        return float((up > RAISED_HAND).mean())

    def foot_height(self, side: str, a: int, b: int) -> np.ndarray:
        return self.joints[a:b, list(SIDE_FOOT[side]), 1].max(1) - self.floor


def _which(values: dict[str, float], both_ratio: float | None = None) -> str:
    """The side with the larger value, or "both" when the smaller is within `both_ratio`."""
    left, right = values["left"], values["right"]
    if both_ratio is not None and min(left, right) >= both_ratio * max(left, right) > 0:
        return "both"
    return "left" if left > right else "right"


# -- checks ------------------------------------------------------------------------------------


def _locomotion_checks(clip: _Clip, seg: dict, a: int, b: int, add) -> None:
    action, p, measured = seg["action"], seg["params"], seg.get("measured", {})
    direction, dist = travel(clip.joints, clip.yaw, a, b)
    expected_dir = {"walk_backward": "backward", "side_step": p.get("direction"),
                    "jump_forward": "forward"}.get(action, "forward")
    true_dist = measured.get("distance_m")
    if true_dist is not None and true_dist >= IN_PLACE_METRES:
        add("travel direction", expected_dir, direction, direction == expected_dir)
    if true_dist is not None:
        tol = max(DISTANCE_TOLERANCE[0], DISTANCE_TOLERANCE[1] * true_dist)
        add("travel distance", round(true_dist, 2), round(dist, 2), abs(dist - true_dist) <= tol)
    if action in SPEED_BOUNDARIES and "speed" in p:
        speed = travel_speed(clip.joints, a, b, clip.fps)
        lo, hi = SPEED_BOUNDARIES[action]
        cls = SPEED_CLASSES[int(speed >= lo) + int(speed >= hi)]
        add("speed class", p["speed"], cls, cls == p["speed"])


def _turn_check(clip: _Clip, expected_deg: float, tolerance: float, a: int, b: int, add) -> None:
    turned = float(np.degrees(clip.yaw[b - 1] - clip.yaw[a]))
    side = "left" if expected_deg > 0 else "right"
    measured_side = "left" if turned > 0 else "right"
    add("turn direction", side, measured_side, side == measured_side)
    add("turn angle", round(abs(expected_deg)), round(abs(turned)),
        abs(abs(turned) - abs(expected_deg)) <= tolerance)


def _upper_checks(clip: _Clip, action: str, p: dict, a: int, b: int, add,
                  layered: bool = False) -> None:
    side = p.get("side", "both")
    if action in ("wave", "raise_arms"):
        raised = {s: clip.hand_raised(s, a, b) for s in ("left", "right")}
        hands = [s for s in ("left", "right") if raised[s] >= RAISED_SHARE]
        got = "both" if len(hands) == 2 else hands[0] if hands else "none"
        add(f"{action.replace('_', ' ')} hand", side, got, got == side)
    elif action == "punch":
        reach = {s: float(clip.reach(s, a, b).max()) for s in ("left", "right")}
        got = _which(reach)
        add("punch hand", side, got, got == side and reach[got] >= PUNCH_REACH)
        if side in SIDE_WRIST and not layered:  # over locomotion, punches blend into a hold
            reps = _count_peaks(clip.reach(side, a, b), PUNCH_REACH, PEAK_PROMINENCE["punch"])
            add("punch repetitions", p.get("reps"), reps, reps == p.get("reps"))
    elif action == "clap":
        gap = np.linalg.norm(clip.joints[a:b, L_WRIST] - clip.joints[a:b, R_WRIST], axis=-1)
        add("clap", f"wrists within {CLAP_DISTANCE} m", round(float(gap.min()), 2),
            gap.min() <= CLAP_DISTANCE)
    elif action == "throw":
        speed = {s: float(np.linalg.norm(np.diff(clip.joints[a:b, SIDE_WRIST[s]], axis=0),
                                         axis=-1).max()) for s in ("left", "right")}
        got = _which(speed)
        add("throw hand", side, got, got == side)


def check_segment(clip: _Clip, seg: dict, a: int, b: int, add) -> None:
    """Append the checks of one ground-truth segment over frames a..b-1."""
    action, p = seg["action"], seg["params"]
    if action in LOCOMOTION:
        _locomotion_checks(clip, seg, a, b, add)
    elif action == "turn":
        _turn_check(clip, p["angle"] * (1 if p["side"] == "left" else -1), TURN_TOLERANCE_DEG,
                    a, b, add)
    elif action == "spin":
        _turn_check(clip, 360.0 * (1 if p["side"] == "left" else -1), FULL_TURN_TOLERANCE_DEG,
                    a, b, add)
    elif action == "walk_circle":
        sense = 1 if p["direction"] == "counterclockwise" else -1
        _turn_check(clip, 360.0 * p["fraction"] * sense, FULL_TURN_TOLERANCE_DEG, a, b, add)
    elif action in ("march", "stand"):
        direction, _ = travel(clip.joints, clip.yaw, a, b)
        add("travel direction", "in place", direction, direction == "in place")
    elif action in ("jump", "jump_forward"):
        n = clip.airborne_phases(a, b)
        add("jumps", p["reps"], n, n == p["reps"])
        if action == "jump_forward":
            _locomotion_checks(clip, seg, a, b, add)
    elif action == "hop":
        n = clip.airborne_phases(a, b)
        add("hops", p["reps"], n, n == p["reps"])
        lifted = {s: float(clip.foot_height(s, a, b).mean()) for s in ("left", "right")}
        standing_on = "left" if lifted["right"] > lifted["left"] else "right"
        add("hop foot", p["side"], standing_on, standing_on == p["side"])
    elif action == "kick":
        height = {s: float(clip.foot_height(s, a, b).max()) for s in ("left", "right")}
        got = _which(height)
        add("kick foot", p["side"], got, got == p["side"] and height[got] >= KICK_HEIGHT)
        reps = _count_peaks(clip.foot_height(p["side"], a, b), KICK_HEIGHT,
                            PEAK_PROMINENCE["kick"])
        add("kick repetitions", p["reps"], reps, reps == p["reps"])
    elif action == "squat":
        drop = clip.pelvis_drop(a, b)
        add("squat depth", f">= {SQUAT_DROP} m", round(float(drop.max()), 2),
            drop.max() >= SQUAT_DROP)
        reps = _count_peaks(drop, SQUAT_DROP, PEAK_PROMINENCE["squat"])
        add("squat repetitions", p["reps"], reps, reps == p["reps"])
    elif action == "sit_stand":
        drop = clip.pelvis_drop(a, b)
        add("sitting", f"pelvis drop >= {SIT_DROP} m", round(float(drop.max()), 2),
            drop.max() >= SIT_DROP)
    elif action == "kneel":
        knees = {s: float(clip.joints[a:b, SIDE_KNEE[s], 1].min() - clip.floor)
                 for s in ("left", "right")}
        got = "left" if knees["left"] < knees["right"] else "right"
        add("kneel side", p["side"], got, got == p["side"] and knees[got] <= KNEEL_HEIGHT)
    elif action == "bow":
        head = clip.standing_head - clip.joints[a:b, HEAD, 1]
        add("bow", f"head drop >= {BOW_DROP} m", round(float(head.max()), 2),
            head.max() >= BOW_DROP)
    elif action == "pick_up":
        low = float(clip.joints[a:b, [L_WRIST, R_WRIST], 1].min() - clip.floor)
        add("reach floor", f"wrist <= {FLOOR_REACH} m", round(low, 2), low <= FLOOR_REACH)
    elif action == "stretch":
        both = min(clip.hand_raised(s, a, b) for s in ("left", "right"))
        add("stretch hands", "both", round(both, 2), both >= RAISED_SHARE)
    else:
        _upper_checks(clip, action, p, a, b, add)
    upper = seg.get("upper")
    if upper:
        _upper_checks(clip, upper["action"], upper["params"], a, b, add, layered=True)


def check_clip(joints: np.ndarray, attributes: dict) -> list[AttributeCheck]:
    """(T, 22, 3) joint positions + the clip's ground truth -> its checks (none for real mocap).

    Segment spans are scaled by T / num_frames, so a generated motion of another length is
    compared over the corresponding share of its frames.
    """
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (22, 3):
        raise ValueError(f"joints must be (T, 22, 3), got {joints.shape}")
    if attributes.get("real"):
        return []
    name = attributes.get("name", "?")
    clip = _Clip.measure(joints, float(attributes.get("fps", HUMANML3D.fps)))
    scale = len(joints) / max(int(attributes.get("num_frames", len(joints))), 1)
    checks: list[AttributeCheck] = []
    for i, seg in enumerate(attributes["segments"]):
        a = min(int(round(seg["start"] * scale)), len(joints) - 2)
        b = max(min(int(round(seg["end"] * scale)), len(joints)), a + 2)

        def add(attribute, expected, measured, ok, _i=i):
            checks.append(AttributeCheck(name, _i, attribute, expected, measured, bool(ok)))

        check_segment(clip, seg, a, b, add)
    return checks


def physics_summary(joint_clips: list[np.ndarray], skeleton: str | Skeleton = "humanml3d"
                    ) -> dict[str, float]:
    """Mean foot skating (m/frame while in contact, feet below 5 cm) and ground penetration.

    Args:
        joint_clips: (T_i, J, 3) joints of each clip, in the skeleton's unit.
    """
    skeleton = get_skeleton(skeleton)
    if not joint_clips:
        raise ValueError("physics_summary needs at least one joint clip, got none")
    skating = [foot_skating(j, skeleton, max_height=0.05).mean_slide for j in joint_clips
               if len(j) > 2]
    penetration = [ground_penetration(j, skeleton) for j in joint_clips]
    return {"foot_skating_m_per_frame": float(np.mean(skating)) if skating else float("nan"),
            "ground_penetration_min_m": float(np.min([p.min_height for p in penetration])),
            "frames_below_floor": float(np.mean([p.frames_below for p in penetration]))}


def attribute_report(motions: list[np.ndarray], attributes: list[dict | None],
                     skeleton: str | Skeleton = "humanml3d", names: list[str] | None = None
                     ) -> AttributeReport:
    """Check motions against their clips' ground truth.

    Args:
        motions: per clip either (T, J, 3) joints or (T, D) unnormalised features of
            `skeleton` (checks need the 22-joint HumanML3D skeleton; physics any).
        attributes: the matching ground truth dicts; None (no attributes file) or real-mocap
            clips are listed in `unchecked`.
        names: clip names for `unchecked` where the ground truth names none (default: index).
    """
    if len(motions) != len(attributes):
        raise ValueError(f"{len(motions)} motions but {len(attributes)} attribute records")
    if names is not None and len(names) != len(motions):
        raise ValueError(f"{len(motions)} motions but {len(names)} names")
    skeleton = get_skeleton(skeleton)
    joint_clips, checks, unchecked = [], [], []
    for i, (m, attr) in enumerate(zip(motions, attributes, strict=True)):
        m = np.asarray(m)
        joints = m if m.ndim == 3 else joints_from_features(m.astype(np.float32), skeleton)
        joint_clips.append(np.asarray(joints, np.float64))
        found = check_clip(joints, attr) if attr is not None else []
        if not found:
            fallback = names[i] if names is not None else str(i)
            unchecked.append(attr.get("name", fallback) if attr else fallback)
        checks += found
    return AttributeReport(checks, physics_summary(joint_clips, skeleton), unchecked)


def ground_truth_clips(dataset, split: str = "test") -> tuple[list, list[dict | None]]:
    """The whole-clip samples of a split that attribute checks cover, with their ground truth.

    These are the clips with an attributes/NAME.json that are not real motion capture; when
    the split has none (any HumanML3D or KIT-ML folder), every whole-clip sample, each with
    None, so the physics measures still cover the split.
    """
    samples = [s for s in dataset.split(split) if s.start == 0 and s.name == s.clip]
    attrs = [dataset.attributes(s.clip) for s in samples]
    keep = [i for i, a in enumerate(attrs) if a is not None and not a.get("real")]
    if not keep:
        return samples, [None] * len(samples)
    return [samples[i] for i in keep], [attrs[i] for i in keep]


def no_ground_truth_note(dataset, split: str) -> str:
    """The one line said when a split has no clip with attribute ground truth."""
    return (f"attribute checks are not available for {dataset.name}: no clip of its {split!r} "
            "split has ground truth (attributes/NAME.json, which only the built-in corpus has)")


def dataset_attribute_report(dataset, split: str = "test", generate_fn=None, seed: int = 0
                             ) -> AttributeReport:
    """Attribute checks of a split's whole-clip samples: real motions, or `generate_fn`'s.

    With `generate_fn` (see `mogeflow.eval.protocol.GenerateFn`), each clip's first caption
    and length are generated in batches of 32 with seeds seed, seed+1, ...; a
    `Reconstruction` rebuilds the real clips instead. Without ground truth in the split
    (see `ground_truth_clips`) the report has physics only, and says so in `note`.
    """
    samples, attrs = ground_truth_clips(dataset, split)
    if not samples:
        raise ValueError(f"split {split!r} of {dataset.name} has no whole-clip sample to "
                         "measure; every sample is a sub-span or outside the length policy")
    if generate_fn is None:
        motions = [s.features for s in samples]
    elif isinstance(generate_fn, Reconstruction):
        motions = generate_fn.reconstruct([s.features for s in samples])
    else:
        motions = []
        for b in range(0, len(samples), 32):
            batch = samples[b:b + 32]
            motions += generate_fn([s.captions[0].text for s in batch],
                                   np.array([s.length for s in batch]), seed + b // 32)
    report = attribute_report(motions, attrs, dataset.skeleton, [s.clip for s in samples])
    if all(a is None for a in attrs):
        report.note = f"{no_ground_truth_note(dataset, split)}; physics measures only"
    return report


def attribute_accuracy(dataset, split: str = "test", generate_fn=None, seed: int = 0) -> dict:
    """`dataset_attribute_report`'s overall pass rate with its 95% binomial half-width:
    {"mean", "half_width", "checks"} (the table cell of the comparison and flow benches).

    A split without ground truth gives {nan, nan, 0} without generating anything.
    """
    if all(a is None for a in ground_truth_clips(dataset, split)[1]):
        return {"mean": float("nan"), "half_width": float("nan"), "checks": 0}
    report = dataset_attribute_report(dataset, split, generate_fn, seed=seed)
    return accuracy_cell(report.overall, len(report.checks))


def saved_accuracy(report: dict) -> dict | None:
    """`attribute_accuracy`'s cell from a saved report (`AttributeReport.to_dict()`, as
    06_evaluation's attributes.json holds per row); None when it has no checks."""
    checks = int(sum(report.get("checks_per_attribute", {}).values()))
    if report.get("overall") is None or checks == 0:
        return None
    return accuracy_cell(float(report["overall"]), checks)


def accuracy_cell(p: float, n: int) -> dict:
    """{"mean": p, "half_width": the 95% binomial half-width over n checks, "checks": n}."""
    half = 1.96 * math.sqrt(p * (1 - p) / n) if n else float("nan")
    return {"mean": p, "half_width": half, "checks": n}
