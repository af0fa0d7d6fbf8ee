"""Config dataclasses <-> JSON, and atomic file and folder writes.

Every artifact stores the dataclass that built it as JSON beside its weights; these are the
one reader and writer of those files (nested dataclasses, tuples and lists included; unknown
keys are an error, missing keys take defaults).
"""

from __future__ import annotations

import dataclasses
import json
import os
import secrets
import shutil
import types
import typing
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

import torch


def config_to_dict(config) -> dict:
    """A config dataclass (nested dataclasses, tuples and lists allowed) as a JSON-ready dict."""
    if not dataclasses.is_dataclass(config):
        raise TypeError(f"config_to_dict expects a dataclass instance, got {type(config).__name__}")
    return json.loads(json.dumps(dataclasses.asdict(config)))


def _convert(value, annotation):
    """Turn a JSON value back into the annotated field type (nested dataclass, tuple, list)."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        if value is None:
            return None
        annotation = next(a for a in typing.get_args(annotation) if a is not type(None))
    if dataclasses.is_dataclass(annotation) and isinstance(value, Mapping):
        return config_from_dict(annotation, value)
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is tuple and isinstance(value, list):
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0]) for v in value)
        if len(args) == len(value):
            return tuple(_convert(v, a) for v, a in zip(value, args, strict=True))
        return tuple(value)
    if origin is list and isinstance(value, list) and args:
        return [_convert(v, args[0]) for v in value]
    return value


def config_from_dict(cls, data: Mapping):
    """Build dataclass `cls` from a dict written by `config_to_dict`.

    Missing keys take the field defaults (older files keep loading); unknown keys raise
    `ValueError`, since a silently ignored setting would change what the run means.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"config_from_dict expects a dataclass type, got {cls!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} settings {unknown}; known: {sorted(names)}")
    return cls(**{k: _convert(v, hints[k]) for k, v in data.items()})


def save_config(config, path: str | Path) -> None:
    """Write a config dataclass as indented JSON (atomically)."""
    atomic_write_bytes(Path(path), (json.dumps(config_to_dict(config), indent=2) + "\n").encode())


def load_config(cls, path: str | Path):
    """Read a config dataclass of type `cls` from a JSON file written by `save_config`."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"config file {path} does not exist") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"config file {path} is not valid JSON: {e}") from None
    return config_from_dict(cls, data)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write `data` to a temp file beside `path`, fsync, then os.replace (never half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def check_output_folder(path: str | Path, overwrite: bool = False,
                        inputs: tuple[str | Path, ...] = ()) -> Path:
    """Refuse an output folder that exists and is not empty, unless `overwrite`.

    Args:
        inputs: paths that must survive the write (a converter's input folder and files).

    Returns:
        The absolute path.

    Raises:
        FileExistsError: `path` is a file, or a non-empty folder and `overwrite` is False.
        ValueError: replacing `path` would delete the working directory or one of `inputs`.
    """
    path = Path(path).expanduser().absolute()
    for kept in (Path.cwd(), *inputs):
        kept = Path(kept).expanduser().absolute()
        if path == kept or path in kept.parents:
            raise ValueError(f"output folder {path} holds {kept}, which writing it would "
                             "replace; choose an output folder outside it")
    if path.exists() and not path.is_dir():
        raise FileExistsError(f"{path} exists and is not a folder; choose another output path")
    if not overwrite and path.is_dir() and any(path.iterdir()):
        raise FileExistsError(f"{path} exists and is not empty; choose a new folder, or pass "
                              "--overwrite (overwrite=True) to replace the whole folder")
    return path


@contextmanager
def atomic_folder(path: str | Path, overwrite: bool = False) -> Iterator[Path]:
    """Build a folder in a temporary sibling; rename it to `path` only when the block completes.

    Yields the temporary folder to write into. If the block raises, the temporary folder is
    removed and `path` is untouched. With `overwrite`, an existing `path` is renamed aside, the
    new folder renamed into place, and the old one deleted, so readers see either the old
    folder or the complete new one (for the instant between the two renames, neither).

    Raises:
        FileExistsError, ValueError: see `check_output_folder` (checked before and after the
            block).
    """
    path = check_output_folder(path, overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    tag = f"{os.getpid()}-{secrets.token_hex(4)}"
    tmp = path.with_name(f".{path.name}.partial-{tag}")
    tmp.mkdir()
    try:
        yield tmp
        check_output_folder(path, overwrite)
        if not path.exists():
            tmp.rename(path)
            return
        old = path.with_name(f".{path.name}.replaced-{tag}")
        path.rename(old)
        try:
            tmp.rename(path)
        except OSError:
            old.rename(path)
            raise
        shutil.rmtree(old)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def atomic_torch_save(obj, path: str | Path) -> None:
    """torch.save to a temp file beside `path`, then os.replace (never half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
