"""Every saved artifact verifies its own bytes on load (mogeflow.fingerprint), table-driven over
every kind: a flipped weight byte, an edited config, a corrupted safetensors/npy header and a
corrupted or foreign fingerprint record each give a clear error naming the file."""

from __future__ import annotations

import io
import json
import re
import struct
import zipfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
import torch

from mogeflow.baselines.masked import load_masked_prior, save_masked_prior
from mogeflow.baselines.masked_model import MaskedCodeTransformer, MaskedTransformerConfig
from mogeflow.eval.evaluator import EvaluatorConfig, TextMotionEvaluator
from mogeflow.eval.words import WordVectors
from mogeflow.fingerprint import (
    FINGERPRINT_FILE,
    ArtifactError,
    FingerprintMismatch,
    content_fingerprint,
    read_artifact,
    write_artifact,
)
from mogeflow.flow.codespace import CodeSpace
from mogeflow.flow.model import preset_config
from mogeflow.flow.prior import FlowPrior, PriorInfo, load_prior, save_prior
from mogeflow.pipeline import MoGeFlowPipeline
from mogeflow.text import MiniLMTextEncoder
from mogeflow.tokenizer.frozen import FrozenTokenizer, load_codes


@dataclass
class Kind:
    """One artifact kind: where it is, how it loads, its weights and config file names."""

    path: Path
    load: object
    weights: str
    config: str | None
    header: str


@pytest.fixture(scope="module")
def kinds(builtin_tiny, tiny_tokenizer, tmp_path_factory) -> dict[str, Kind]:
    """One saved artifact of every kind, built from untrained models of the tiny sizes."""
    root = tmp_path_factory.mktemp("artifacts")
    tok = tiny_tokenizer
    text = MiniLMTextEncoder()
    torch.manual_seed(0)
    space = CodeSpace.from_tokenizer(tok)
    books = space.flow_codebooks(tok)
    field = replace(preset_config("tiny"), num_groups=books.shape[0], num_codes=books.shape[1],
                    group_dim=books.shape[2], text_dim=text.dim, pooled_dim=text.pooled_dim)
    prior = FlowPrior(field, books)
    partners = dict(tokenizer_fingerprint=tok.fingerprint, text_fingerprint=text.fingerprint)
    tok.save(root / "tokenizer")
    save_prior(root / "prior", prior, space, text_config=text.config, train={"steps": 1},
               tokenizer_dir=root / "tokenizer", **partners)
    masked = MaskedCodeTransformer(MaskedTransformerConfig.for_flow_preset(
        "tiny", num_groups=tok.num_groups, num_codes=tok.num_codes, text_dim=text.dim,
        pooled_dim=text.pooled_dim))
    save_masked_prior(root / "masked", masked, text_config=text.config, **partners)
    evaluator = TextMotionEvaluator(
        EvaluatorConfig(movement_hidden=16, movement_latent=16, text_hidden=16,
                        motion_hidden=16, embed_dim=16),
        WordVectors.glove_6b_50d(), builtin_tiny.mean, np.maximum(builtin_tiny.std, 1e-3),
        dataset_fingerprint=builtin_tiny.fingerprint)
    evaluator.save(root / "evaluator")
    info = PriorInfo(field=field, text=text.config, fingerprint="", train={}, **partners)
    MoGeFlowPipeline(prior, space, tok, text, info, tokenizer_dir=root / "tokenizer"
                     ).save_pretrained(root / "pipeline")
    tok.export_codes(builtin_tiny, "val", root / "codes.npz", progress=False)
    return {
        "tokenizer": Kind(root / "tokenizer", FrozenTokenizer.load, "weights.safetensors",
                          "config.json", "weights.safetensors"),
        "prior": Kind(root / "prior", load_prior, "model.safetensors", "config.json",
                      "model.safetensors"),
        "masked prior": Kind(root / "masked", load_masked_prior, "model.safetensors",
                             "config.json", "model.safetensors"),
        "evaluator": Kind(root / "evaluator", TextMotionEvaluator.load,
                          "evaluator.safetensors", "evaluator.json", "evaluator.safetensors"),
        "pipeline": Kind(root / "pipeline", MoGeFlowPipeline.from_pretrained,
                         "prior/model.safetensors", "pipeline.json",
                         "prior/model.safetensors"),
        "code export": Kind(root / "codes.npz", load_codes, "codes.npy", None, "codes.npy"),
    }


# -- changing one file of an artifact (a folder or an .npz archive) --------------------------
def _read(path: Path) -> dict[str, bytes]:
    if path.is_dir():
        return {p.relative_to(path).as_posix(): p.read_bytes()
                for p in path.rglob("*") if p.is_file()}
    with zipfile.ZipFile(path) as z:
        return {n: z.read(n) for n in z.namelist()}


def _write(path: Path, files: dict[str, bytes]) -> None:
    if path.is_dir():
        for name, data in files.items():
            (path / name).write_bytes(data)
        return
    with zipfile.ZipFile(path, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)


def _reseal(files: dict[str, bytes]) -> None:
    """Make every record (a pipeline's and its prior's, deepest first) match the files again:
    a file broken before it was sealed."""
    records = sorted((n for n in files if n.endswith(FINGERPRINT_FILE)),
                     key=lambda n: -n.count("/"))
    for name in records:
        folder = name[:-len(FINGERPRINT_FILE)]
        record = json.loads(files[name])
        body = {n: files[folder + n] for n in record["files"]}
        record["fingerprint"], record["files"] = content_fingerprint(body)
        files[name] = json.dumps(record).encode()


@pytest.fixture
def broken(kinds, tmp_path):
    """`broken(kind, name, change, reseal=False)` -> a changed copy of the kind's artifact."""
    def make(kind: str, name: str, change, reseal: bool = False) -> Path:
        source = kinds[kind].path
        copy = tmp_path / source.name
        if source.is_dir():
            copy.mkdir()
            for rel, data in _read(source).items():
                (copy / rel).parent.mkdir(parents=True, exist_ok=True)
                (copy / rel).write_bytes(data)
        else:
            copy.write_bytes(source.read_bytes())
        files = _read(copy)
        files[name] = change(files[name])
        if reseal:
            _reseal(files)
        _write(copy, files)
        return copy

    return make


def _huge_weight(data: bytes) -> bytes:
    """Raise the exponent of the first float32 weight whose magnitude is near 0.1 (0.09 ->
    about 3e37): one byte changed."""
    if data[:6] == b"\x93NUMPY":  # an .npy code array: change one code instead
        array = np.load(io.BytesIO(data))
        array.flat[0] = (int(array.flat[0]) + 1) % 64
        buffer = io.BytesIO()
        np.save(buffer, array)
        return buffer.getvalue()
    n = struct.unpack("<Q", data[:8])[0]
    header = json.loads(data[8:8 + n])
    for meta in header.values():
        if isinstance(meta, dict) and meta.get("dtype") == "F32":
            start = 8 + n + meta["data_offsets"][0]
            values = np.frombuffer(data, np.float32, (meta["data_offsets"][1]
                                                      - meta["data_offsets"][0]) // 4, start)
            hits = np.flatnonzero((np.abs(values) > 0.01) & (np.abs(values) < 1.0))
            if hits.size:
                at = start + 4 * int(hits[0]) + 3
                out = bytearray(data)
                out[at] = (out[at] & 0x80) | 0x7E
                flipped = np.frombuffer(bytes(out[at - 3:at + 1]), np.float32)[0]
                assert np.isfinite(flipped) and abs(flipped) > 1e30
                return bytes(out)
    raise AssertionError("no float32 weight near 0.1 to flip")


def _edit_config(data: bytes) -> bytes:
    """A plausible hand edit that keeps the JSON valid."""
    config = json.loads(data)
    config["edited_by_hand"] = True
    return json.dumps(config, indent=2).encode()


def _corrupt_header(data: bytes) -> bytes:
    """Overwrite the start of the header (safetensors JSON header, or the .npy magic)."""
    offset = 8 if data[:6] != b"\x93NUMPY" else 0
    return data[:offset] + b"#!garbage" + data[offset + 9:]


KINDS = ["tokenizer", "prior", "masked prior", "evaluator", "pipeline", "code export"]


@pytest.mark.parametrize("kind", KINDS)
def test_an_untouched_artifact_loads(kinds, kind):
    loaded = kinds[kind].load(kinds[kind].path)
    assert loaded is not None


@pytest.mark.parametrize("kind", KINDS)
def test_a_flipped_weight_byte_is_refused(broken, kinds, kind):
    path = broken(kind, kinds[kind].weights, _huge_weight)
    with pytest.raises(FingerprintMismatch, match=re.escape(kinds[kind].weights)):
        kinds[kind].load(path)


@pytest.mark.parametrize("kind", [k for k in KINDS if k != "code export"])
def test_an_edited_config_is_refused(broken, kinds, kind):
    path = broken(kind, kinds[kind].config, _edit_config)
    with pytest.raises(FingerprintMismatch, match=re.escape(kinds[kind].config)):
        kinds[kind].load(path)


@pytest.mark.parametrize("kind", KINDS)
def test_a_corrupted_header_is_refused(broken, kinds, kind):
    path = broken(kind, kinds[kind].header, _corrupt_header)
    with pytest.raises(FingerprintMismatch, match=re.escape(kinds[kind].header)):
        kinds[kind].load(path)


@pytest.mark.parametrize("kind", KINDS)
def test_a_header_corrupted_before_sealing_is_named_as_corrupt(broken, kinds, kind):
    path = broken(kind, kinds[kind].header, _corrupt_header, reseal=True)
    with pytest.raises(ArtifactError, match=re.escape(kinds[kind].header) + ".* is corrupt"):
        kinds[kind].load(path)


@pytest.mark.parametrize("kind", KINDS)
def test_a_corrupted_fingerprint_record_is_named(broken, kind, kinds):
    path = broken(kind, FINGERPRINT_FILE, lambda data: data[:len(data) // 2])
    with pytest.raises(ArtifactError, match=f"{FINGERPRINT_FILE}.* is corrupt: not valid JSON"):
        kinds[kind].load(path)


@pytest.mark.parametrize("kind", KINDS)
def test_another_version_is_named(broken, kind, kinds):
    def older(data: bytes) -> bytes:
        record = json.loads(data)
        record["format"] = record["format"].rsplit("-", 1)[0] + "-1"
        return json.dumps(record).encode()

    path = broken(kind, FINGERPRINT_FILE, older)
    with pytest.raises(ArtifactError, match="another mogeflow version.*-1"):
        kinds[kind].load(path)


def test_a_prior_folder_without_a_record_is_not_a_prior(kinds, tmp_path):
    for name in ("config.json", "model.safetensors"):
        (tmp_path / name).write_bytes((kinds["prior"].path / name).read_bytes())
    with pytest.raises(FileNotFoundError, match="not a prior folder.*earlier mogeflow version"):
        load_prior(tmp_path)
    with pytest.raises(ArtifactError, match="is a prior, not a masked-prior"):
        load_masked_prior(kinds["prior"].path)


def test_a_failed_write_leaves_the_old_artifact(tmp_path, monkeypatch):
    target = tmp_path / "thing"
    first = write_artifact(target, {"a.json": b"{}\n"}, kind="thing", format="thing-1")

    def crash(*args):
        raise OSError("disk full")

    with monkeypatch.context() as m:
        m.setattr("mogeflow.fingerprint.os.replace", crash)
        with pytest.raises(OSError, match="disk full"):
            write_artifact(target, {"a.json": b"[1]\n"}, kind="thing", format="thing-1")
    assert read_artifact(target, kind="thing", format="thing-1", writer="x").fingerprint == first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thing"]  # no temporary left
    second = write_artifact(target, {"c.json": b"[]\n"}, kind="thing", format="thing-1")
    assert second != first and sorted(p.name for p in target.iterdir()) == [
        "c.json", FINGERPRINT_FILE]  # replaced whole: no stale a.json


def test_a_write_into_a_shared_folder_keeps_the_other_files(tmp_path):
    (tmp_path / "history.jsonl").write_text("{}\n")
    write_artifact(tmp_path, {"a.json": b"{}\n"}, kind="thing", format="thing-1")
    assert (tmp_path / "history.jsonl").read_text() == "{}\n"
    assert read_artifact(tmp_path, kind="thing", format="thing-1", writer="x").files == {
        "a.json": b"{}\n"}


def test_a_record_cannot_name_files_outside_the_artifact(tmp_path):
    write_artifact(tmp_path / "t", {"a.json": b"{}"}, kind="thing", format="thing-1")
    record = json.loads((tmp_path / "t" / FINGERPRINT_FILE).read_text())
    record["files"]["../secret"] = record["files"].pop("a.json")
    (tmp_path / "t" / FINGERPRINT_FILE).write_text(json.dumps(record))
    with pytest.raises(ArtifactError, match="not a relative path"):
        read_artifact(tmp_path / "t", kind="thing", format="thing-1", writer="x")


def test_a_config_or_weights_of_another_version_are_named(broken):
    def new_setting(data: bytes) -> bytes:
        config = json.loads(data)
        config["field"]["attention_window"] = 16
        return json.dumps(config).encode()

    path = broken("prior", "config.json", new_setting, reseal=True)
    with pytest.raises(ArtifactError, match=r"config.json: its 'field' settings .*"
                                            "attention_window.*another mogeflow version"):
        load_prior(path)


def test_weights_that_do_not_fit_the_config_are_named(broken):
    def drop_a_tensor(data: bytes) -> bytes:
        from safetensors.torch import load, save

        tensors = load(data)
        tensors.pop(sorted(k for k in tensors if not k.startswith("code_space."))[0])
        return save(tensors)

    path = broken("prior", "model.safetensors", drop_a_tensor, reseal=True)
    with pytest.raises(ArtifactError, match="model.safetensors does not fit the model.*another "
                                            "mogeflow version"):
        load_prior(path)
