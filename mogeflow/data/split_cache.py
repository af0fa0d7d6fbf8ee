"""One .npz per split under the mogeflow cache, so epochs and reruns never re-read clip files.

The cache file is keyed by `DatasetFolder.split_key` (file names, sizes, mtimes and the split
file): touching or replacing any clip, caption or split file makes a new key and a re-read.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

from mogeflow.data.clip_table import ClipTable
from mogeflow.data.folder import DatasetFolder
from mogeflow.fingerprint import short


def cache_root() -> Path:
    """$MOGEFLOW_CACHE, else ~/.cache/mogeflow."""
    return Path(os.environ.get("MOGEFLOW_CACHE", Path.home() / ".cache" / "mogeflow"))


def split_cache_path(folder: DatasetFolder, split: str, cache_dir: str | Path | None = None
                     ) -> Path:
    """Where the cached table of this split at its current contents lives."""
    base = Path(cache_dir) if cache_dir is not None else cache_root() / "splits"
    return base / f"{folder.path.name}-{split}-{short(folder.split_key(split))}.npz"


def load_split_table(folder: DatasetFolder, split: str, *, cache_dir: str | Path | None = None,
                     use_cache: bool = True, progress: bool = True) -> ClipTable:
    """The split's `ClipTable`: from the cache when its key matches, else read and cached."""
    if not use_cache:
        return folder.read_split(split, progress=progress)
    path = split_cache_path(folder, split, cache_dir)
    if path.exists():
        try:
            return ClipTable.load(path)
        except (ValueError, OSError, KeyError):
            pass  # an older format or a damaged file: rebuild it below
    table = folder.read_split(split, progress=progress)
    try:
        table.save(path)
    except OSError as err:
        warnings.warn(f"could not write the split cache {path} ({err}); the split will be "
                      "re-read next time. Set MOGEFLOW_CACHE to a writable folder.", stacklevel=2)
    return table
