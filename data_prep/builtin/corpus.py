"""Write the built-in corpus as a HumanML3D-layout folder.

    OUT/new_joints/NAME.npy       (T-1, 22, 3) float32, joints recovered from the features
    OUT/new_joint_vecs/NAME.npy   (T-1, 263) float32, `features_from_joints` of the clip
    OUT/texts/NAME.txt            three captions, `caption#word/POS ...#0.0#0.0`
    OUT/attributes/NAME.json      ground truth: each segment's action, parameters, frame span
    OUT/train.txt val.txt test.txt, Mean.npy, Std.npy (train only), real.txt, manifest.json

Clip NAME (six digits) has a left/right mirrored copy MNAME in the same split, as HumanML3D
does. Real motion-capture fixture clips (`real_*`) join the test split only.
"""

from __future__ import annotations

import json
import os
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from tqdm import tqdm

from data_prep.builtin.phrases import clip_captions
from data_prep.builtin.program import (
    MAX_FRAMES,
    MIN_FRAMES,
    mirror_segments,
    sample_program,
    synthesize,
)
from mogeflow.motion import HUMANML3D, features_from_joints, joints_from_features, mirror_joints

GENERATOR_VERSION = "2"
SIZES = {"tiny": 150, "small": 1500, "full": 6000}  # base clips; mirrors double the count
SPLIT_SHARES = (0.80, 0.05, 0.15)
# Feature groups whose std is shared across the group's dims, as HumanML3D's statistics do
# (root angular velocity, root linear velocity, root height, ric, rotations, velocities,
# foot contacts).
STD_GROUPS = ((0, 1), (1, 3), (3, 4), (4, 67), (67, 193), (193, 259), (259, 263))


def _clip_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def _caption_lines(segments: list[dict], seed: int) -> list[str]:
    captions = clip_captions(segments, np.random.default_rng(seed))
    return [f"{text}#{tags}#0.0#0.0" for text, tags in captions]


def _attributes(name: str, segments: list[dict], frames: int, mirror_of: str | None) -> dict:
    spans = []
    for seg in segments:
        seg = dict(seg)
        seg["start"], seg["end"] = int(min(seg["start"], frames)), int(min(seg["end"], frames))
        spans.append(seg)
    out = {"name": name, "fps": HUMANML3D.fps, "num_frames": frames, "segments": spans}
    if mirror_of is not None:
        out["mirror_of"] = mirror_of
    return out


def make_clip(index: int, seed: int) -> list[dict]:
    """One base clip and its mirror: [{name, features, joints, captions, attributes}] x 2."""
    clip_seed = _clip_seed(seed, index)
    rng = np.random.default_rng(clip_seed)
    program = sample_program(rng)
    joints, segments = synthesize(program, clip_seed)
    caption_seed = clip_seed ^ 0x5EED
    name = f"{index:06d}"
    out = []
    for mirrored in (False, True):
        source = mirror_joints(joints) if mirrored else joints
        segs = mirror_segments(segments) if mirrored else segments
        features = features_from_joints(source)
        recovered = joints_from_features(features).astype(np.float32)
        clip_name = f"M{name}" if mirrored else name
        out.append({"name": clip_name, "features": features, "joints": recovered,
                    "captions": _caption_lines(segs, caption_seed),
                    "attributes": _attributes(clip_name, segs, len(features),
                                              name if mirrored else None)})
    return out


def _make_clip_star(args: tuple[int, int]) -> list[dict]:
    return make_clip(*args)


def _write_clip(out: Path, clip: dict) -> None:
    np.save(out / "new_joint_vecs" / f"{clip['name']}.npy", clip["features"])
    np.save(out / "new_joints" / f"{clip['name']}.npy", clip["joints"])
    (out / "texts" / f"{clip['name']}.txt").write_text("\n".join(clip["captions"]) + "\n")
    (out / "attributes" / f"{clip['name']}.json").write_text(json.dumps(clip["attributes"],
                                                                        indent=1))


def feature_statistics(features: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Mean (D,) and HumanML3D-style group-shared Std (D,) over all frames of the clips."""
    stacked = np.concatenate(features, axis=0).astype(np.float64)
    mean = stacked.mean(0)
    std = stacked.std(0)
    for a, b in STD_GROUPS:
        std[a:b] = std[a:b].mean()
    return mean.astype(np.float32), np.maximum(std, 1e-6).astype(np.float32)


def _default_fixtures() -> Path:
    env = os.environ.get("MOGEFLOW_FIXTURES")
    return Path(env) if env else Path(__file__).resolve().parents[3] / "shared" / "fixtures"


def real_clips(fixtures_dir: Path) -> tuple[list[dict], str | None]:
    """The real fixture clips as corpus clips (windows of at most 9.8 s), or why there are none.

    Uses `data_prep.mocap.real_fixture_clips`; returns ([], reason) when it or the fixtures
    are unavailable. Clips shorter than 2 s are skipped with a warning naming them.
    """
    if not Path(fixtures_dir).is_dir():
        return [], f"fixtures folder {fixtures_dir} not found (set MOGEFLOW_FIXTURES)"
    try:
        from data_prep.mocap import real_fixture_clips
    except ImportError as err:
        return [], f"data_prep.mocap.real_fixture_clips is not available ({err})"
    clips, skipped = [], []
    for real in real_fixture_clips(fixtures_dir):
        joints = np.asarray(real.joints, dtype=np.float64)
        windows = max(1, int(np.ceil(len(joints) / MAX_FRAMES)))
        for w in range(windows):
            part = joints[w * MAX_FRAMES:(w + 1) * MAX_FRAMES]
            name = f"real_{real.name}" + (f"_{w}" if windows > 1 else "")
            if len(part) < MIN_FRAMES:
                skipped.append(f"{name} ({len(part)} frames)")
                continue
            features = features_from_joints(part)
            lines = [_real_caption_line(c) for c in real.captions[:3]]
            clips.append({"name": name, "features": features,
                          "joints": joints_from_features(features).astype(np.float32),
                          "captions": lines,
                          "attributes": {"name": name, "fps": HUMANML3D.fps,
                                         "num_frames": len(features), "real": True,
                                         "source": real.source, "segments": [{
                                             "action": real.action, "params": {},
                                             "start": 0, "end": len(features)}]}})
    if skipped:
        warnings.warn(f"real subset: skipped {len(skipped)} window(s) shorter than "
                      f"{MIN_FRAMES} frames (2 s): {', '.join(skipped)}", stacklevel=2)
    return clips, None


def _real_caption_line(text: str) -> str:
    from data_prep.captions import caption_line
    return caption_line(text)


def build_corpus(out_dir: str | Path, size: str = "tiny", seed: int = 0,
                 include_real: bool = True, workers: int | None = None,
                 fixtures_dir: str | Path | None = None) -> Path:
    """Generate the built-in corpus into `out_dir` (created; must be empty if it exists).

    Args:
        size: "tiny" (~300 clips), "small" (~3,000) or "full" (~12,000), mirrors included.
        seed: everything is a deterministic function of (size, seed).
        include_real: add the real fixture clips to the test split (a warning, and
            `manifest.json` says why, when they are unavailable).
        workers: processes for generation (default: up to 2 of the CPU cores).
        fixtures_dir: where the real fixtures are (default ../shared/fixtures or
            $MOGEFLOW_FIXTURES).
    """
    if size not in SIZES:
        raise ValueError(f"unknown corpus size {size!r}; choose one of {sorted(SIZES)}")
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out} is not empty; pass a new or empty folder to build_corpus")
    for sub in ("new_joints", "new_joint_vecs", "texts", "attributes"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    count = SIZES[size]
    order = np.random.default_rng(seed).permutation(count)
    cut1, cut2 = int(round(SPLIT_SHARES[0] * count)), int(round(sum(SPLIT_SHARES[:2]) * count))
    split_of = {int(i): ("train" if r < cut1 else "val" if r < cut2 else "test")
                for r, i in enumerate(order)}
    splits: dict[str, list[str]] = {"train": [], "val": [], "test": []}
    train_features: list[np.ndarray] = []
    frames = 0
    workers = workers or max(1, min(2, os.cpu_count() or 1))
    jobs = [(i, seed) for i in range(count)]
    progress = tqdm(total=count, desc=f"built-in corpus ({size})", unit="clip")
    with ProcessPoolExecutor(workers) if workers > 1 else _Inline() as pool:
        for i, pair in enumerate(pool.map(_make_clip_star, jobs, chunksize=8)):
            for clip in pair:
                _write_clip(out, clip)
                splits[split_of[i]].append(clip["name"])
                frames += len(clip["features"])
                if split_of[i] == "train":
                    train_features.append(clip["features"])
            progress.update()
    progress.close()

    real_names: list[str] = []
    real_note = None
    if include_real:
        fixtures = Path(fixtures_dir) if fixtures_dir is not None else _default_fixtures()
        clips, real_note = real_clips(fixtures)
        if real_note:
            warnings.warn(f"built-in corpus without its real subset: {real_note}", stacklevel=2)
        for clip in clips:
            _write_clip(out, clip)
            real_names.append(clip["name"])
            splits["test"].append(clip["name"])
            frames += len(clip["features"])
    mean, std = feature_statistics(train_features)
    np.save(out / "Mean.npy", mean)
    np.save(out / "Std.npy", std)
    for name, names in splits.items():
        (out / f"{name}.txt").write_text("".join(f"{n}\n" for n in names))
    (out / "real.txt").write_text("".join(f"{n}\n" for n in real_names))
    manifest = {
        "generator": "data_prep.builtin", "version": GENERATOR_VERSION, "size": size,
        "seed": seed, "fps": HUMANML3D.fps, "skeleton": HUMANML3D.name,
        "counts": {"clips": sum(len(v) for v in splits.values()), "synthetic": 2 * count,
                   "real": len(real_names), "frames": frames,
                   **{k: len(v) for k, v in splits.items()}},
        "real_subset": "included" if include_real and not real_note else (
            real_note or "not requested"),
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return out


class _Inline:
    """A one-process stand-in for ProcessPoolExecutor (workers=1)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    @staticmethod
    def map(fn, items, chunksize=1):
        return map(fn, items)
