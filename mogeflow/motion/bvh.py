"""BVH motion files of any rig: `read_bvh` reads one, `save_bvh` writes a `BVH` value.

Reading keeps the file as it is: joint names, parents, offsets, the channels of every joint in
their declared order (any rotation order, rotation and position channels mixed), end sites,
the frame time and the (T, C) channel values. `BVH.global_positions()` runs forward
kinematics with the BVH conventions:

- rotation channels compose intrinsically in the listed order, in degrees
  ("Zrotation Xrotation Yrotation" is R = Rz @ Rx @ Ry, `euler_to_quat(..., "zxy")`);
- a joint's position in its parent frame is its OFFSET, except that position channels, when
  a joint has them, replace the OFFSET component they name (the convention of Blender, bvhio
  and MotionBuilder exports, where every joint may carry six channels);
- a child hangs from its parent's rotated frame: p_c = p_p + R_p @ t_c, R_c = R_p @ L_c.

Malformed files raise `BVHError` with the line number and the problem. A file whose MOTION
section holds more frame lines than its ``Frames:`` header declares (a real defect of some
exporters) is read in full with a warning; fewer lines than declared is a truncated file.

Writing HumanML3D motions on the SMPL rig is `mogeflow.motion.smpl_bvh`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mogeflow.motion.rotations import axis_angle_to_quat, euler_to_quat, qmul, qrot


class BVHError(ValueError):
    """A BVH file (or a BVH value about to be written) that does not follow the format."""

    def __init__(self, message: str, path: str | Path | None = None, line: int | None = None):
        where = "" if path is None else f"{path}"
        if line is not None:
            where += f", line {line}" if where else f"line {line}"
        super().__init__(f"{where}: {message}" if where else message)
        self.path = path
        self.line = line


_CHANNEL_NAMES = {f"{axis}{kind}": f"{axis.lower()}{kind}"
                  for axis in "XYZ" for kind in ("position", "rotation")}


@dataclass
class BVH:
    """The content of a BVH file.

    Attributes:
        joint_names: (J,) joint names in file order (end sites excluded).
        parents: (J,) parent index per joint, -1 for the root.
        offsets: (J, 3) OFFSET of each joint in its parent's frame, file units.
        channels: per joint, its channel names normalised to lower case axis + kind,
            e.g. ("xposition", "yposition", "zposition", "zrotation", "yrotation", "xrotation").
        end_site_parents: (E,) joint index each End Site belongs to.
        end_site_offsets: (E, 3) End Site offsets in that joint's frame.
        frame_time: seconds per frame.
        motion: (T, C) channel values per frame, C = sum of the joints' channel counts,
            rotations in degrees.
    """

    joint_names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: list[tuple[str, ...]]
    end_site_parents: np.ndarray
    end_site_offsets: np.ndarray
    frame_time: float
    motion: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        self.parents = np.asarray(self.parents, dtype=np.int64)
        self.offsets = np.asarray(self.offsets, dtype=np.float64).reshape(-1, 3)
        self.end_site_parents = np.asarray(self.end_site_parents, dtype=np.int64).reshape(-1)
        self.end_site_offsets = np.asarray(self.end_site_offsets, dtype=np.float64).reshape(-1, 3)
        self.motion = np.asarray(self.motion, dtype=np.float64)
        self.channels = [tuple(c) for c in self.channels]
        j = len(self.joint_names)
        if self.parents.shape != (j,) or self.offsets.shape != (j, 3) or len(self.channels) != j:
            raise BVHError(f"{j} joint names but parents {self.parents.shape}, offsets "
                           f"{self.offsets.shape}, {len(self.channels)} channel lists")
        if self.parents[0] != -1 or np.any(self.parents[1:] < 0) or \
                np.any(self.parents[1:] >= np.arange(1, j)):
            raise BVHError("parents must list the root first (-1) and every parent before "
                           f"its children, got {self.parents.tolist()}")
        for name, chans in zip(self.joint_names, self.channels, strict=True):
            unknown = [c for c in chans if c not in _CHANNEL_NAMES.values()]
            if unknown or len(set(chans)) != len(chans):
                raise BVHError(f"joint {name!r} has invalid or repeated channels {chans}")
        width = sum(len(c) for c in self.channels)
        if self.motion.ndim != 2 or self.motion.shape[1] != width:
            raise BVHError(f"motion must be (frames, {width}) for these channels, "
                           f"got {self.motion.shape}")
        if not math.isfinite(self.frame_time) or self.frame_time <= 0:
            raise BVHError(f"frame time must be positive seconds, got {self.frame_time}")

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def num_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def joint_index(self, name: str) -> int:
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise KeyError(f"BVH has no joint {name!r}; joints: {self.joint_names}") from None

    def _channel_columns(self) -> list[dict[str, int]]:
        """Per joint, channel name -> column of `motion`."""
        columns, start = [], 0
        for chans in self.channels:
            columns.append({c: start + i for i, c in enumerate(chans)})
            start += len(chans)
        return columns

    def local_rotations(self) -> np.ndarray:
        """(T, J, 4) unit quaternions (w, x, y, z) of each joint relative to its parent."""
        t = self.num_frames
        quats = np.zeros((t, self.num_joints, 4))
        quats[..., 0] = 1.0
        for j, (chans, cols) in enumerate(zip(self.channels, self._channel_columns(), strict=True)):
            axes = [c[0] for c in chans if c.endswith("rotation")]
            if not axes:
                continue
            angles = np.radians(self.motion[:, [cols[f"{a}rotation"] for a in axes]])
            if sorted(axes) == ["x", "y", "z"]:
                quats[:, j] = euler_to_quat(angles, "".join(axes))
                continue
            # One or two rotation channels: compose them axis by axis.
            q = quats[:, j]
            for i, a in enumerate(axes):
                axis = np.zeros(3)
                axis["xyz".index(a)] = 1.0
                q = qmul(q, axis_angle_to_quat(angles[:, i:i + 1] * axis))
            quats[:, j] = q
        return quats

    def local_translations(self) -> np.ndarray:
        """(T, J, 3) position of each joint in its parent's frame (OFFSET or position channels)."""
        trans = np.broadcast_to(self.offsets, (self.num_frames, self.num_joints, 3)).copy()
        for j, cols in enumerate(self._channel_columns()):
            for i, axis in enumerate("xyz"):
                col = cols.get(f"{axis}position")
                if col is not None:
                    trans[:, j, i] = self.motion[:, col]
        return trans

    def global_transforms(self) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics: ((T, J, 4) world rotations, (T, J, 3) world positions)."""
        local_q = self.local_rotations()
        local_t = self.local_translations()
        world_q = np.empty_like(local_q)
        world_p = np.empty_like(local_t)
        for j, p in enumerate(self.parents):
            if p < 0:
                world_q[:, j] = local_q[:, j]
                world_p[:, j] = local_t[:, j]
            else:
                world_q[:, j] = qmul(world_q[:, p], local_q[:, j])
                world_p[:, j] = world_p[:, p] + qrot(world_q[:, p], local_t[:, j])
        return world_q, world_p

    def global_positions(self, include_end_sites: bool = False) -> np.ndarray:
        """(T, J, 3) world joint positions in file units, or (T, J + E, 3) with the end sites
        appended in file order when `include_end_sites`."""
        world_q, world_p = self.global_transforms()
        if not include_end_sites or len(self.end_site_parents) == 0:
            return world_p
        par = self.end_site_parents
        ends = world_p[:, par] + qrot(world_q[:, par], self.end_site_offsets[None])
        return np.concatenate([world_p, ends], axis=1)


# ----------------------------------------------------------------------------------- reading


class _Lines:
    """Non-empty lines of a file as (line number, tokens), with one token of look-ahead."""

    def __init__(self, text: str, path: str | Path):
        self.path = path
        self.items = [(n, line.split()) for n, line in enumerate(text.splitlines(), 1)
                      if line.strip()]
        self.pos = 0

    def error(self, message: str, line: int | None = None) -> BVHError:
        if line is None:
            line = self.items[self.pos][0] if self.pos < len(self.items) else \
                (self.items[-1][0] if self.items else 1)
        return BVHError(message, self.path, line)

    def next(self, expected: str) -> tuple[int, list[str]]:
        if self.pos >= len(self.items):
            raise self.error(f"file ends early: expected {expected}")
        item = self.items[self.pos]
        self.pos += 1
        return item


def _floats(tokens: list[str], count: int, what: str, lines: _Lines, line: int) -> list[float]:
    if len(tokens) != count:
        raise lines.error(f"{what} needs {count} numbers, got {len(tokens)}: {' '.join(tokens)}",
                          line)
    try:
        values = [float(t) for t in tokens]
    except ValueError:
        raise lines.error(f"{what} holds a non-numeric value: {' '.join(tokens)}", line) from None
    if not all(math.isfinite(v) for v in values):
        raise lines.error(f"{what} holds a non-finite value: {' '.join(tokens)}", line)
    return values


def _parse_joint(lines: _Lines, name: str, parent: int, out: dict) -> None:
    """Parse one ROOT/JOINT block after its name line, appending to `out`."""
    line, tokens = lines.next("'{'")
    if tokens != ["{"]:
        raise lines.error(f"expected '{{' to open joint {name!r}, got {' '.join(tokens)!r}", line)
    line, tokens = lines.next(f"OFFSET of joint {name!r}")
    if tokens[0].upper() != "OFFSET":
        raise lines.error(f"expected OFFSET for joint {name!r}, got {' '.join(tokens)!r}", line)
    offset = _floats(tokens[1:], 3, f"OFFSET of joint {name!r}", lines, line)
    line, tokens = lines.next(f"CHANNELS of joint {name!r}")
    if tokens[0].upper() != "CHANNELS" or len(tokens) < 2:
        raise lines.error(f"expected CHANNELS for joint {name!r}, got {' '.join(tokens)!r}", line)
    try:
        count = int(tokens[1])
    except ValueError:
        raise lines.error(f"channel count of joint {name!r} is not an integer: {tokens[1]!r}",
                          line) from None
    names = tokens[2:]
    if count != len(names):
        raise lines.error(f"joint {name!r} declares {count} channels but lists {len(names)}: "
                          f"{' '.join(names)}", line)
    chans = []
    for c in names:
        key = c[:1].upper() + c[1:].lower()
        if key not in _CHANNEL_NAMES:
            raise lines.error(f"joint {name!r} has unknown channel {c!r} (expected X/Y/Z "
                              "position or rotation)", line)
        chans.append(_CHANNEL_NAMES[key])
    if len(set(chans)) != len(chans):
        raise lines.error(f"joint {name!r} repeats a channel: {' '.join(names)}", line)
    index = len(out["names"])
    out["names"].append(name)
    out["parents"].append(parent)
    out["offsets"].append(offset)
    out["channels"].append(tuple(chans))
    while True:
        line, tokens = lines.next(f"'}}' closing joint {name!r}")
        keyword = tokens[0].upper()
        if keyword == "}":
            return
        if keyword == "JOINT":
            if len(tokens) < 2:
                raise lines.error("JOINT without a name", line)
            _parse_joint(lines, " ".join(tokens[1:]), index, out)
        elif keyword == "END":
            _parse_end_site(lines, index, out)
        else:
            raise lines.error(f"unexpected {' '.join(tokens)!r} inside joint {name!r} (expected "
                              "JOINT, End Site or '}')", line)


def _parse_end_site(lines: _Lines, parent: int, out: dict) -> None:
    """Parse an End Site block after its 'End Site' line, appending to `out`."""
    line, tokens = lines.next("'{' opening End Site")
    if tokens != ["{"]:
        raise lines.error(f"expected '{{' to open End Site, got {' '.join(tokens)!r}", line)
    line, tokens = lines.next("OFFSET of End Site")
    if tokens[0].upper() != "OFFSET":
        raise lines.error(f"expected OFFSET in End Site, got {' '.join(tokens)!r}", line)
    offset = _floats(tokens[1:], 3, "End Site OFFSET", lines, line)
    line, tokens = lines.next("'}' closing End Site")
    if tokens != ["}"]:
        raise lines.error(f"expected '}}' to close End Site, got {' '.join(tokens)!r}", line)
    out["end_parents"].append(parent)
    out["end_offsets"].append(offset)


def _header_value(lines: _Lines, label: str) -> tuple[int, str]:
    """The value after 'Frames:' or 'Frame Time:' (any spacing)."""
    line, tokens = lines.next(f"'{label}'")
    text = " ".join(tokens)
    if not text.lower().startswith(label.lower()):
        raise lines.error(f"expected '{label}', got {text!r}", line)
    value = text[len(label):].strip()
    if not value:
        raise lines.error(f"'{label}' has no value", line)
    return line, value


def _parse_motion(lines: _Lines, width: int, path: str | Path) -> tuple[float, np.ndarray]:
    line, tokens = lines.next("MOTION")
    if tokens[0].upper() != "MOTION":
        raise lines.error(f"expected MOTION after the hierarchy, got {' '.join(tokens)!r}", line)
    line, value = _header_value(lines, "Frames:")
    try:
        declared = int(value)
    except ValueError:
        raise lines.error(f"frame count is not an integer: {value!r}", line) from None
    if declared < 0:
        raise lines.error(f"frame count is negative: {declared}", line)
    line, value = _header_value(lines, "Frame Time:")
    try:
        frame_time = float(value)
    except ValueError:
        raise lines.error(f"frame time is not a number: {value!r}", line) from None
    if not math.isfinite(frame_time) or frame_time <= 0:
        raise lines.error(f"frame time must be positive, got {value!r}", line)
    rows = lines.items[lines.pos:]
    for n, toks in rows:
        if len(toks) != width:
            what = "truncated frame" if (n, toks) == rows[-1] and len(toks) < width else "frame"
            raise lines.error(f"{what} has {len(toks)} values, the hierarchy's channels need "
                              f"{width}", n)
    try:
        motion = np.array([t for _, toks in rows for t in toks], dtype=np.float64)
    except ValueError:
        for n, toks in rows:
            bad = next((t for t in toks if not _is_number(t)), None)
            if bad is not None:
                raise lines.error(f"frame holds a non-numeric value {bad!r}", n) from None
        raise
    motion = motion.reshape(len(rows), width)
    if not np.isfinite(motion).all():
        n = rows[int(np.nonzero(~np.isfinite(motion).all(axis=1))[0][0])][0]
        raise lines.error("frame holds a non-finite value (nan/inf)", n)
    if len(rows) < declared:
        last = rows[-1][0] if rows else line
        raise lines.error(f"truncated file: the header declares {declared} frames but the file "
                          f"ends after {len(rows)}", last)
    if len(rows) > declared:
        warnings.warn(f"{path}: the header declares {declared} frames but the file holds "
                      f"{len(rows)} frame lines; reading all {len(rows)}", stacklevel=3)
    return frame_time, motion


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def read_bvh(path: str | Path) -> BVH:
    """Read a BVH file of any rig.

    Args:
        path: the .bvh file.

    Returns:
        A `BVH` holding the hierarchy and (T, C) motion in file units and degrees.

    Raises:
        FileNotFoundError: no such file.
        BVHError: the file is malformed (message names the line and the problem): missing
            or misplaced keywords, a truncated hierarchy or motion section, a CHANNELS count
            that differs from the names listed, unknown channels, non-numeric values, frames
            with the wrong number of values, or fewer frames than the header declares.

    Warns:
        UserWarning: the file holds more frame lines than ``Frames:`` declares; all are read.
    """
    path = Path(path)
    lines = _Lines(path.read_text(encoding="utf-8", errors="replace"), path)
    line, tokens = lines.next("HIERARCHY")
    if tokens[0].upper() != "HIERARCHY":
        raise lines.error(f"a BVH file starts with HIERARCHY, got {' '.join(tokens)!r}", line)
    line, tokens = lines.next("ROOT")
    if tokens[0].upper() != "ROOT" or len(tokens) < 2:
        raise lines.error(f"expected 'ROOT name', got {' '.join(tokens)!r}", line)
    out = {"names": [], "parents": [], "offsets": [], "channels": [], "end_parents": [],
           "end_offsets": []}
    _parse_joint(lines, " ".join(tokens[1:]), -1, out)
    width = sum(len(c) for c in out["channels"])
    frame_time, motion = _parse_motion(lines, width, path)
    return BVH(joint_names=out["names"], parents=np.array(out["parents"]),
               offsets=np.array(out["offsets"]), channels=out["channels"],
               end_site_parents=np.array(out["end_parents"], dtype=np.int64),
               end_site_offsets=np.array(out["end_offsets"]).reshape(-1, 3),
               frame_time=frame_time, motion=motion)


# ----------------------------------------------------------------------------------- writing


def save_bvh(bvh: BVH, path: str | Path, precision: int = 6) -> Path:
    """Write a `BVH` value as a text file (tabs for indentation, `precision` decimals).

    The hierarchy is written depth-first and the motion columns in the same joint order, so a
    value whose joints are not in depth-first order reads back reordered but with the same
    motion.
    """
    children: list[list[int]] = [[] for _ in range(bvh.num_joints)]
    for j, p in enumerate(bvh.parents[1:], 1):
        children[p].append(j)
    ends: list[list[int]] = [[] for _ in range(bvh.num_joints)]
    for e, p in enumerate(bvh.end_site_parents):
        ends[p].append(e)
    out = ["HIERARCHY"]
    written: list[int] = []
    fmt = f"{{:.{precision}f}}"

    def vec(v) -> str:
        return " ".join(fmt.format(float(x)) for x in v)

    def emit(j: int, depth: int) -> None:
        tab = "\t" * depth
        written.append(j)
        keyword = "ROOT" if bvh.parents[j] < 0 else "JOINT"
        chans = " ".join(c[0].upper() + c[1:] for c in bvh.channels[j])
        out.extend([f"{tab}{keyword} {bvh.joint_names[j]}", f"{tab}{{",
                    f"{tab}\tOFFSET {vec(bvh.offsets[j])}",
                    f"{tab}\tCHANNELS {len(bvh.channels[j])} {chans}".rstrip()])
        for c in children[j]:
            emit(c, depth + 1)
        for e in ends[j]:
            out.extend([f"{tab}\tEnd Site", f"{tab}\t{{",
                        f"{tab}\t\tOFFSET {vec(bvh.end_site_offsets[e])}", f"{tab}\t}}"])
        out.append(f"{tab}}}")

    emit(0, 0)
    columns = bvh._channel_columns()
    motion = bvh.motion[:, [columns[j][c] for j in written for c in bvh.channels[j]]]
    out.extend(["MOTION", f"Frames: {bvh.num_frames}", f"Frame Time: {bvh.frame_time:.8f}"])
    out.extend(" ".join(fmt.format(x) for x in row) for row in motion.tolist())
    path = Path(path)
    path.write_text("\n".join(out) + "\n", encoding="utf-8")
    return path
