"""A HumanML3D-layout folder on disk (HumanML3D or KIT-ML) and reading one split of it.

    FOLDER/new_joint_vecs/NAME.npy   (T, D) features, D = 263 (HumanML3D) or 251 (KIT-ML)
    FOLDER/texts/NAME.txt            caption lines (see `mogeflow.data.captions`)
    FOLDER/train.txt, val.txt, ...   clip names, one a line
    FOLDER/Mean.npy, Std.npy         (D,) feature statistics
    FOLDER/real.txt                  optional: names of real-mocap clips (built-in corpus)
    FOLDER/attributes/NAME.json      optional: per-clip ground truth (built-in corpus)
    FOLDER/conversion.json           optional: what a `data_prep` converter wrote; opening the
                                     folder warns when the clip files disagree with it
"""

from __future__ import annotations

import json
import warnings
from functools import cached_property
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from mogeflow.data.captions import read_captions
from mogeflow.data.clip_table import CACHE_FORMAT, ClipTable
from mogeflow.data.problems import DataWarning, Skipped
from mogeflow.fingerprint import fingerprint_json
from mogeflow.motion.skeleton import SKELETONS, Skeleton, get_skeleton

FEATURES_DIR = "new_joint_vecs"
TEXTS_DIR = "texts"
CONVERSION_RECORD = "conversion.json"
STANDARD_SPLITS = ("train", "val", "test")


def skeleton_for_width(width: int, source: str) -> Skeleton:
    """The skeleton whose feature vector has `width` dims (263 HumanML3D, 251 KIT-ML)."""
    for skeleton in SKELETONS.values():
        if skeleton.feature_dim == width:
            return skeleton
    known = ", ".join(f"{s.feature_dim} ({s.name})" for s in SKELETONS.values())
    raise ValueError(f"{source} has {width} feature dims; known widths: {known}. "
                     "Pass skeleton= explicitly or fix the file.")


class DatasetFolder:
    """Validated paths and metadata of a HumanML3D-layout folder; reads splits on request."""

    def __init__(self, path: str | Path, skeleton: str | Skeleton | None = None):
        self.path = Path(path).expanduser().resolve()
        if not self.path.is_dir():
            raise FileNotFoundError(f"dataset folder {self.path} does not exist; pass a "
                                    "HumanML3D-layout folder or 'builtin'")
        for sub in (FEATURES_DIR, TEXTS_DIR):
            if not (self.path / sub).is_dir():
                raise FileNotFoundError(
                    f"{self.path} has no {sub}/ folder; a HumanML3D-layout dataset needs "
                    f"{FEATURES_DIR}/NAME.npy features and {TEXTS_DIR}/NAME.txt captions")
        if not self.available_splits:
            raise FileNotFoundError(f"{self.path} has no split file; write train.txt, val.txt "
                                    "and test.txt with one clip name a line")
        self.skeleton = get_skeleton(skeleton) if skeleton is not None else self._detect()
        mismatches = self.conversion_mismatches()
        if mismatches:
            warnings.warn(
                f"{self.path / CONVERSION_RECORD} disagrees with the folder's clip files in "
                f"{len(mismatches)} places (is this the output of several runs? Reconvert "
                "with --overwrite):\n" + "\n".join(f"  {m.item}: {m.reason}"
                                                     for m in mismatches),
                DataWarning, stacklevel=3)

    def _detect(self) -> Skeleton:
        mean = self.path / "Mean.npy"
        if mean.exists():
            return skeleton_for_width(np.load(mean, mmap_mode="r").shape[-1], str(mean))
        first = next(iter(sorted((self.path / FEATURES_DIR).glob("*.npy"))), None)
        if first is None:
            raise FileNotFoundError(f"{self.path / FEATURES_DIR} holds no .npy files")
        return skeleton_for_width(np.load(first, mmap_mode="r").shape[-1], str(first))

    def conversion_mismatches(self) -> list[Skipped]:
        """Where the feature files disagree with conversion.json's clip list and frame counts
        (empty when the folder has no conversion.json)."""
        path = self.path / CONVERSION_RECORD
        if not path.exists():
            return []
        try:
            clips = json.loads(path.read_text(encoding="utf-8"))["clips"]
            frames = {name: int(record["frames"]) for name, record in clips.items()}
        except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as err:
            return [Skipped(CONVERSION_RECORD, f"unreadable, no 'clips' with 'frames' ({err!r})")]
        on_disk = {p.stem for p in (self.path / FEATURES_DIR).glob("*.npy")}
        out = [Skipped(f"{FEATURES_DIR}/{n}.npy", f"listed in {CONVERSION_RECORD}, missing")
               for n in sorted(set(frames) - on_disk)]
        out += [Skipped(f"{FEATURES_DIR}/{n}.npy", f"not listed in {CONVERSION_RECORD}")
                for n in sorted(on_disk - set(frames))]
        for name in sorted(set(frames) & on_disk):
            try:
                length = np.load(self.path / FEATURES_DIR / f"{name}.npy", mmap_mode="r").shape[0]
            except (ValueError, OSError, IndexError):
                continue  # reading the split reports an unreadable file
            if length != frames[name]:
                out.append(Skipped(f"{FEATURES_DIR}/{name}.npy", f"{length} frames, "
                                   f"{CONVERSION_RECORD} says {frames[name]}"))
        return out

    @property
    def available_splits(self) -> list[str]:
        """The standard splits (train, val, test) that have a split file.

        Other NAME.txt split files (HumanML3D's all.txt, train_val.txt) load by name too.
        """
        return [s for s in STANDARD_SPLITS if (self.path / f"{s}.txt").exists()]

    def split_file(self, split: str) -> Path:
        path = self.path / f"{split}.txt"
        if not path.exists():
            raise FileNotFoundError(
                f"no split file {path}; this folder has splits {self.available_splits}. "
                f"Write {split}.txt with one clip name a line, or ask for an existing split")
        return path

    def split_names(self, split: str) -> tuple[list[str], list[Skipped]]:
        """Clip names of a split file in order, and the duplicate lines left out."""
        names: list[str] = []
        seen: set[str] = set()
        duplicates: list[Skipped] = []
        for line in self.split_file(split).read_text(encoding="utf-8").splitlines():
            name = line.strip()
            if not name:
                continue
            if name in seen:
                duplicates.append(Skipped(name, f"listed twice in {split}.txt"))
                continue
            seen.add(name)
            names.append(name)
        return names, duplicates

    @cached_property
    def statistics(self) -> tuple[np.ndarray, np.ndarray]:
        """(mean, std), each (D,) float32, from Mean.npy / Std.npy, validated."""
        out = []
        for file in ("Mean.npy", "Std.npy"):
            path = self.path / file
            if not path.exists():
                raise FileNotFoundError(
                    f"{path} is missing; compute the statistics from the train split with "
                    f"mogeflow.data.write_statistics({str(self.path)!r})")
            a = np.load(path, allow_pickle=False)
            if a.shape != (self.skeleton.feature_dim,):
                raise ValueError(f"{path} has shape {a.shape}, expected "
                                 f"({self.skeleton.feature_dim},) for {self.skeleton.name}")
            if not np.isfinite(a).all():
                raise ValueError(f"{path} holds NaN/inf at dims "
                                 f"{np.nonzero(~np.isfinite(a))[0].tolist()}; recompute it")
            out.append(a.astype(np.float32))
        zero = np.nonzero(out[1] <= 0)[0]
        if len(zero):
            raise ValueError(f"{self.path / 'Std.npy'} has non-positive std at dims "
                             f"{zero.tolist()}; normalising would divide by zero. Recompute it "
                             "with mogeflow.data.write_statistics (it averages std per group)")
        return out[0], out[1]

    @cached_property
    def real_names(self) -> list[str]:
        """Names listed in real.txt (empty when the folder has none)."""
        path = self.path / "real.txt"
        if not path.exists():
            return []
        return [n.strip() for n in path.read_text(encoding="utf-8").splitlines() if n.strip()]

    def attributes(self, name: str) -> dict | None:
        """attributes/NAME.json as a dict, or None when the folder has none for this clip."""
        path = self.path / "attributes" / f"{name}.json"
        if not path.exists():
            return None
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as err:
            raise ValueError(f"{path} is not valid JSON ({err}); fix or remove it") from None

    def split_key(self, split: str) -> str:
        """Quick identity of what a split reads: its file list with sizes and mtimes.

        Used to key the split cache, so a cache hit costs stat() calls, not reads.
        """
        names, _ = self.split_names(split)
        stats = []
        for name in names:
            entry = [name]
            for path in (self.path / FEATURES_DIR / f"{name}.npy",
                         self.path / TEXTS_DIR / f"{name}.txt"):
                try:
                    st = path.stat()
                    entry += [st.st_size, st.st_mtime_ns]
                except FileNotFoundError:
                    entry += [None, None]
            stats.append(entry)
        return fingerprint_json({"format": CACHE_FORMAT, "skeleton": self.skeleton.name,
                                 "split": split,
                                 "split_file": self.split_file(split).read_text(encoding="utf-8"),
                                 "files": stats})

    def _read_features(self, name: str) -> tuple[np.ndarray | None, str | None]:
        path = self.path / FEATURES_DIR / f"{name}.npy"
        if not path.exists():
            return None, f"missing {FEATURES_DIR}/{name}.npy"
        try:
            x = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as err:
            return None, f"unreadable {FEATURES_DIR}/{name}.npy ({err})"
        d = self.skeleton.feature_dim
        if x.ndim != 2 or x.shape[1] != d:
            return None, f"features of shape {x.shape}, expected (T, {d}) for {self.skeleton.name}"
        if x.shape[0] == 0:
            return None, "no frames"
        if not np.isfinite(x).all():
            frames = np.unique(np.nonzero(~np.isfinite(x))[0])
            return None, f"NaN/inf values in {len(frames)} frames"
        return x.astype(np.float32, copy=False), None

    def read_split(self, split: str, progress: bool = True) -> ClipTable:
        """Read every clip of a split from disk into one `ClipTable`."""
        names, skipped = self.split_names(split)
        kept, arrays, captions, problems = [], [], [], []
        for name in tqdm(names, desc=f"reading {split}", disable=not progress, leave=False):
            x, why = self._read_features(name)
            if why is not None:
                skipped.append(Skipped(name, why))
                continue
            text_path = self.path / TEXTS_DIR / f"{name}.txt"
            if text_path.exists():
                caps, bad_lines = read_captions(text_path, len(x), self.skeleton.fps)
                problems += bad_lines
            else:
                caps = []
                problems.append(Skipped(f"{name}.txt", f"caption file {TEXTS_DIR}/{name}.txt "
                                                       "missing"))
            kept.append(name)
            arrays.append(x)
            captions.append(caps)
        d = self.skeleton.feature_dim
        features = np.concatenate(arrays) if arrays else np.zeros((0, d), np.float32)
        offsets = np.concatenate([[0], np.cumsum([len(a) for a in arrays], dtype=np.int64)])
        return ClipTable(names=kept, features=features, offsets=offsets.astype(np.int64),
                         captions=captions, skipped_clips=skipped, caption_problems=problems)
