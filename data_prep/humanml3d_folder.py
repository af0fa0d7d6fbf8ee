"""Shared steps of the mocap converters: resampling, windowing, captions CSV, and writing a
HumanML3D-layout folder.

The folder written by `write_humanml3d_folder` is what the official HumanML3D scripts produce:

    OUT/new_joints/NAME.npy       (T-1, 22, 3) float32 joints recovered from the features, the
                                  canonical motion (uniform skeleton, on the floor, frame 0 at
                                  the origin facing +Z), as the official `new_joints` are
    OUT/new_joint_vecs/NAME.npy   (T-1, 263) float32 `features_from_joints` of the clip
    OUT/texts/NAME.txt            `caption#word/POS ...#start#end` lines
    OUT/train.txt val.txt test.txt  clip names, one a line (every window and mirror of one
                                  source clip lands in the same split, so none leaks)
    OUT/Mean.npy Std.npy          (263,) statistics of the train split (of all clips when the
                                  train split is empty), group-averaged std as HumanML3D
    OUT/conversion.json           per clip: source file, time span, frames, fps and conversion
                                  notes; `skipped`: [{file, reason}] of every clip left out;
                                  `caption_problems`: [{caption, reason}] of every caption row
                                  that was not used

The folder is built in a temporary sibling and renamed into place when complete
(`mogeflow.configs.atomic_folder`): a failed run leaves no half-written folder, and an existing
non-empty folder is replaced only with ``overwrite`` (``--overwrite``). No clip whose joints or
features hold NaN/inf is written: it is skipped, warned about, and listed in `skipped`; the
statistics come from the clips written.

The converters' command lines share `add_output_arguments` and `finish_conversion`: exit
status 0 when every clip converted, `EXIT_SKIPPED` (3) under ``--strict`` when some were skipped
(nothing is written then), `EXIT_NONE_CONVERTED` (1) when none converted.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from data_prep.captions import caption_line, mirror_caption
from mogeflow.configs import atomic_folder
from mogeflow.data.statistics import feature_statistics
from mogeflow.motion.features import features_from_joints, joints_from_features, mirror_joints
from mogeflow.motion.skeleton import get_skeleton

TARGET_FPS = 20.0
MAX_SECONDS = 9.8  # HumanML3D clips are at most 196 frames at 20 fps
SPLITS = ("train", "val", "test")
MIN_BONE_M = 1e-3
EXIT_NONE_CONVERTED = 1
EXIT_SKIPPED = 3


@dataclass(frozen=True)
class CaptionSpan:
    """A caption for a source clip; start = end = 0 means the whole clip (seconds).

    `origin` says where it was read ("captions.csv, row 3"), for the problem report.
    """

    text: str
    start: float = 0.0
    end: float = 0.0
    origin: str = field(default="", compare=False)

    @property
    def whole_clip(self) -> bool:
        return self.start == 0.0 and self.end == 0.0


@dataclass
class ConvertedClip:
    """One clip ready to be written: 20-fps HumanML3D joints plus captions.

    Attributes:
        name: clip name (file stem in the output folder).
        joints: (T, 22, 3) metres, Y up, `TARGET_FPS`.
        captions: captions relative to this clip's own start.
        source: the file it came from; all clips of one source share a split.
        meta: conversion notes written to conversion.json (span, fps, unit, ...).
    """

    name: str
    joints: np.ndarray
    captions: list[CaptionSpan]
    source: str
    meta: dict = field(default_factory=dict)


def resample(joints: np.ndarray, source_fps: float, target_fps: float = TARGET_FPS) -> np.ndarray:
    """(T, J, 3) at `source_fps` -> (T', J, 3) at `target_fps` by linear interpolation in time.

    Frames are sampled at t = k / target_fps for every t within the clip's duration
    (T - 1) / source_fps; when the rates divide evenly this is plain decimation.
    """
    joints = np.asarray(joints, dtype=np.float64)
    if not (math.isfinite(source_fps) and source_fps > 0):
        raise ValueError(f"source fps must be positive, got {source_fps}")
    if joints.ndim != 3 or joints.shape[-1] != 3 or len(joints) < 1:
        raise ValueError(f"joints must be (T >= 1, J, 3), got {joints.shape}")
    duration = (len(joints) - 1) / source_fps
    # The small tolerance keeps the last frame when the duration is a whole number of steps.
    times = np.arange(0.0, duration + 1e-9, 1.0 / target_fps)
    position = np.minimum(times * source_fps, len(joints) - 1)
    lower = np.floor(position).astype(np.int64)
    upper = np.minimum(lower + 1, len(joints) - 1)
    weight = (position - lower)[:, None, None]
    return joints[lower] * (1 - weight) + joints[upper] * weight


def window_spans(num_frames: int, fps: float = TARGET_FPS,
                 max_seconds: float = MAX_SECONDS) -> list[tuple[int, int]]:
    """Split `num_frames` into the fewest equal windows of at most `max_seconds`.

    Returns:
        (start, stop) frame ranges covering every frame, lengths differing by at most one
        (no short leftover window).
    """
    max_frames = int(math.floor(max_seconds * fps + 1e-9))
    if max_frames < 2:
        raise ValueError(f"windows of {max_seconds} s at {fps} fps hold fewer than 2 frames")
    count = max(1, math.ceil(num_frames / max_frames))
    edges = np.linspace(0, num_frames, count + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def captions_for_window(captions: list[CaptionSpan], start_s: float, stop_s: float
                        ) -> list[CaptionSpan]:
    """The captions of a source clip that apply to its window [start_s, stop_s), re-timed.

    A whole-clip caption applies to every window; a span caption is kept where it overlaps
    the window, clipped to it, and becomes whole-window when it covers the window.
    """
    out = []
    for c in captions:
        if c.whole_clip:
            out.append(c)
            continue
        a, b = max(c.start, start_s), min(c.end, stop_s)
        if b <= a:
            continue
        if a <= start_s + 1e-6 and b >= stop_s - 1e-6:
            out.append(CaptionSpan(c.text))
        else:
            out.append(CaptionSpan(c.text, round(a - start_s, 3), round(b - start_s, 3)))
    return out


def windowed_clips(name: str, joints: np.ndarray, captions: list[CaptionSpan], source: str,
                   meta: dict, max_seconds: float = MAX_SECONDS) -> list[ConvertedClip]:
    """Cut a 20-fps clip into windows of at most `max_seconds` (names NAME_00, NAME_01, ...
    when there is more than one)."""
    spans = window_spans(len(joints), TARGET_FPS, max_seconds)
    clips = []
    for i, (a, b) in enumerate(spans):
        start_s, stop_s = a / TARGET_FPS, b / TARGET_FPS
        clip_name = name if len(spans) == 1 else f"{name}_{i:02d}"
        clips.append(ConvertedClip(
            name=clip_name, joints=joints[a:b],
            captions=captions_for_window(captions, start_s, stop_s), source=source,
            meta={**meta, "window_seconds": [round(start_s, 3), round(stop_s, 3)]}))
    return clips


def read_captions_csv(path: str | Path) -> dict[str, list[CaptionSpan]]:
    """Read a captions CSV: header ``name,caption`` plus optional ``start,end`` columns.

    ``name`` is the source file's stem (e.g. ``01_01`` for ``01_01.bvh``); one row per caption,
    several rows per name allowed; start/end in seconds of the source clip (empty or both 0 for
    the whole clip).

    Raises:
        ValueError: a missing column, an empty caption, a caption with '#', or bad times,
            naming the row.
    """
    path = Path(path)
    out: dict[str, list[CaptionSpan]] = {}
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        columns = set(reader.fieldnames or [])
        if not {"name", "caption"} <= columns:
            raise ValueError(f"{path}: a captions CSV needs the columns 'name' and 'caption' "
                             f"(optional 'start', 'end'); found {sorted(columns)}")
        for row_number, row in enumerate(reader, start=2):
            name, text = (row["name"] or "").strip(), " ".join((row["caption"] or "").split())
            if not name or not text:
                raise ValueError(f"{path}, row {row_number}: empty name or caption")
            if "#" in text:
                raise ValueError(f"{path}, row {row_number}: caption contains '#', the field "
                                 "separator of HumanML3D texts")
            try:
                start = float(row.get("start") or 0.0)
                end = float(row.get("end") or 0.0)
            except ValueError:
                raise ValueError(f"{path}, row {row_number}: start/end must be seconds, got "
                                 f"{row.get('start')!r}, {row.get('end')!r}") from None
            if not (start == end == 0.0) and not (0.0 <= start < end):
                raise ValueError(f"{path}, row {row_number}: need 0 <= start < end (or both 0 "
                                 f"for the whole clip), got {start}, {end}")
            out.setdefault(name, []).append(
                CaptionSpan(text, start, end, origin=f"{path}, row {row_number}"))
    return out


def caption_problems(captions: dict[str, list[CaptionSpan]] | None,
                     frames: dict[str, int], fps: float = TARGET_FPS) -> list[dict]:
    """Caption rows that no converted clip uses, each warned about and returned as a record.

    Args:
        captions: source-file stem -> its captions (`read_captions_csv`).
        frames: source-file stem -> frames of that converted clip at `fps`.

    Returns:
        [{"caption": where it was read, "reason": why}] for every row that names no converted
        file, and every span that starts at or after the end of its clip.
    """
    problems = []
    for name, spans in (captions or {}).items():
        for c in spans:
            where = c.origin or f"caption of {name!r}"
            if name not in frames:
                reason = (f"names {name!r}, which is no converted file (no such input file, "
                          "or the file was skipped)")
            elif not c.whole_clip and c.start * fps >= frames[name]:
                reason = (f"span {c.start:g}..{c.end:g} s lies outside clip {name!r} "
                          f"({frames[name]} frames = {frames[name] / fps:.2f} s)")
            else:
                continue
            problems.append({"caption": where, "reason": reason})
    if problems:
        warnings.warn(f"{len(problems)} caption rows are not used:\n" + "\n".join(
            f"{p['caption']}: {p['reason']}" for p in problems), stacklevel=2)
    return problems


@dataclass
class FolderConversion:
    """What a converter made of an input folder, before writing.

    Attributes:
        clips: the clips that converted.
        skipped: [{"file", "reason"}] of the input files that did not.
        caption_problems: [{"caption", "reason"}] of captions no clip uses.
    """

    clips: list[ConvertedClip]
    skipped: list[dict] = field(default_factory=list)
    caption_problems: list[dict] = field(default_factory=list)


def skip_record(path: str | Path, err: Exception) -> dict:
    """{"file", "reason"} for an input file that failed to convert."""
    reason = str(err)
    # Errors of the readers already start with the path; keep the reason free of it.
    prefix = f"{path}"
    if reason.startswith(prefix):
        reason = reason[len(prefix):].lstrip(":, ")
    return {"file": str(path), "reason": reason}


def warn_skipped(skipped: list[dict], total: int, what: str) -> None:
    """One warning listing every skipped file and why (nothing when none was skipped)."""
    if skipped:
        warnings.warn(f"skipped {len(skipped)} of {total} {what}:\n" + "\n".join(
            f"{s['file']}: {s['reason']}" for s in skipped), stacklevel=3)


def split_of(source: str, seed: int = 0, fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
             ) -> str:
    """Deterministic train/val/test assignment of a source clip from a hash of its name."""
    digest = hashlib.sha256(f"{seed}:{source}".encode()).digest()
    u = int.from_bytes(digest[:8], "big") / 2.0**64
    cumulative = np.cumsum(fractions) / sum(fractions)
    return SPLITS[int(np.searchsorted(cumulative, u, side="right"))]


def checked_features(joints: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    """((T-1, 263) features, (T-1, 22, 3) recovered joints) of a clip, all finite.

    Raises:
        ValueError: fewer than 2 frames, NaN/inf joints, a bone shorter than 1 mm in most
            frames (a degenerate skeleton: its features would be NaN or meaningless), or
            features that come out NaN/inf; the message names the frames or the bone.
    """
    joints = np.asarray(joints, dtype=np.float64)
    if len(joints) < 2:
        raise ValueError(f"clip {name!r} has {len(joints)} frames; features need at least 2")
    bad = np.unique(np.nonzero(~np.isfinite(joints))[0])
    if len(bad):
        raise ValueError(f"clip {name!r}: joints are NaN/inf in {len(bad)} frames "
                         f"(first {bad[:5].tolist()})")
    skeleton = get_skeleton("humanml3d")
    lengths = np.median(skeleton.bone_lengths_of(joints), axis=0)
    short = np.nonzero(~(lengths >= MIN_BONE_M))[0]
    if len(short):
        child = int(short[0]) + 1
        bone = f"{skeleton.joint_names[skeleton.parents[child]]} -> {skeleton.joint_names[child]}"
        raise ValueError(f"clip {name!r}: the skeleton is degenerate, bone {bone} has zero "
                         f"length ({lengths[short[0]]:.2g} m in most frames); check the joint "
                         "mapping or joint order")
    # features_from_joints refuses NaN/inf in what it computes, naming the clip and frames
    features = features_from_joints(joints, clip=name)
    recovered = joints_from_features(features, clip=name).astype(np.float32)
    return features.astype(np.float32), recovered


@dataclass
class WrittenFolder:
    """What `write_humanml3d_folder` wrote.

    Attributes:
        path: the output folder.
        clips: names of the clips written (mirrors included).
        skipped: [{"file", "reason"}] of every clip left out, by the converter or the writer.
        caption_problems: [{"caption", "reason"}] of captions no clip uses.
    """

    path: Path
    clips: list[str]
    skipped: list[dict]
    caption_problems: list[dict]

    def summary(self) -> str:
        line = f"converted {len(self.clips)} clips into {self.path}, skipped {len(self.skipped)}"
        if self.skipped:
            line += " (listed in conversion.json)"
        if self.caption_problems:
            line += f"; {len(self.caption_problems)} caption rows unused (conversion.json)"
        return line


class NothingConvertedError(ValueError):
    """No clip could be converted or written; the message lists why each was skipped."""


class SkippedClipsError(ValueError):
    """Some clips were skipped and the caller asked for all or nothing (``--strict``)."""

    def __init__(self, message: str, skipped: list[dict]):
        super().__init__(message)
        self.skipped = skipped


def write_humanml3d_folder(clips: list[ConvertedClip], out_dir: str | Path, *,
                           split: str = "auto", seed: int = 0, mirror: bool = False,
                           overwrite: bool = False, strict: bool = False,
                           skipped: list[dict] | None = None,
                           caption_problems: list[dict] | None = None) -> WrittenFolder:
    """Write clips as a HumanML3D-layout folder (see the module docstring), atomically.

    Args:
        clips: converted clips at 20 fps.
        out_dir: output folder; it must not exist or be empty unless `overwrite`, which
            replaces it as a whole once the new one is complete.
        split: "auto" (80/10/10 by a hash of each source file, `seed`), or "train", "val",
            "test" to put every clip in that split.
        mirror: also write the left/right mirror of every clip as ``M<NAME>`` with left and
            right swapped in its captions, as HumanML3D does.
        strict: write nothing when any clip is skipped (here or by the converter).
        skipped, caption_problems: the converter's records, kept in conversion.json.

    Returns:
        What was written (`WrittenFolder`).

    Raises:
        FileExistsError: `out_dir` is not empty and `overwrite` is False.
        SkippedClipsError: `strict` and some clips were skipped; nothing was written.
        NothingConvertedError: no clip could be written (the message lists why each was
            skipped); nothing was written.

    Warns:
        UserWarning: clips skipped by the writer (too short, NaN/inf joints or features),
            each named with why; clips without captions (no texts file is written for them;
            loaders skip such clips).
    """
    if split not in ("auto",) + SPLITS:
        raise ValueError(f"split must be 'auto', 'train', 'val' or 'test', got {split!r}")
    skipped = list(skipped or [])
    if not clips:
        raise NothingConvertedError("no clips to write" + "".join(
            f"\n{s['file']}: {s['reason']}" for s in skipped))
    names = [c.name for c in clips]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ValueError(f"clip names must be unique, repeated: {duplicates}")
    caption_problems = list(caption_problems or [])
    with atomic_folder(out_dir, overwrite) as out:
        written = _write_clips(clips, out, split, seed, mirror, skipped, caption_problems,
                               strict)
    return WrittenFolder(Path(out_dir), written, skipped, caption_problems)


def _write_clips(clips: list[ConvertedClip], out: Path, split: str, seed: int, mirror: bool,
                 skipped: list[dict], caption_problems: list[dict], strict: bool) -> list[str]:
    """Write the folder's files into `out`; returns the names written and appends the clips
    it skips to `skipped`."""
    for sub in ("new_joints", "new_joint_vecs", "texts"):
        (out / sub).mkdir()
    members: dict[str, list[str]] = {s: [] for s in SPLITS}
    train_features, all_features, records = [], [], {}
    uncaptioned, failed = [], []
    for clip in tqdm(clips, desc="writing clips", unit="clip", leave=False):
        which = split if split != "auto" else split_of(clip.source, seed)
        variants = [(clip.name, clip.joints, [c.text for c in clip.captions])]
        if mirror and len(clip.joints):
            variants.append((f"M{clip.name}", mirror_joints(clip.joints),
                             [mirror_caption(c.text) for c in clip.captions]))
        for name, joints, texts in variants:
            try:
                features, recovered = checked_features(joints, name)
            except ValueError as err:
                failed.append({"file": clip.source, "clip": name, "reason": str(err)})
                continue
            np.save(out / "new_joint_vecs" / f"{name}.npy", features)
            np.save(out / "new_joints" / f"{name}.npy", recovered)
            if texts:
                lines = [caption_line(t, c.start, c.end) for t, c in
                         zip(texts, clip.captions, strict=True)]
                (out / "texts" / f"{name}.txt").write_text("\n".join(lines) + "\n")
            else:
                uncaptioned.append(name)
            members[which].append(name)
            all_features.append(features)
            if which == "train":
                train_features.append(features)
            records[name] = {"source": clip.source, "split": which, "frames": len(features),
                             "mirrored": name != clip.name, **clip.meta}
    warn_skipped(failed, sum(2 if mirror else 1 for _ in clips), "clips")
    skipped += failed
    if not all_features:
        raise NothingConvertedError("no clip could be written:" + "".join(
            f"\n{s['file']}: {s['reason']}" for s in skipped))
    if strict and skipped:
        raise SkippedClipsError(f"--strict: {len(skipped)} clips were skipped, so nothing was "
                                "written:" + "".join(f"\n{s['file']}: {s['reason']}"
                                                     for s in skipped), skipped)
    if uncaptioned:
        warnings.warn(f"{len(uncaptioned)} clips have no caption, so no texts/NAME.txt was "
                      f"written for them and loaders will skip them: {uncaptioned}",
                      stacklevel=3)
    for s in SPLITS:
        (out / f"{s}.txt").write_text("".join(f"{n}\n" for n in members[s]))
    mean, std = feature_statistics(np.concatenate(train_features or all_features))
    np.save(out / "Mean.npy", mean)
    np.save(out / "Std.npy", std)
    stats_from = "train" if train_features else "all clips (the train split is empty)"
    (out / "conversion.json").write_text(json.dumps(
        {"fps": TARGET_FPS, "statistics_from": stats_from, "clips": records,
         "skipped": skipped, "caption_problems": caption_problems}, indent=1))
    return list(records)


def add_output_arguments(parser: argparse.ArgumentParser) -> None:
    """The output options every converter's command line shares."""
    parser.add_argument("--split", default="auto", choices=["auto", "train", "val", "test"],
                        help="auto: 80/10/10 by a hash of each source file")
    parser.add_argument("--mirror", action="store_true", help="also write M-prefixed mirrors")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace OUT_DIR as a whole if it exists and is not empty")
    parser.add_argument("--strict", action="store_true",
                        help=f"write nothing and exit {EXIT_SKIPPED} when any clip is skipped")


def finish_conversion(conversion: FolderConversion, args: argparse.Namespace) -> int:
    """Write a converter's result as the command line asked; print the summary line.

    Returns:
        The exit status: 0 all converted, `EXIT_SKIPPED` some skipped under --strict (nothing
        written), `EXIT_NONE_CONVERTED` none converted (nothing written).
    """
    try:
        written = write_humanml3d_folder(
            conversion.clips, args.out_dir, split=args.split, mirror=args.mirror,
            overwrite=args.overwrite, strict=args.strict, skipped=conversion.skipped,
            caption_problems=conversion.caption_problems)
    except SkippedClipsError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_SKIPPED
    except NothingConvertedError as err:
        print(f"error: converted 0 clips, skipped {len(conversion.skipped)}: {err}",
              file=sys.stderr)
        return EXIT_NONE_CONVERTED
    print(written.summary())
    return 0
