"""Content fingerprints: what ties artifacts (dataset, tokenizer, evaluator, prior) together,
and the sealed artifacts on disk that carry them.

Every saved artifact records its own fingerprint and those of the partners it was built
against; loading against a different partner fails with `FingerprintMismatch` naming both.

Sealed artifacts: every file of a saved model is covered by its artifact's fingerprint, checked
on load.

An artifact is a set of named files (config JSON, safetensors weights, npy arrays) plus
`fingerprint.json`, which records the artifact's kind, its format version, the sha256 of each
file and the artifact's fingerprint (a hash over those). It lives either as a folder (priors,
tokenizers, evaluators, pipelines) or as one zip archive (code exports, `.npz`, readable by
`numpy.load`). The one writer (`write_artifact`) builds the whole artifact beside its target and
renames it into place, so no reader ever sees half of one; the one reader (`read_artifact`)
refuses an artifact whose bytes do not match its record (`FingerprintMismatch`, naming the
file), and every parse failure of a file names it and says whether it is corrupt or written
by another version of mogeflow (`ArtifactError`).

The fingerprint of an artifact is `fingerprint_json({name: sha256 of the file})`: it depends
on every byte of every file and on nothing else, so a re-saved unchanged model keeps it.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import zipfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors

from mogeflow.configs import config_from_dict

FINGERPRINT_FILE = "fingerprint.json"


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


# ---------------------------------------------------------------------------- sealed artifacts
class ArtifactError(ValueError):
    """An artifact file cannot be read: it is corrupt, or written by another mogeflow version."""


def content_fingerprint(files: Mapping[str, bytes]) -> tuple[str, dict[str, str]]:
    """(artifact fingerprint, sha256 per file) of named file contents."""
    per_file = {name: fingerprint_bytes(data) for name, data in files.items()}
    return fingerprint_json(per_file), per_file


def seal(files: Mapping[str, bytes], *, kind: str, format: str) -> dict[str, bytes]:
    """`files` plus their `fingerprint.json` record (kind, format, per-file sha256)."""
    for name in files:
        _check_name(name, "a file to seal")
    fp, per_file = content_fingerprint(files)
    record = {"kind": kind, "format": format, "fingerprint": fp, "files": per_file}
    return {**files, FINGERPRINT_FILE: (json.dumps(record, indent=2) + "\n").encode()}


def fingerprint_of(sealed: Mapping[str, bytes]) -> str:
    """The fingerprint recorded in sealed files (the output of `seal`)."""
    return json.loads(sealed[FINGERPRINT_FILE])["fingerprint"]


def write_artifact(path: str | Path, files: Mapping[str, bytes], *, kind: str, format: str
                   ) -> str:
    """Write `files` sealed as one artifact at `path`, atomically; returns its fingerprint.

    A folder (or, for a `.npz` / `.zip` path, an archive) is built beside `path` and renamed
    onto it when complete. A previous artifact at `path` is replaced whole, except in a
    folder that holds other things too (e.g. a training run's history): there each file is
    renamed in on its own, the old record removed first and the new one written last, so a
    write cut short leaves a folder that refuses to load instead of a mixed one.
    Names may hold subfolders ("prior/config.json").
    """
    path = Path(path)
    sealed = seal(files, kind=kind, format=format)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    _remove(tmp)
    try:
        if path.suffix in (".npz", ".zip"):
            with open(tmp, "wb") as f:
                with zipfile.ZipFile(f, "w", zipfile.ZIP_STORED) as z:
                    for name, data in sealed.items():
                        z.writestr(name, data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        else:
            for name, data in sealed.items():
                target = tmp / name
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(data)
            _move_folder_in(tmp, path, set(sealed))
    finally:
        _remove(tmp)
    return fingerprint_of(sealed)


def _move_folder_in(tmp: Path, path: Path, names: set[str]) -> None:
    if not path.exists():
        os.replace(tmp, path)
        return
    if not path.is_dir():
        raise FileExistsError(f"{path} exists and is not a folder; cannot write an artifact "
                              "there")
    own = _own_files(path) | names
    present = {p.relative_to(path).as_posix() for p in path.rglob("*") if not p.is_dir()}
    if present <= own:
        old = path.with_name(f".{path.name}.old{os.getpid()}")
        _remove(old)
        os.replace(path, old)
        os.replace(tmp, path)
        _remove(old)
        return
    (path / FINGERPRINT_FILE).unlink(missing_ok=True)
    for name in sorted(names - {FINGERPRINT_FILE}):
        (path / name).parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp / name, path / name)
    os.replace(tmp / FINGERPRINT_FILE, path / FINGERPRINT_FILE)


def _own_files(path: Path) -> set[str]:
    """Files listed by the artifact record already in `path` (nothing if it has none)."""
    try:
        record = json.loads((path / FINGERPRINT_FILE).read_text())
        return set(record["files"]) | {FINGERPRINT_FILE}
    except (OSError, ValueError, KeyError, TypeError):
        return set()


def _remove(path: Path) -> None:
    if path.is_dir():
        shutil.rmtree(path)
    elif path.exists():
        path.unlink()


def _check_name(name: str, where: str) -> None:
    p = PurePosixPath(name)
    if not name or p.is_absolute() or ".." in p.parts or "\\" in name:
        raise ArtifactError(f"{where} names the file {name!r}, which is not a relative path "
                            "inside the artifact")


@dataclass
class Artifact:
    """A verified artifact: its files' bytes, fingerprint and record.

    Attributes:
        path: the folder or archive; kind, format: what its record says it is.
        files: name -> bytes of every file the record lists (fingerprint.json excluded).
        fingerprint: the artifact's content fingerprint.
    """

    path: Path
    kind: str
    format: str
    files: dict[str, bytes]
    fingerprint: str

    def where(self, name: str) -> str:
        """How messages name one file of the artifact."""
        return f"{self.path}/{name}" if self.path.is_dir() else f"{name} in {self.path}"

    def has(self, name: str) -> bool:
        return name in self.files

    def _bytes(self, name: str) -> bytes:
        if name not in self.files:
            raise ArtifactError(f"{self.kind} {self.path} has no {name}: it was written by "
                                f"another mogeflow version (format {self.format})")
        return self.files[name]

    def json(self, name: str) -> dict:
        """Parse a JSON file of the artifact (an object)."""
        try:
            data = json.loads(self._bytes(name))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ArtifactError(f"{self.where(name)} is corrupt: not valid JSON ({e})") from None
        if not isinstance(data, dict):
            raise ArtifactError(f"{self.where(name)} is corrupt: expected a JSON object, got "
                                f"{type(data).__name__}")
        return data

    def tensors(self, name: str) -> dict[str, torch.Tensor]:
        """Parse a safetensors file of the artifact."""
        try:
            return load_safetensors(self._bytes(name))
        except (SafetensorError, ValueError) as e:
            raise ArtifactError(f"{self.where(name)} is corrupt: not a readable safetensors "
                                f"file ({e})") from None

    def array(self, name: str) -> np.ndarray:
        """Parse an .npy file of the artifact (no pickled objects)."""
        try:
            return np.load(io.BytesIO(self._bytes(name)), allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            raise ArtifactError(f"{self.where(name)} is corrupt: not a readable .npy array "
                                f"({e})") from None

    def field(self, data: Mapping, key: str, name: str):
        """`data[key]` of the parsed file `name`; a missing key means another version."""
        if key not in data:
            raise ArtifactError(f"{self.where(name)} has no {key!r}: it was written by another "
                                f"mogeflow version than this one (format {self.format})")
        return data[key]

    def config(self, cls, data: Mapping, key: str, name: str):
        """Build config dataclass `cls` from `data[key]` of the parsed file `name`."""
        value = self.field(data, key, name)
        try:
            return config_from_dict(cls, value)
        except (TypeError, ValueError) as e:
            raise ArtifactError(f"{self.where(name)}: its {key!r} settings do not fit this "
                                f"version's {cls.__name__} ({e}); the file was written by "
                                "another mogeflow version") from None

    def load_state(self, module: torch.nn.Module, state: Mapping[str, torch.Tensor],
                   name: str) -> None:
        """`module.load_state_dict(state)`; names, shapes that do not fit are another version."""
        try:
            module.load_state_dict(state)
        except RuntimeError as e:
            first = str(e).strip().splitlines()
            raise ArtifactError(f"{self.where(name)} does not fit the model its config "
                                f"describes ({' '.join(first[:3])}); it was written by another "
                                "mogeflow version") from None


def read_artifact(path: str | Path, *, kind: str, format: str, writer: str) -> Artifact:
    """Read and verify the artifact at `path` (a folder or an archive).

    Args:
        kind: what it must be ("prior", "frozen tokenizer", ...); format: the version this
            mogeflow reads; writer: what writes one, for the error messages.

    Raises:
        FileNotFoundError: no such artifact (or no record in the folder).
        ArtifactError: the record is corrupt, or the artifact is another kind or version.
        FingerprintMismatch: a file's bytes differ from the record (the file is named).
    """
    path = Path(path)
    if path.is_dir():
        record_bytes, read = _folder_reader(path, kind, writer)
    elif path.is_file():
        record_bytes, read = _archive_reader(path, kind, writer)
    else:
        raise FileNotFoundError(f"{path} does not exist: no {kind} there (write one with "
                                f"{writer})")
    where = f"{path}/{FINGERPRINT_FILE}" if path.is_dir() else f"{FINGERPRINT_FILE} in {path}"
    try:
        record = json.loads(record_bytes)
        if not isinstance(record, dict):
            raise ValueError(f"expected a JSON object, got {type(record).__name__}")
    except (UnicodeDecodeError, ValueError) as e:
        raise ArtifactError(f"{where} is corrupt: not valid JSON ({e}); the {kind} cannot be "
                            f"verified. Restore the original file or write the {kind} again "
                            f"with {writer}") from None
    found_kind, found_format = record.get("kind"), record.get("format")
    if found_kind is None or found_format is None:
        raise ArtifactError(f"{where} records no kind or format: {path} was written by an "
                            f"earlier mogeflow version; write the {kind} again with {writer}")
    if found_kind != kind:
        raise ArtifactError(f"{path} is a {found_kind}, not a {kind}")
    if found_format != format:
        raise ArtifactError(f"{path} is a {kind} written by another mogeflow version (format "
                            f"{found_format!r}; this version reads {format!r}); write it again "
                            f"with {writer}")
    listed = record.get("files")
    if not isinstance(listed, dict) or not isinstance(record.get("fingerprint"), str):
        raise ArtifactError(f"{where} is corrupt: it lacks the files' fingerprints")
    files = {}
    for name in listed:
        _check_name(name, where)
        files[name] = read(name)
    fp, per_file = content_fingerprint(files)
    altered = sorted(n for n in per_file if per_file[n] != listed[n])
    if altered or fp != record["fingerprint"]:
        what = ", ".join(altered) if altered else f"the file list of {FINGERPRINT_FILE}"
        verb = "matches" if len(altered) <= 1 else "match"
        raise FingerprintMismatch(
            f"{kind} fingerprint check failed for {path}: {what} no longer {verb} "
            f"{FINGERPRINT_FILE} (changed or corrupted after it was written). Restore the "
            f"original files or write the {kind} again with {writer}.")
    return Artifact(path, kind, found_format, files, fp)


def _folder_reader(path: Path, kind: str, writer: str):
    record_path = path / FINGERPRINT_FILE
    if not record_path.is_file():
        raise FileNotFoundError(f"{path} is not a {kind} folder (no {FINGERPRINT_FILE}); write "
                                f"one with {writer}. A folder written by an earlier mogeflow "
                                "version, or a write that was cut short, has none either")

    def read(name: str) -> bytes:
        file = path / name
        if not file.is_file():
            raise FileNotFoundError(f"{kind} {path} is missing {name} (listed in "
                                    f"{FINGERPRINT_FILE})")
        return file.read_bytes()

    return record_path.read_bytes(), read


def _archive_reader(path: Path, kind: str, writer: str):
    try:
        with zipfile.ZipFile(path) as archive:
            members = {n: archive.read(n) for n in archive.namelist()}
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise ArtifactError(f"{path} is corrupt: not a readable {kind} archive ({e})") from None
    if FINGERPRINT_FILE not in members:
        raise ArtifactError(f"{path} holds no {FINGERPRINT_FILE}: it is not a {kind} written "
                            f"by this mogeflow version (an earlier one wrote none); write it "
                            f"again with {writer}")

    def read(name: str) -> bytes:
        if name not in members:
            raise ArtifactError(f"{path} is corrupt: it lacks {name} (listed in "
                                f"{FINGERPRINT_FILE})")
        return members[name]

    return members[FINGERPRINT_FILE], read


# ---------------------------------------------------------------------------- file encoders
def json_file(obj) -> bytes:
    """Indented JSON bytes of `obj` (keys sorted, so equal content gives equal bytes)."""
    return (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode()


def safetensors_file(tensors: Mapping[str, torch.Tensor]) -> bytes:
    """safetensors bytes of CPU-contiguous copies of `tensors`."""
    return save_safetensors({k: v.detach().cpu().contiguous() for k, v in tensors.items()})


def stored_as(tensors: Mapping[str, torch.Tensor], dtype: torch.dtype | None
              ) -> dict[str, torch.Tensor]:
    """`tensors` with the floating ones in `dtype` for storage (None: unchanged); loading
    casts them back to the module's own dtype."""
    return {k: v.to(dtype) if dtype is not None and v.is_floating_point() else v
            for k, v in tensors.items()}


def npy_file(array) -> bytes:
    """.npy bytes of an array (no object arrays)."""
    buffer = io.BytesIO()
    np.save(buffer, np.asarray(array), allow_pickle=False)
    return buffer.getvalue()


def folder_files(folder: str | Path) -> dict[str, bytes]:
    """Every file under `folder`, by relative path (for copying one artifact into another)."""
    folder = Path(folder)
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}

