"""Content fingerprints that tie artifacts (dataset, tokenizer, evaluator, prior) together.

Every saved artifact records its own fingerprint and those of the partners it was built
against; loading against a different partner fails with `FingerprintMismatch` naming both.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from pathlib import Path

import numpy as np


class FingerprintMismatch(ValueError):
    """An artifact was loaded against a partner it was not built with, or was altered."""


def fingerprint_bytes(*chunks: bytes) -> str:
    """sha256 hex digest of the concatenated chunks, each length-prefixed."""
    h = hashlib.sha256()
    for chunk in chunks:
        h.update(len(chunk).to_bytes(8, "little"))
        h.update(chunk)
    return h.hexdigest()


def fingerprint_json(obj) -> str:
    """Fingerprint of a JSON-serialisable object (keys sorted, so dict order does not matter)."""
    return fingerprint_bytes(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode())


def fingerprint_arrays(arrays: dict[str, np.ndarray]) -> str:
    """Fingerprint of named arrays: names, dtypes, shapes and contents."""
    chunks = []
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        chunks += [name.encode(), str(a.dtype).encode(), repr(a.shape).encode(), a.tobytes()]
    return fingerprint_bytes(*chunks)


def fingerprint_files(paths: Iterable[str | Path], root: str | Path | None = None) -> str:
    """Fingerprint of files' relative names and contents, in sorted order."""
    paths = sorted(Path(p) for p in paths)
    chunks = []
    for p in paths:
        name = str(p.relative_to(root)) if root is not None else p.name
        chunks += [name.encode(), p.read_bytes()]
    return fingerprint_bytes(*chunks)


def short(fp: str) -> str:
    """The first 12 hex digits, for folder names and messages."""
    return fp[:12]


def check_fingerprint(expected: str, actual: str, *, what: str, expected_from: str,
                      actual_from: str) -> None:
    """Raise `FingerprintMismatch` when two fingerprints differ.

    Args:
        what: what is being matched ("dataset", "tokenizer", ...).
        expected_from: who recorded the expected fingerprint (e.g. the prior's checkpoint).
        actual_from: where the actual one comes from (e.g. the tokenizer folder).
    """
    if expected != actual:
        raise FingerprintMismatch(
            f"{what} fingerprint mismatch: {expected_from} was built against {what} "
            f"{short(expected)}, but {actual_from} is {what} {short(actual)}. Load the matching "
            f"{what}, or rebuild {expected_from} against this one."
        )
