"""Foot trajectories from footstep plans: planted feet stay put, swings arc between plants.

A foot's plan is a list of `Plant`s (where the ankle rests, facing which way, from when to
when, in seconds). Between two plants the ankle swings along a minimum-jerk path with a lift
arc. With heel-toe roll (forward walking), the foot lands heel first (rotating about the
ankle) and pushes off over the toe (rotating about the toe joint, which stays fixed), as
people do; other gaits keep the foot flat, or on the forefoot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data_prep.builtin.body import ANKLE_HEIGHT, FLAT_PITCH, LENGTHS

FOOT_LENGTH = float(LENGTHS[10:12].mean())
HEEL_STRIKE_PITCH = -0.3   # toes up relative to flat at heel strike (radians)
TOE_OFF_PITCH = 0.75       # toes down relative to flat at toe off
HEEL_STRIKE_SHARE = 0.15   # share of the stance spent rolling from the heel onto the foot
HEEL_OFF_SHARE = 0.35      # share of the stance spent rolling onto the toe


@dataclass
class Plant:
    """The ankle resting at `position` (3,) facing `yaw` from `land` to `lift` (seconds)."""

    position: np.ndarray
    yaw: float
    land: float = -np.inf
    lift: float = np.inf


@dataclass(frozen=True)
class SwingShape:
    """How a foot travels between plants: lift height (m), forward bulge at mid swing (m, in
    the foot's facing direction), time of the highest point (0..1), heel-toe roll or not,
    the extra toe-down pitch of a forefoot stance (running: the toe joint sits where a
    flat foot's would, the heel stays up), and how much the swing path follows the pelvis
    (0: eased between the plants in the world; 1: eased relative to the moving pelvis, so
    a fast runner's foot leaves the ground already travelling instead of lagging behind)."""

    lift: float = 0.08
    bulge: float = 0.0
    peak: float = 0.5
    roll: bool = True
    stance_pitch: float = 0.0
    body_follow: float = 0.0


def minimum_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10 - 15 * s + 6 * s ** 2)


def _forward(yaw: np.ndarray | float) -> np.ndarray:
    yaw = np.asarray(yaw, dtype=np.float64)
    return np.stack([np.sin(yaw), np.zeros_like(yaw), np.cos(yaw)], -1)


def foot_vector(yaw, pitch) -> np.ndarray:
    """Ankle -> toe vectors (..., 3) for foot headings and downward pitches (radians)."""
    pitch = np.asarray(pitch, dtype=np.float64)
    fwd = _forward(yaw)
    return FOOT_LENGTH * (np.cos(pitch)[..., None] * fwd
                          - np.sin(pitch)[..., None] * np.array([0.0, 1.0, 0.0]))


def _lift_arc(s: np.ndarray, peak: float) -> np.ndarray:
    """0 at both ends, 1 at `peak`: a sine arc on a warped time axis."""
    warped = np.where(s < peak, 0.5 * s / peak, 0.5 + 0.5 * (s - peak) / (1 - peak))
    return np.sin(np.pi * np.clip(warped, 0.0, 1.0))


def _stance(plant: Plant, t: np.ndarray, shape: SwingShape) -> tuple[np.ndarray, np.ndarray]:
    """Ankle positions (n, 3) and foot pitch (n,) while `plant` holds, times t (n,)."""
    n = len(t)
    ankle = np.repeat(plant.position[None], n, 0)
    duration = plant.lift - plant.land
    # Standing plants (the first and the last, unbounded in time) are always flat-footed.
    forefoot = shape.stance_pitch if np.isfinite(duration) else 0.0
    pitch = np.full(n, FLAT_PITCH + forefoot)
    if forefoot:
        toe = plant.position + foot_vector(plant.yaw, FLAT_PITCH)
        ankle[:] = toe - foot_vector(plant.yaw, pitch[0])
    if not shape.roll or not np.isfinite(duration):
        return ankle, pitch
    u = (t - plant.land) / duration
    strike = u < HEEL_STRIKE_SHARE
    pitch[strike] = FLAT_PITCH + HEEL_STRIKE_PITCH * (1 - minimum_jerk(
        u[strike] / HEEL_STRIKE_SHARE))
    push = u > 1 - HEEL_OFF_SHARE
    if push.any():
        toe = plant.position + foot_vector(plant.yaw, FLAT_PITCH)
        roll = minimum_jerk((u[push] - (1 - HEEL_OFF_SHARE)) / HEEL_OFF_SHARE)
        pitch[push] = FLAT_PITCH + TOE_OFF_PITCH * roll
        ankle[push] = toe - foot_vector(plant.yaw, pitch[push])
    return ankle, pitch


def foot_track(plants: list[Plant], times: np.ndarray, shape: SwingShape,
               root: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A foot's ankle positions (n, 3), pitch (n,) and yaw (n,) at `times` (n,) seconds.

    `plants` are in time order; the first may start at -inf and the last end at +inf.
    `root` (n, 3): the pelvis positions at `times`, needed when `shape.body_follow` > 0.
    """
    def root_at(t: float) -> np.ndarray:
        return np.array([np.interp(t, times, root[:, k]) for k in range(3)])

    n = len(times)
    ankle = np.zeros((n, 3))
    pitch = np.zeros(n)
    yaw = np.zeros(n)
    for i, plant in enumerate(plants):
        held = (times >= plant.land) & (times <= plant.lift)
        ankle[held], pitch[held] = _stance(plant, times[held], shape)
        yaw[held] = plant.yaw
        if i + 1 == len(plants):
            continue
        nxt = plants[i + 1]
        swinging = (times > plant.lift) & (times < nxt.land)
        if not swinging.any():
            continue
        s = (times[swinging] - plant.lift) / (nxt.land - plant.lift)
        start_ankle, start_pitch = _stance(plant, np.array([plant.lift]), shape)
        end_ankle, end_pitch = _stance(nxt, np.array([nxt.land]), shape)
        m = minimum_jerk(s)[:, None]
        turn = np.angle(np.exp(1j * (nxt.yaw - plant.yaw)))
        yaw[swinging] = plant.yaw + turn * minimum_jerk(s)
        path = start_ankle * (1 - m) + end_ankle * m
        if shape.body_follow > 0:
            rel0, rel1 = start_ankle - root_at(plant.lift), end_ankle - root_at(nxt.land)
            body = root[swinging] + rel0 * (1 - m) + rel1 * m
            path[:, [0, 2]] += shape.body_follow * (body[:, [0, 2]] - path[:, [0, 2]])
        arc = _lift_arc(s, shape.peak)
        path[:, 1] += shape.lift * arc
        path += shape.bulge * np.sin(np.pi * s)[:, None] * _forward(yaw[swinging])
        ankle[swinging] = path
        pitch[swinging] = start_pitch * (1 - m[:, 0]) + end_pitch * m[:, 0]
    ankle[:, 1] = np.maximum(ankle[:, 1], ANKLE_HEIGHT - 0.005)
    return ankle, pitch, yaw
