"""Clip programs: which actions a clip performs, with which parameters, and the motion itself.

`sample_program(rng)` draws 1-3 segments (some with an upper-body action layered on), and
`synthesize(program, seed)` performs them with a `ClipBuilder`, returning joints (T, 22, 3)
and the ground-truth segments with their frame spans. `mirror_segments` swaps sides, so the
mirrored copy's attributes describe the mirrored motion.

Ground truth per segment (`attributes/NAME.json`): {"action", "params", "start", "end"} plus
"upper" (a layered action with its params) and "measured" (what the motion really did):

    walk, jog, run       speed (slowly|normally|quickly), steps (not counting the closing
                         step that brings the feet together); measured speed_mps, cruise
                         (frames at full speed), distance_m, meters
    walk_backward        speed, steps (measured as for walk)
    side_step            speed, direction (left|right), steps
    turn                 side (left|right), angle (45|90|135|180 degrees); measured
                         turned_deg (positive = left, counterclockwise from above)
    walk_circle          direction (clockwise|counterclockwise), fraction (0.5|1.0);
                         measured speed_mps, radius, turned_deg
    spin                 side (measured turned_deg);   march: steps;   stand: seconds
    jump                 reps (1-3), height (m);   jump_forward: reps, distance (m)
    hop, kick, punch     side, reps;   kneel, throw: side;   squat, clap: reps
    bow                  reps, deep;   wave: side (left|right|both), reps;
    raise_arms           side (left|right|both);   sit_stand, stretch, pick_up: none
"""

from __future__ import annotations

import copy

import numpy as np

from data_prep.builtin.motions import FPS, SIDES, SPEEDS, ClipBuilder, Style

LOCOMOTION = ("walk", "jog", "run", "walk_backward", "side_step", "turn", "walk_circle", "spin",
              "march")
IN_PLACE = ("stand", "jump", "jump_forward", "hop", "squat", "sit_stand", "kneel", "bow",
            "kick", "stretch", "pick_up")
UPPER = ("wave", "raise_arms", "clap", "punch", "throw")
ACTIONS = LOCOMOTION + IN_PLACE + UPPER
# Segments an upper-body action may be layered onto, and the actions that may be layered.
LAYER_BASES = ("walk", "walk_backward", "side_step", "walk_circle", "stand", "march")
LAYERS = ("wave", "raise_arms", "clap", "punch")

# Joint frames T of a clip: 2 s .. 9.8 s at 20 fps, i.e. 40..196 feature frames (T-1).
MIN_FRAMES, MAX_FRAMES = 41, 197
ACTION_WEIGHTS = {a: 1.0 for a in ACTIONS} | {"walk": 2.5, "run": 1.5, "jog": 1.2, "turn": 1.5,
                                               "stand": 0.6}


def _side(rng) -> str:
    return SIDES[int(rng.integers(2))]


def _speed(rng) -> str:
    return ("slowly", "normally", "quickly")[int(rng.integers(3))]


def sample_params(action: str, rng: np.random.Generator) -> dict:
    """Ground-truth parameters of one segment."""
    if action in ("walk", "jog", "run"):
        speed = _speed(rng)
        lo, hi = {"walk": (3, 8), "jog": (6, 12), "run": (8, 14)}[action]
        return {"speed": speed, "steps": int(rng.integers(lo, hi + 1))}
    if action == "walk_backward":
        return {"speed": _speed(rng), "steps": int(rng.integers(2, 7))}
    if action == "side_step":
        return {"speed": _speed(rng), "direction": _side(rng), "steps": int(rng.integers(2, 5))}
    if action == "turn":
        return {"side": _side(rng), "angle": int(rng.choice([45, 90, 135, 180]))}
    if action == "walk_circle":
        return {"direction": ("clockwise", "counterclockwise")[int(rng.integers(2))],
                "fraction": float(rng.choice([0.5, 1.0]))}
    if action in ("spin", "kneel", "throw"):
        return {"side": _side(rng)}
    if action == "march":
        return {"steps": int(rng.integers(4, 9))}
    if action == "stand":
        return {"seconds": round(float(rng.uniform(1.0, 2.5)), 2)}
    if action == "jump":
        return {"reps": int(rng.integers(1, 4)), "height": round(float(rng.uniform(0.15, 0.3)),
                                                                 3)}
    if action == "jump_forward":
        return {"reps": int(rng.integers(1, 3)), "distance": round(float(rng.uniform(0.4, 1.0)),
                                                                   2)}
    if action in ("hop", "punch", "kick"):
        hi = {"hop": 4, "punch": 3, "kick": 2}[action]
        return {"side": _side(rng), "reps": int(rng.integers(1 if action != "hop" else 2,
                                                             hi + 1))}
    if action == "squat":
        return {"reps": int(rng.integers(1, 4))}
    if action == "bow":
        return {"reps": int(rng.integers(1, 3)), "deep": bool(rng.integers(2))}
    if action == "wave":
        return {"side": ("left", "right", "both")[int(rng.integers(3))],
                "reps": int(rng.integers(2, 5))}
    if action == "raise_arms":
        return {"side": ("both", "both", "left", "right")[int(rng.integers(4))]}
    if action == "clap":
        return {"reps": int(rng.integers(2, 6))}
    if action in ("sit_stand", "stretch", "pick_up"):
        return {}
    raise KeyError(f"unknown action {action!r}")


def sample_program(rng: np.random.Generator) -> list[dict]:
    """1-3 segments [{"action", "params", "upper"?}] for one clip."""
    names = list(ACTION_WEIGHTS)
    weights = np.array([ACTION_WEIGHTS[a] for a in names])
    count = int(rng.choice([1, 2, 3], p=[0.45, 0.35, 0.2]))
    program = []
    for _ in range(count):
        action = names[int(rng.choice(len(names), p=weights / weights.sum()))]
        while program and action == program[-1]["action"]:
            action = names[int(rng.choice(len(names), p=weights / weights.sum()))]
        segment = {"action": action, "params": sample_params(action, rng)}
        if action in LAYER_BASES and rng.random() < 0.3:
            layer = LAYERS[int(rng.integers(len(LAYERS)))]
            segment["upper"] = {"action": layer, "params": sample_params(layer, rng)}
        program.append(segment)
    return program


def _upper_arg(upper: dict | None) -> dict | None:
    if upper is None:
        return None
    p = upper["params"]
    return {"action": upper["action"], "side": p.get("side", "both"), "reps": p.get("reps", 2)}


def _perform(builder: ClipBuilder, seg: dict, rng: np.random.Generator) -> dict:
    """Run one segment; returns measured extras for the attributes (e.g. distance)."""
    a, p = seg["action"], seg["params"]
    upper = _upper_arg(seg.get("upper"))
    extra: dict = {}
    start_xz = builder.root_xz.copy()
    start_heading = builder.heading
    if a in ("walk", "jog", "run", "walk_backward", "side_step"):
        (lo, hi), step_time = SPEEDS[a][p["speed"]]
        speed = float(rng.uniform(lo, hi))
        direction = {"walk_backward": np.pi, "side_step": np.pi / 2 if p.get(
            "direction") == "left" else -np.pi / 2}.get(a, 0.0)
        step_time *= float(rng.uniform(0.95, 1.05))
        builder.locomote(a, speed=speed, step_time=step_time, steps=p["steps"],
                         direction=direction, upper=upper)
        extra["speed_mps"] = round(speed, 3)
        if builder.cruise:
            extra["cruise"] = list(builder.cruise)
    elif a == "turn":
        angle = np.radians(p["angle"]) * (1 if p["side"] == "left" else -1)
        steps = max(2, int(np.ceil(abs(angle) / 0.75)))
        builder.locomote("turn", speed=0.0, step_time=0.55, steps=steps, turn=angle,
                         upper=upper)
    elif a == "spin":
        angle = 2 * np.pi * (1 if p["side"] == "left" else -1)
        builder.locomote("spin", speed=0.0, step_time=0.3, steps=8, turn=angle)
    elif a == "walk_circle":
        speed = float(rng.uniform(0.9, 1.2))
        radius = float(rng.uniform(0.9, 1.3))
        turn = 2 * np.pi * p["fraction"] * (1 if p["direction"] == "counterclockwise" else -1)
        step_time = 0.55
        # At most 12 steps, so that the circle fits a clip with room to spare.
        steps = min(12, max(3, int(round(abs(turn) * radius / (speed * step_time)))))
        builder.locomote("walk", speed=speed, step_time=step_time, steps=steps, turn=turn,
                         upper=upper)
        path = builder.parts[-1].root[:, [0, 2]]
        walked = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
        extra |= {"speed_mps": round(speed, 3), "radius": round(walked / abs(turn), 2)}
    elif a == "march":
        builder.locomote("march", speed=0.0, step_time=0.55, steps=p["steps"], upper=upper)
    elif a == "stand":
        builder.stand(p["seconds"], upper=upper)
    elif a == "jump":
        builder.jump(height=p["height"], reps=p["reps"])
    elif a == "jump_forward":
        builder.jump(forward=p["distance"], height=0.2, reps=p["reps"])
    elif a == "hop":
        builder.hop(SIDES.index(p["side"]), reps=p["reps"])
    elif a == "kick":
        builder.kick(SIDES.index(p["side"]), reps=p["reps"], height=float(rng.uniform(0.6, 0.9)))
    elif a == "kneel":
        builder.kneel(SIDES.index(p["side"]), hold=float(rng.uniform(0.6, 1.4)))
    elif a in ("squat", "sit_stand", "bow", "pick_up", "stretch"):
        kind = {"sit_stand": "sit"}.get(a, a)
        depth = {"bow": 0.9 if p.get("deep") else 0.45, "squat": float(rng.uniform(0.6, 1.0))
                 }.get(a, 0.5)
        hold = float(rng.uniform(1.2, 1.8) if a == "stretch" else rng.uniform(0.4, 1.0))
        builder.lower(kind, reps=p.get("reps", 1), depth=depth, hold=hold)
    elif a in UPPER:
        reps = p.get("reps", 2)
        duration = {"wave": 0.9 + 0.45 * reps, "clap": 0.8 + 0.4 * reps, "punch": 0.8 + 0.55 * reps,
                    "raise_arms": 2.2, "throw": 1.8}[a]
        builder.stand(duration * float(rng.uniform(0.9, 1.1)),
                      upper={"action": a, "side": p.get("side", "both"), "reps": reps})
    else:
        raise KeyError(f"unknown action {a!r}")
    if a in ("walk", "jog", "run", "walk_backward", "side_step", "jump_forward"):
        distance = float(np.linalg.norm(builder.root_xz - start_xz))
        extra |= {"distance_m": round(distance, 3), "meters": int(round(distance))}
    if a in ("turn", "spin", "walk_circle"):
        # Positive is to the left (counterclockwise seen from above).
        extra["turned_deg"] = round(float(np.degrees(builder.heading - start_heading)), 1)
    return extra


def synthesize(program: list[dict], seed: int) -> tuple[np.ndarray, list[dict]]:
    """Perform a program: joints (T, 22, 3) and segments with `start`/`end` frame spans.

    Segments that would push the clip past 9.8 s are dropped from the end; a first segment
    that alone is too long is cut (marked `truncated`); a clip shorter than 2 s is padded
    by standing.
    """
    rng = np.random.default_rng(seed)
    style = Style.sample(rng)
    builder = ClipBuilder(rng, style, heading=float(rng.uniform(-np.pi, np.pi)))
    builder.stand(float(rng.uniform(0.2, 0.5)))
    done = []
    for seg in program:
        before = builder.state()
        start = builder.frames
        extra = _perform(builder, seg, rng)
        if builder.frames > MAX_FRAMES - 4 and done:
            builder.restore(before)
            break
        done.append(copy.deepcopy(seg) | {"start": start, "end": builder.frames} | (
            {"measured": extra} if extra else {}))
    if builder.frames > MAX_FRAMES - 4:
        # Only a single over-long first segment gets here; its ground truth says so.
        builder.parts[-1] = _trim(builder.parts[-1], builder.frames - (MAX_FRAMES - 4))
        done[-1]["end"] = builder.frames
        done[-1]["truncated"] = True
    tail = max(0.2, (MIN_FRAMES + 2 - builder.frames) / FPS) if builder.frames < MAX_FRAMES - 8 \
        else 0.0
    if tail:
        builder.stand(tail)
    joints, _ = builder.finish()
    return joints, done


def _trim(part, cut: int):
    from dataclasses import fields
    for f in fields(part):
        arr = getattr(part, f.name)
        axis = 1 if arr.ndim >= 2 and arr.shape[0] == 2 and f.name in (
            "ankle", "foot_pitch", "foot_yaw", "wrist", "elbow_pole") else 0
        setattr(part, f.name, arr[:, :-cut] if axis == 1 else arr[:-cut])
    return part


def mirror_segments(segments: list[dict]) -> list[dict]:
    """Left/right swapped ground truth (sides, directions, turn senses)."""
    swap = {"left": "right", "right": "left", "clockwise": "counterclockwise",
            "counterclockwise": "clockwise"}

    def flip(params: dict) -> dict:
        return {k: swap.get(v, v) if isinstance(v, str) else v for k, v in params.items()}

    out = []
    for seg in segments:
        seg = copy.deepcopy(seg)
        seg["params"] = flip(seg["params"])
        if seg.get("upper"):
            seg["upper"]["params"] = flip(seg["upper"]["params"])
        out.append(seg)
    return out

