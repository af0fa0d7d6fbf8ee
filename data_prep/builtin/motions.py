"""The action library: each action writes a stretch of `PoseTracks` from the current state.

A `ClipBuilder` holds the body's state between actions (where the pelvis is, which way it
faces, where each foot is planted) and appends one action after another. Every action starts
and ends standing with both feet planted, with eased starts and stops, so any sequence joins
smoothly; upper-body actions can also be layered over a locomotion segment. Speeds, step
times and ranges of motion follow typical adult values (walking about 1.3 m/s at ~110 steps
per minute, running 2.7-4.5 m/s at ~180 steps per minute with a flight phase on the
forefoot).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from data_prep.builtin.body import (
    ANKLE_HEIGHT,
    FLAT_PITCH,
    PoseTracks,
    arm_pose,
    fit_pelvis_height,
    leg_length,
    pose_joints,
)
from data_prep.builtin.gait import Plant, SwingShape, foot_track, foot_vector, minimum_jerk

FPS = 20.0
LEFT, RIGHT = 0, 1
SHOULDER_HALF_WIDTH = 0.19  # shoulder joint to the body's midline (m)
GRAVITY = 9.81
ACCELERATION = 4.0  # m/s^2 when starting or stopping a walk or run
SIDES = ("left", "right")


@dataclass(frozen=True)
class Style:
    """Per-clip body habits: a tempo factor, an amplitude factor, stance half-width (m),
    resting arm abduction and elbow bend (rad), a posture lean (rad) and noise strength."""

    tempo: float
    amplitude: float
    half_width: float
    arm_abduct: float
    arm_elbow: float
    lean: float
    noise: float

    @classmethod
    def sample(cls, rng: np.random.Generator) -> Style:
        return cls(tempo=rng.uniform(0.9, 1.1), amplitude=rng.uniform(0.8, 1.2),
                   half_width=rng.uniform(0.085, 0.125), arm_abduct=rng.uniform(0.04, 0.14),
                   arm_elbow=rng.uniform(0.12, 0.35), lean=rng.uniform(-0.03, 0.08),
                   noise=rng.uniform(0.5, 1.5))


def standing_height() -> float:
    """Pelvis height of a relaxed stance (knees just short of locked)."""
    return ANKLE_HEIGHT + 0.97 * leg_length(LEFT) + 0.085


def smoothstep(x: np.ndarray) -> np.ndarray:
    return minimum_jerk(x)


def flight_time(height: float) -> float:
    """Seconds in the air for a ballistic rise of `height` metres."""
    return 2 * np.sqrt(2 * height / GRAVITY)


def ballistic_rise(t: np.ndarray, duration: float) -> np.ndarray:
    """Height (m) over the take-off point, t seconds into a flight of `duration` seconds."""
    return 0.5 * GRAVITY * t * (duration - t)


def envelope(n: int, ramp: int) -> np.ndarray:
    """(n,) 0 -> 1 -> 0 with minimum-jerk ramps of `ramp` frames at both ends."""
    i = np.arange(n, dtype=np.float64)
    ramp = max(1, min(ramp, n // 2))
    return smoothstep(i / ramp) * smoothstep((n - 1 - i) / ramp)


def _rot2(vec: np.ndarray, yaw: np.ndarray | float) -> np.ndarray:
    """Rotate (..., 3) body-frame vectors (x left, z forward) by heading yaw into the world."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    x, y, z = vec[..., 0], vec[..., 1], vec[..., 2]
    return np.stack([c * x + s * z, np.broadcast_to(y, np.broadcast(x, yaw).shape),
                     -s * x + c * z], -1)


@dataclass(frozen=True)
class Gait:
    """Step time (s per step), duty factor (stance share of a stride), swing shape, arm swing
    and elbow bend (rad), vertical bob (m, negative = lowest at mid-stance), pelvis drop (m),
    forward lean (rad), sideways sway of the pelvis over the stance foot (m)."""

    step_time: float
    duty: float
    shape: SwingShape
    arm_swing: float
    elbow: float
    bob: float
    crouch: float = 0.0
    lean: float = 0.0
    sway: float = 0.02


SPEEDS = {  # action -> speed word -> (m/s range, step time s)
    "walk": {"slowly": ((0.85, 1.0), 0.62), "normally": ((1.15, 1.4), 0.54),
             "quickly": ((1.5, 1.75), 0.47)},
    "jog": {"slowly": ((1.9, 2.2), 0.37), "normally": ((2.2, 2.5), 0.35),
            "quickly": ((2.5, 2.8), 0.33)},
    "run": {"slowly": ((2.7, 3.1), 0.34), "normally": ((3.2, 3.8), 0.32),
            "quickly": ((3.9, 4.5), 0.30)},
    "walk_backward": {"slowly": ((0.4, 0.55), 0.62), "normally": ((0.6, 0.8), 0.55),
                      "quickly": ((0.85, 1.0), 0.5)},
    "side_step": {"slowly": ((0.3, 0.4), 0.6), "normally": ((0.45, 0.6), 0.52),
                  "quickly": ((0.6, 0.75), 0.45)},
}


def gait_for(action: str, step_time: float, amplitude: float) -> Gait:
    """The gait an action walks with, at a given step time."""
    a = amplitude
    if action in ("jog", "run"):
        fast = action == "run"
        return Gait(step_time, 0.34 if fast else 0.4,
                    SwingShape(lift=0.28 if fast else 0.18, bulge=0.05, peak=0.45, roll=False,
                               stance_pitch=0.55 if fast else 0.4, body_follow=0.6),
                    arm_swing=(0.6 if fast else 0.45) * a, elbow=1.45 if fast else 1.3,
                    bob=-0.03, crouch=0.05 if fast else 0.035, lean=0.14 if fast else 0.09,
                    sway=0.008)
    if action == "march":
        return Gait(step_time, 0.62, SwingShape(lift=0.36, bulge=0.22, peak=0.5, roll=False),
                    arm_swing=0.55 * a, elbow=1.3, bob=0.01, sway=0.03)
    if action in ("walk_backward", "side_step"):
        return Gait(step_time, 0.64, SwingShape(lift=0.06, roll=False),
                    arm_swing=0.12 * a, elbow=0.35, bob=0.012)
    if action in ("turn", "spin"):
        return Gait(step_time, 0.6, SwingShape(lift=0.06, roll=False),
                    arm_swing=0.05 * a, elbow=0.4, bob=0.008)
    return Gait(step_time, 0.6, SwingShape(lift=0.075, roll=True), arm_swing=0.3 * a,
                elbow=0.35, bob=0.018, lean=0.03)


class ClipBuilder:
    """Appends actions to one clip and turns the result into joints."""

    def __init__(self, rng: np.random.Generator, style: Style, heading: float = 0.0):
        self.rng = rng
        self.style = style
        self.parts: list[PoseTracks] = []
        self.root_xz = np.zeros(2)
        self.heading = heading
        self.height = standing_height()
        w = style.half_width
        self.feet = [np.array([w, ANKLE_HEIGHT, 0.0]), np.array([-w, ANKLE_HEIGHT, 0.0])]
        self.feet = [_rot2(f, heading) for f in self.feet]
        self.foot_yaw = [heading + 0.08, heading - 0.08]
        self.cruise: tuple[int, int] | None = None  # frames at full speed of the last locomotion

    def state(self) -> tuple:
        """The state the next action starts from (to undo an action that does not fit)."""
        return (len(self.parts), self.root_xz.copy(), self.heading,
                [f.copy() for f in self.feet], list(self.foot_yaw))

    def restore(self, state: tuple) -> None:
        count, self.root_xz, self.heading, self.feet, self.foot_yaw = state
        del self.parts[count:]

    @property
    def frames(self) -> int:
        return sum(p.num_frames for p in self.parts)

    # -- segment scaffolding ---------------------------------------------------------------

    def _stand_tracks(self, n: int) -> PoseTracks:
        """n frames of standing still in the current state, with the clip's posture."""
        tr = PoseTracks.neutral(n)
        tr.root[:] = [self.root_xz[0], self.height, self.root_xz[1]]
        tr.heading[:] = self.heading
        tr.spine[:, 0] = self.style.lean
        for side in (LEFT, RIGHT):
            tr.ankle[side] = self.feet[side]
            tr.foot_yaw[side] = self.foot_yaw[side]
            tr.wrist[side], tr.elbow_pole[side] = self.rest_arm(side, n)
        return tr

    def rest_arm(self, side: int, n: int, flex: np.ndarray | float = 0.05,
                 elbow_extra: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The clip's resting arm, optionally flexed forward and bent more: (n, 3) twice."""
        s = self.style
        if np.ndim(flex) == 0 and np.ndim(elbow_extra) == 0:
            wrist, pole = arm_pose(side, np.array([flex]), np.array([s.arm_abduct]),
                                   np.array([s.arm_elbow + elbow_extra]))
            return np.repeat(wrist, n, 0), np.repeat(pole, n, 0)
        return arm_pose(side, np.broadcast_to(flex, (n,)), np.full(n, s.arm_abduct),
                        s.arm_elbow + np.broadcast_to(elbow_extra, (n,)))

    def _commit(self, tr: PoseTracks) -> tuple[int, int]:
        start = self.frames
        self.parts.append(tr)
        self.root_xz = tr.root[-1, [0, 2]].copy()
        self.heading = float(tr.heading[-1])
        for side in (LEFT, RIGHT):
            self.feet[side] = tr.ankle[side, -1].copy()
            self.foot_yaw[side] = float(tr.foot_yaw[side, -1])
        return start, self.frames

    # -- lower body ------------------------------------------------------------------------

    def stand(self, duration: float, upper: dict | None = None) -> tuple[int, int]:
        n = max(4, int(round(duration * FPS)))
        tr = self._stand_tracks(n)
        sway = gaussian_filter1d(self.rng.normal(size=(n + 40, 2)), 10, axis=0)[20:-20]
        sway = sway / max(1e-6, np.abs(sway).max()) * 0.012
        tr.root[:, 0] += sway[:, 0]
        tr.root[:, 2] += sway[:, 1] * 0.5
        self._layer(tr, upper)
        return self._commit(tr)

    def locomote(self, action: str, *, speed: float = 0.0, step_time: float = 0.5,
                 steps: int = 2, direction: float = 0.0, turn: float = 0.0,
                 lead: int | None = None, upper: dict | None = None) -> tuple[int, int]:
        """Steps with a root path: `speed` m/s toward `direction` (rad from facing, +left),
        turning by `turn` rad over the segment; `steps` moving steps plus a closing step."""
        gait = gait_for(action, step_time / self.style.tempo, self.style.amplitude)
        tau = gait.step_time
        swing = (1 - gait.duty) * 2 * tau
        stance = gait.duty * 2 * tau
        start = 0.15
        if lead is None:
            lead = LEFT if (turn > 0 or direction > 0.1) else (
                RIGHT if (turn < 0 or direction < -0.1) else int(self.rng.integers(2)))
        lands = start + swing + tau * np.arange(steps + 1)
        duration = lands[-1] + 0.4
        n = int(np.ceil(duration * FPS)) + 1
        times = np.arange(n) / FPS

        # Speed and turn envelopes: people speed up and slow down at about ACCELERATION.
        ramp = max(tau, speed / ACCELERATION)
        up = smoothstep((times - start) / ramp)
        down = 1 - smoothstep((times - (lands[-1] - ramp)) / ramp)
        speed_env = up * down
        cruise = np.nonzero(speed_env > 0.98)[0]
        self.cruise = (self.frames + int(cruise[0]), self.frames + int(cruise[-1]) + 1) if len(
            cruise) else None
        dt = 1 / FPS
        progress = np.cumsum(speed_env) * dt
        progress = progress / max(progress[-1], 1e-9)
        heading = self.heading + turn * progress
        travel = _rot2(np.array([np.sin(direction), 0.0, np.cos(direction)]), heading)
        velocity = travel * (speed * speed_env)[:, None]
        root = np.zeros((n, 3))
        root[:, [0, 2]] = self.root_xz + np.concatenate(
            [[[0.0, 0.0]], np.cumsum(velocity[:-1, [0, 2]] * dt, axis=0)])

        tr = self._stand_tracks(n)
        tr.heading[:] = heading
        tr.root[:, [0, 2]] = root[:, [0, 2]]

        # Footsteps: each foot lands so that at mid-stance it sits under its hip.
        plants = [[Plant(self.feet[s].copy(), self.foot_yaw[s])] for s in (LEFT, RIGHT)]
        w = self.style.half_width
        for k, land in enumerate(lands):
            side = lead if k % 2 == 0 else 1 - lead
            closing = k == len(lands) - 1
            mid = n - 1 if closing else min(n - 1, int(round((land + 0.5 * stance) * FPS)))
            outward = w if side == LEFT else -w
            pos = np.array([root[mid, 0], ANKLE_HEIGHT, root[mid, 2]]) + _rot2(
                np.array([outward, 0.0, 0.0]), heading[mid])
            toe_out = 0.08 if side == LEFT else -0.08
            plants[side][-1].lift = land - swing
            plants[side].append(Plant(pos, float(heading[mid] + toe_out), land=land))
        for side in (LEFT, RIGHT):
            tr.ankle[side], tr.foot_pitch[side], tr.foot_yaw[side] = foot_track(
                plants[side], times, gait.shape, root)

        # Gait signal: +1 when the left foot lands, -1 for the right, eased in between.
        key_t = np.concatenate([[start], lands])
        key_v = np.concatenate([[0.0], [1.0 if (k % 2 == 0) == (lead == LEFT) else -1.0
                                         for k in range(len(lands))]])
        key_v[-1] = 0.0
        idx = np.clip(np.searchsorted(key_t, times) - 1, 0, len(key_t) - 2)
        u = np.clip((times - key_t[idx]) / (key_t[idx + 1] - key_t[idx]), 0, 1)
        signal = key_v[idx] + (key_v[idx + 1] - key_v[idx]) * (0.5 - 0.5 * np.cos(np.pi * u))
        signal = np.where(times < start, 0.0, signal)

        # Pelvis: bobs once per step (walking: highest at mid-stance; running, bob < 0:
        # lowest at mid-stance), sways and twists with the legs; the torso counter-rotates.
        effort = np.clip(speed_env + (0.5 if speed < 0.2 else 0.0) * up * down, 0, 1)
        phase = 2 * np.pi * (times - lands[0] - 0.5 * stance) / tau
        tr.root[:, 1] = self.height - gait.crouch * effort - gait.bob * effort * (
            0.5 - 0.5 * np.cos(phase))
        tr.pelvis[:, 2] = -0.09 * self.style.amplitude * signal * (speed > 0.5)
        tr.pelvis[:, 1] = 0.03 * signal * effort
        tr.spine[:, 2] = 0.07 * signal * (speed > 0.5)
        tr.spine[:, 0] = self.style.lean + gait.lean * effort
        tr.pelvis[:, 0] = 0.5 * gait.lean * effort
        # The pelvis shifts over the stance foot a quarter step after it lands.
        over_stance = np.interp(times - 0.25 * tau, times, signal)
        tr.root += _rot2(np.array([1.0, 0.0, 0.0]), heading) * (
            gait.sway * effort * over_stance)[:, None]
        # The head looks a little ahead into a turn.
        ahead = np.interp(times + 0.3, times, heading) - heading
        tr.head[:, 1] = np.clip(0.6 * ahead, -0.5, 0.5)

        # Arms swing opposite to the legs.
        for side in (LEFT, RIGHT):
            sign = -1.0 if side == LEFT else 1.0
            flex = 0.05 + gait.arm_swing * sign * signal
            elbow = (gait.elbow - self.style.arm_elbow) * effort + 0.15 * np.maximum(
                sign * signal, 0) * gait.arm_swing
            tr.wrist[side], tr.elbow_pole[side] = self.rest_arm(side, n, flex, elbow)
        self._layer(tr, upper)
        return self._commit(tr)

    def jump(self, *, forward: float = 0.0, height: float = 0.25, reps: int = 1,
             ) -> tuple[int, int]:
        """Countermovement jumps of `height` m, each `forward` m long: crouch with the arms
        back, push off onto the toes swinging the arms up, fly, land and absorb."""
        crouch_t, push_t, land_t = 0.45, 0.15, 0.45
        flight_t = flight_time(height)
        one = crouch_t + push_t + flight_t + land_t
        n = int(np.ceil((0.2 + reps * one + 0.2) * FPS)) + 1
        times = np.arange(n) / FPS
        tr = self._stand_tracks(n)
        depth = 0.2 + 0.15 * (height - 0.15)
        takeoff_y = self.height + 0.06
        y = np.full(n, self.height)
        arm_flex = np.full(n, 0.05)
        lean = np.zeros(n)
        toe_roll = np.zeros(n)
        travel = np.zeros((n, 3))
        hop = _rot2(np.array([0.0, 0.0, forward]), self.heading)
        t0 = 0.2
        for rep in range(reps):
            a, b = t0 + crouch_t, t0 + crouch_t + push_t
            c, d = b + flight_t, b + flight_t + land_t
            crouch = (times >= t0) & (times < a)
            s = smoothstep((times[crouch] - t0) / crouch_t)
            y[crouch] = self.height - depth * s
            arm_flex[crouch] = 0.05 - 0.9 * s
            lean[crouch] = 0.45 * s
            push = (times >= a) & (times < b)
            s = smoothstep((times[push] - a) / push_t)
            y[push] = self.height - depth + (takeoff_y - self.height + depth) * s
            arm_flex[push] = -0.85 + 2.4 * s
            lean[push] = 0.45 * (1 - s)
            toe_roll[push] = s
            fly = (times >= b) & (times < c)
            tf = times[fly] - b
            y[fly] = takeoff_y + ballistic_rise(tf, flight_t)
            arm_flex[fly] = 1.55 - 0.8 * tf / flight_t
            toe_roll[fly] = 1.0
            travel[fly] = rep * hop + np.outer(minimum_jerk(tf / flight_t), hop)
            travel[times >= c] = (rep + 1) * hop
            land = (times >= c) & (times <= d + 0.05)
            s = np.clip((times[land] - c) / land_t, 0, 1)
            y[land] = takeoff_y - (takeoff_y - self.height) * smoothstep(s * 3) - np.sin(
                np.pi * s) * 0.75 * depth
            arm_flex[land] = 0.75 * (1 - smoothstep(s)) + 0.05
            lean[land] = 0.35 * np.sin(np.pi * s)
            toe_roll[land] = 1 - smoothstep(s * 4)
            t0 = d
        tr.root[:, 1] = y
        tr.root[:, [0, 2]] += travel[:, [0, 2]]
        airborne = y - takeoff_y
        for side in (LEFT, RIGHT):
            # Feet ride with the body in flight (their heels already up from the push-off).
            tr.ankle[side] += travel
            tr.ankle[side, :, 1] += np.where(airborne > 0, airborne, 0.0) * (toe_roll >= 1)
            tr.foot_pitch[side] = FLAT_PITCH + 0.6 * toe_roll
            self._raise_heel(tr, side, FLAT_PITCH)
            tr.wrist[side], tr.elbow_pole[side] = self.rest_arm(side, n, arm_flex, 0.3)
        tr.spine[:, 0] = self.style.lean + lean
        tr.pelvis[:, 0] = 0.3 * lean
        return self._commit(tr)

    @staticmethod
    def _raise_heel(tr: PoseTracks, side: int, base_pitch: np.ndarray | float) -> None:
        """Rotate a foot about its toe from `base_pitch` to its tracked pitch (in place): the
        toe joint stays where it was and the ankle rises."""
        tr.ankle[side] += (foot_vector(tr.foot_yaw[side], base_pitch)
                           - foot_vector(tr.foot_yaw[side], tr.foot_pitch[side]))

    def hop(self, side: int, *, reps: int = 2) -> tuple[int, int]:
        """`reps` hops in place on the `side` foot; the other foot is held up behind with the
        knee bent, riding with the pelvis. (In place: a slow sideways drift of a foot in the
        air would count as a sliding contact under the HumanML3D contact rule.)"""
        lift_t, dip_t, land_t, settle_t = 0.45, 0.22, 0.15, 0.45
        flight_t = flight_time(0.11)
        n = int(np.ceil((lift_t + reps * (dip_t + flight_t + 0.05) + settle_t + 0.3) * FPS)) + 1
        times = np.arange(n) / FPS
        tr = self._stand_tracks(n)
        other = 1 - side
        # Weight over the stance foot, released at the end.
        shift = smoothstep(times / lift_t) * smoothstep((times[-1] - times) / settle_t)
        base_xz = self.root_xz + np.outer(0.8 * shift, self.feet[side][[0, 2]] - self.root_xz)
        y = np.full(n, self.height) - 0.02 * shift
        roll = np.zeros(n)
        rise = np.zeros(n)
        t0 = lift_t
        for _ in range(reps):
            a, b = t0 + dip_t, t0 + dip_t + flight_t
            dip = (times >= t0) & (times < a)
            s = (times[dip] - t0) / dip_t
            y[dip] += -0.07 * np.sin(np.pi * s) + 0.04 * smoothstep(s)
            roll[dip] = smoothstep(s)
            fly = (times >= a) & (times < b)
            tf = times[fly] - a
            rise[fly] = ballistic_rise(tf, flight_t)
            y[fly] += 0.04 + rise[fly]
            roll[fly] = 1.0
            land = (times >= b) & (times < b + land_t)
            s = (times[land] - b) / land_t
            y[land] += 0.04 * (1 - smoothstep(s)) - 0.05 * np.sin(np.pi * s)
            roll[land] = 1 - smoothstep(s)
            t0 = b + 0.05
        tr.root[:, 1] = y
        tr.root[:, [0, 2]] = base_xz
        tr.ankle[side, :, 1] += rise
        tr.foot_pitch[side] = FLAT_PITCH + 0.35 * roll
        self._raise_heel(tr, side, FLAT_PITCH)
        held = smoothstep(times / lift_t) * smoothstep((times[-1] - 0.15 - times) / settle_t)
        outward = self.style.half_width * (1 if other == LEFT else -1)
        lifted = tr.root + _rot2(np.array([outward, -0.52, -0.25]), tr.heading)
        tr.ankle[other] = self.feet[other] * (1 - held[:, None]) + lifted * held[:, None]
        tr.foot_pitch[other] = FLAT_PITCH + 0.5 * held
        tr.pelvis[:, 1] = 0.06 * shift * (1 if side == RIGHT else -1)
        for s_ in (LEFT, RIGHT):
            tr.wrist[s_], tr.elbow_pole[s_] = arm_pose(
                s_, 0.2 * held, self.style.arm_abduct + 0.35 * held,
                self.style.arm_elbow + 0.5 * held)
        return self._commit(tr)

    def kick(self, side: int, *, reps: int = 1, height: float = 0.7) -> tuple[int, int]:
        """Front kicks with the `side` leg: shift weight, chamber the knee, snap, recoil."""
        shift_t, chamber_t, snap_t, recoil_t, down_t = 0.35, 0.25, 0.12, 0.2, 0.35
        one = chamber_t + snap_t + recoil_t
        n = int(np.ceil((shift_t + reps * one + down_t + 0.3) * FPS)) + 1
        times = np.arange(n) / FPS
        tr = self._stand_tracks(n)
        support = 1 - side
        shift = smoothstep(times / shift_t) * smoothstep((times[-1] - times) / (down_t + 0.1))
        target_xz = self.root_xz + (self.feet[support][[0, 2]] - self.root_xz) * 0.75
        tr.root[:, [0, 2]] = self.root_xz + np.outer(shift, target_xz - self.root_xz)
        hip_y = self.height
        outward = 0.1 * (1 if side == LEFT else -1)
        rest = self.feet[side].copy()
        chamber = np.array([outward, hip_y - 0.55, 0.3])
        extended = np.array([outward, max(0.3, height - 0.05), 0.72])
        keys_t = [shift_t]
        keys = [None]
        for _ in range(reps):
            keys_t += [keys_t[-1] + chamber_t, keys_t[-1] + chamber_t + snap_t,
                       keys_t[-1] + one]
            keys += ["chamber", "extended", "chamber"]
        keys_t.append(keys_t[-1] + down_t)
        keys.append(None)
        local = {"chamber": chamber, "extended": extended}
        lean = np.zeros(n)
        for i, t in enumerate(times):
            k = np.searchsorted(keys_t, t) - 1
            if k < 0 or k >= len(keys) - 1:
                continue
            s = minimum_jerk((t - keys_t[k]) / (keys_t[k + 1] - keys_t[k]))
            root = np.array([tr.root[i, 0], 0.0, tr.root[i, 2]])
            ends = [rest if key is None else root + _rot2(local[key], self.heading)
                    for key in (keys[k], keys[k + 1])]
            tr.ankle[side, i] = ends[0] * (1 - s) + ends[1] * s
            w0 = {None: 0.0, "chamber": 0.5, "extended": 1.0}
            lean[i] = w0[keys[k]] * (1 - s) + w0[keys[k + 1]] * s
        tr.foot_pitch[side] = FLAT_PITCH + 0.3 * np.clip(lean * 2, 0, 1)
        tr.spine[:, 0] = self.style.lean - 0.2 * lean
        tr.pelvis[:, 0] = -0.1 * lean
        tr.pelvis[:, 1] = 0.05 * shift * (1 if support == RIGHT else -1)
        tr.root[:, 1] = self.height - 0.03 * shift
        for s_ in (LEFT, RIGHT):
            tr.wrist[s_], tr.elbow_pole[s_] = arm_pose(
                s_, 0.3 * shift, self.style.arm_abduct + 0.45 * shift,
                self.style.arm_elbow + 0.9 * shift)
        return self._commit(tr)

    def lower(self, kind: str, *, reps: int = 1, depth: float = 0.5,
              hold: float = 0.6) -> tuple[int, int]:
        """Planted-feet actions that move the pelvis and torso: squat, sit, bow, pick up."""
        down_t = {"squat": 0.75, "sit": 1.1, "bow": 0.8, "pick_up": 1.0, "stretch": 0.9}[kind]
        one = 2 * down_t + hold
        n = int(np.ceil((0.2 + reps * one + 0.3) * FPS)) + 1
        times = np.arange(n) / FPS
        tr = self._stand_tracks(n)
        amount = np.zeros(n)
        t0 = 0.2
        for _ in range(reps):
            s_down = (times - t0) / down_t
            s_up = (times - t0 - down_t - hold) / down_t
            amount = np.maximum(amount, np.where(times < t0 + down_t + hold, smoothstep(s_down),
                                                 1 - smoothstep(s_up)) * (times >= t0))
            t0 += one
        bw = _rot2(np.array([0.0, 0.0, -1.0]), self.heading)
        drop = back = pitch = head = 0.0
        arm = np.full(n, 0.05)
        elbow = np.zeros(n)
        abduct = np.full(n, self.style.arm_abduct)
        if kind == "squat":
            drop, back, pitch = depth * (self.height - 0.4), 0.12 * depth, 0.55 * depth
            arm = 0.05 + 1.45 * amount
            elbow = 0.1 * amount
        elif kind == "sit":
            drop, back = self.height - 0.55 - 0.05 * depth, 0.3
            # lean forward while moving between standing and sitting, upright once seated
            transit = np.sin(np.pi * amount)
            tr.spine[:, 0] += 0.6 * transit + 0.05
            tr.pelvis[:, 0] = 0.35 * transit
            arm = 0.05 + 0.5 * amount + 0.5 * transit
            elbow = 0.9 * amount
        elif kind == "bow":
            pitch = depth
            back = 0.08 * depth
            head = 0.35 * depth
            arm = 0.05 + 0.9 * depth * amount
        elif kind == "pick_up":
            # Deep enough for the hands (hanging from a pitched torso) to reach the floor.
            drop, back, pitch, head = 0.42, 0.12, 1.25, 0.4
            arm = 0.05 + 1.35 * amount
        elif kind == "stretch":
            # Arms overhead, then a lean to one side and the other while up there.
            arm = 0.05 + 2.85 * amount
            abduct = self.style.arm_abduct + 0.3 * amount
            elbow = -self.style.arm_elbow * amount
            tr.spine[:, 0] -= 0.12 * amount
            held = np.clip((times - 0.2 - down_t) / max(hold, 1e-3), 0, 1)
            tr.spine[:, 1] += 0.3 * np.sin(2 * np.pi * held) * amount
            head = -0.25
        tr.root[:, 1] -= drop * amount
        tr.root[:, [0, 2]] += np.outer(back * amount, bw[[0, 2]])
        tr.spine[:, 0] += pitch * amount * 0.75
        tr.pelvis[:, 0] += pitch * amount * 0.25
        tr.head[:, 0] = head * amount
        for side in (LEFT, RIGHT):
            tr.wrist[side], tr.elbow_pole[side] = arm_pose(
                side, arm, abduct, self.style.arm_elbow + elbow)
        return self._commit(tr)

    def kneel(self, side: int, *, hold: float = 1.0) -> tuple[int, int]:
        """Step back with the `side` foot and go down on that knee, then get back up."""
        step_t, down_t = 0.6, 0.8
        n = int(np.ceil((0.2 + 2 * (step_t + down_t) + hold + 0.3) * FPS)) + 1
        times = np.arange(n) / FPS
        tr = self._stand_tracks(n)
        back = _rot2(np.array([0.0, 0.0, -1.0]), self.heading)
        plant0 = self.feet[side].copy()
        plant1 = plant0 + back * 0.5
        a, b = 0.2, 0.2 + step_t
        c = b + down_t
        d = c + hold
        e = d + down_t
        f = e + step_t
        plants = [Plant(plant0, self.foot_yaw[side], lift=a),
                  Plant(plant1, self.foot_yaw[side], land=b, lift=e),
                  Plant(plant0.copy(), self.foot_yaw[side], land=f)]
        ankle, pitch, yaw = foot_track(plants, times, SwingShape(lift=0.08, roll=False))
        down = np.clip(smoothstep((times - b) / down_t) - smoothstep((times - d) / down_t), 0, 1)
        # Kneeling: the heel rises over the toes as the knee nears the floor.
        pitch = pitch + 0.9 * down
        tr.ankle[side], tr.foot_pitch[side], tr.foot_yaw[side] = ankle, pitch, yaw
        self._raise_heel(tr, side, pitch - 0.9 * down)
        tr.root[:, 1] = self.height - (self.height - 0.47) * down
        tr.root[:, [0, 2]] += np.outer(0.22 * (smoothstep((times - a) / (c - a))
                                               - smoothstep((times - d) / (f - d))), back[[0, 2]])
        tr.spine[:, 0] += 0.15 * np.sin(np.pi * np.clip((times - a) / (c - a), 0, 1))
        for s_ in (LEFT, RIGHT):
            tr.wrist[s_], tr.elbow_pole[s_] = self.rest_arm(s_, n, 0.05 + 0.5 * down, 0.6 * down)
        return self._commit(tr)

    # -- upper body layers -----------------------------------------------------------------

    def _layer(self, tr: PoseTracks, upper: dict | None) -> None:
        if upper is not None:
            apply_upper(tr, upper, self.style)

    # -- output ----------------------------------------------------------------------------

    def finish(self) -> tuple[np.ndarray, PoseTracks]:
        """All parts -> joints (T, 22, 3) after smoothing joins and adding body noise."""
        parts = self.parts
        tracks = PoseTracks(**{name: np.concatenate([getattr(p, name) for p in parts],
                                                    axis=1 if name in ("ankle", "foot_pitch",
                                                                       "foot_yaw", "wrist",
                                                                       "elbow_pole") else 0)
                               for name in PoseTracks.__dataclass_fields__})
        n = tracks.num_frames
        noise = self.style.noise
        for name, scale, sigma in (("spine", 0.025, 8), ("head", 0.05, 6), ("pelvis", 0.01, 8)):
            arr = getattr(tracks, name)
            drift = gaussian_filter1d(self.rng.normal(size=arr.shape), sigma, axis=0)
            arr += drift / max(1e-6, np.abs(drift).std()) * scale * noise
        drift = gaussian_filter1d(self.rng.normal(size=tracks.wrist.shape), 7, axis=1)
        tracks.wrist += drift / max(1e-6, drift.std()) * 0.012 * noise
        for name in ("spine", "head", "pelvis"):
            setattr(tracks, name, gaussian_filter1d(getattr(tracks, name), 1.0, axis=0))
        tracks.wrist = gaussian_filter1d(tracks.wrist, 1.0, axis=1)
        tracks.elbow_pole = gaussian_filter1d(tracks.elbow_pole, 1.0, axis=1)
        fit_pelvis_height(tracks)
        joints, _ = pose_joints(tracks)
        assert joints.shape == (n, 22, 3)
        return joints, tracks


# -- upper-body actions, layered onto any segment -------------------------------------------

UPPER_ACTIONS = ("wave", "raise_arms", "clap", "punch", "throw")


def _guard(side: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A boxer's guard: fist in front of the chin, elbow down."""
    return arm_pose(side, np.full(n, 0.6), np.full(n, 0.25), np.full(n, 2.2), -0.5)


def apply_upper(tr: PoseTracks, upper: dict, style: Style) -> None:
    """Overwrite the arms (and twist the torso) of `tr` with an upper-body action (in place).

    `upper`: {"action": one of UPPER_ACTIONS, "side": "left" | "right" | "both", "reps": int}.
    The action eases in and out over 0.4 s and fills the segment's duration.
    """
    n = tr.num_frames
    action, side, reps = upper["action"], upper.get("side", "both"), int(upper.get("reps", 2))
    sides = (LEFT, RIGHT) if side == "both" else (SIDES.index(side),)
    ramp = min(8, n // 3)
    env = envelope(n, ramp)
    core = np.clip((np.arange(n) - ramp) / max(1, n - 2 * ramp), 0, 1)
    for s in sides:
        if action == "wave":
            osc = np.sin(2 * np.pi * reps * core)
            flex = 0.5 * env
            abduct = style.arm_abduct + 1.2 * env
            elbow = style.arm_elbow + (1.6 - style.arm_elbow) * env
            twist = (1.2 + 0.4 * osc) * env
            wrist, pole = arm_pose(s, flex, abduct, elbow, twist)
        elif action == "raise_arms":
            up = np.clip(2.2 * np.sin(np.pi * core), 0, 1) * env
            wrist, pole = arm_pose(s, 0.05 + 2.85 * up, style.arm_abduct + 0.1 * up,
                                   style.arm_elbow * (1 - up) + 0.05)
        elif action == "clap":
            # Hands meet at the midline in front of the chest, `reps` times.
            gap = 0.03 + 0.25 * (0.5 - 0.5 * np.cos(2 * np.pi * reps * core))
            toward_middle = -1.0 if s == LEFT else 1.0
            clap = np.stack([toward_middle * (SHOULDER_HALF_WIDTH - gap / 2),
                             np.full(n, -0.2), np.full(n, 0.34)], -1)
            rest, rest_pole = arm_pose(s, np.full(n, 0.05), np.full(n, style.arm_abduct),
                                       np.full(n, style.arm_elbow))
            wrist = rest * (1 - env[:, None]) + clap * env[:, None]
            pole = rest_pole * (1 - env[:, None]) + np.array(
                [-0.8 * toward_middle, -1.0, -0.6]) * env[:, None]
        elif action == "punch":
            guard, _ = _guard(s, n)
            strike = np.array([-0.16 if s == LEFT else 0.16, -0.02, 0.58])
            # |sin| has one lobe per repetition (a clipped sin would give ceil(reps / 2)).
            hits = np.abs(np.sin(np.pi * reps * core)) ** 6
            rest, rest_pole = arm_pose(s, np.full(n, 0.05), np.full(n, style.arm_abduct),
                                       np.full(n, style.arm_elbow))
            pose = guard * (1 - hits[:, None]) + strike * hits[:, None]
            wrist = rest * (1 - env[:, None]) + pose * env[:, None]
            pole = rest_pole * (1 - env[:, None]) + np.array(
                [0.3 if s == LEFT else -0.3, -1.0, -0.4]) * env[:, None]
            tr.spine[:, 2] += (-0.3 if s == LEFT else 0.3) * hits * env
        elif action == "throw":
            windup = smoothstep(core / 0.45) * (1 - smoothstep((core - 0.45) / 0.2))
            follow = smoothstep((core - 0.45) / 0.25) * env
            flex = 0.3 * windup + 1.3 * follow * (1 - 0.5 * smoothstep((core - 0.7) / 0.3))
            abduct = style.arm_abduct + 1.4 * windup + 0.2 * follow
            elbow = style.arm_elbow + 1.6 * windup + 0.2 * follow
            twist = 1.4 * windup
            wrist, pole = arm_pose(s, flex * env, abduct, elbow, twist)
            turn = (0.45 * windup - 0.5 * follow) * (1 if s == RIGHT else -1)
            tr.spine[:, 2] += turn * env
            tr.spine[:, 0] += 0.2 * follow
        else:
            raise ValueError(f"unknown upper-body action {action!r}; known: {UPPER_ACTIONS}")
        tr.wrist[s] = wrist
        tr.elbow_pole[s] = pole
    if action == "punch" and len(sides) == 1:
        # The other fist keeps its guard up.
        other = 1 - sides[0]
        guard, guard_pole = _guard(other, n)
        tr.wrist[other] = tr.wrist[other] * (1 - env[:, None]) + guard * env[:, None]
        tr.elbow_pole[other] = tr.elbow_pole[other] * (1 - env[:, None]) + guard_pole * env[
            :, None]
