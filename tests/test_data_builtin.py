"""`load_dataset("builtin")`: built once on first use into the cache, then found; the
builder is the one data_prep declares under the `mogeflow.corpora` entry points."""

from __future__ import annotations

import dataclasses
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest
import tomllib
from conftest import FIXTURES, fixture_path
from data_folders import write_folder

from mogeflow.data import DataWarning, TextMotionDataset, WindowDataset, corpora, load_dataset
from mogeflow.data.corpora import ENTRY_POINT_GROUP, CorpusBuilder, corpus_builder
from mogeflow.data.loading import builtin_folder, ensure_builtin

ROOT = Path(__file__).resolve().parents[1]


def _use_builder(monkeypatch, builder: CorpusBuilder) -> None:
    """Make `builder` the installed "builtin" for one test."""
    monkeypatch.setitem(corpora._FOUND, "builtin", builder)


@pytest.fixture
def fake_generator(monkeypatch):
    """A stand-in builtin builder writing the fixture-based folder; counts its builds."""
    sample_dir = fixture_path("humanml3d_sample/new_joint_vecs/012314.npy").parents[1]
    calls = []

    def build_corpus(out_dir, size="tiny", seed=0, include_real=True):
        calls.append((size, seed))
        write_folder(out_dir, sample_dir)
        (out_dir / "real.txt").write_text("E\n")
        return out_dir

    builder = CorpusBuilder(name="builtin", build=build_corpus, version="7")
    _use_builder(monkeypatch, builder)
    return builder, calls


def test_builtin_is_built_once_then_found(fake_generator, tmp_path, monkeypatch):
    builder, fake_generator = fake_generator
    monkeypatch.setenv("MOGEFLOW_CACHE", str(tmp_path / "cache"))
    ds = load_dataset("builtin", size="tiny", seed=3, progress=False)
    assert ds.path == (tmp_path / "cache" / "datasets" / "builtin-tiny-3").resolve()
    assert ds.path == builtin_folder("tiny", 3).resolve()
    assert ds.name == "builtin-tiny-3"
    assert fake_generator == [("tiny", 3)]
    again = load_dataset("builtin", size="tiny", seed=3, progress=False)
    assert fake_generator == [("tiny", 3)]
    assert again.fingerprint == ds.fingerprint
    with pytest.warns(DataWarning):
        assert [s.clip for s in again.split("real")] == ["E"]
    assert not list((tmp_path / "cache" / "datasets").glob(".*building*"))
    _use_builder(monkeypatch, dataclasses.replace(builder, version="8"))
    with pytest.warns(UserWarning, match="generator version 7, this install has version 8"):
        load_dataset("builtin", size="tiny", seed=3, progress=False)
    assert fake_generator == [("tiny", 3)]


def test_builtin_root_and_bad_arguments(fake_generator, tmp_path):
    _, fake_generator = fake_generator
    ds = load_dataset("builtin", size="small", root=tmp_path / "mine", progress=False)
    assert ds.path == (tmp_path / "mine").resolve() and fake_generator == [("small", 0)]
    with pytest.raises(ValueError, match="unknown built-in size 'huge'"):
        load_dataset("builtin", size="huge")
    half = tmp_path / "half"
    half.mkdir()
    (half / "train.txt").write_text("A\n")
    with pytest.raises(FileExistsError, match="not a complete built-in corpus"):
        ensure_builtin(root=half)


def test_failed_build_leaves_nothing_behind(monkeypatch, tmp_path):
    def build_corpus(out_dir, size="tiny", seed=0, include_real=True):
        out_dir.mkdir()
        (out_dir / "train.txt").write_text("A\n")
        raise RuntimeError("generator crashed")

    _use_builder(monkeypatch, CorpusBuilder(name="builtin", build=build_corpus, version="1"))
    with pytest.raises(RuntimeError, match="generator crashed"):
        ensure_builtin(root=tmp_path / "corpus")
    assert list(tmp_path.iterdir()) == []


def test_real_builtin_tiny(request):
    ds = request.getfixturevalue("builtin_tiny")  # the session's corpus (tests/conftest.py)
    card = ds.summary()
    assert card.skeleton == "humanml3d" and card.fps == 20.0
    assert card.splits["train"].samples > card.splits["test"].samples > 0
    assert 200 <= card.clips <= 400
    # The ground truth describes the very clip the loader read.
    for name, frames in zip(ds.clips("val").names, ds.clips("val").lengths, strict=True):
        assert ds.attributes(name)["num_frames"] == frames
    assert card.vocabulary > 30
    if FIXTURES.is_dir():  # the real subset is built from ../shared/fixtures
        assert ds.real_names and {s.clip for s in ds.split("real")} <= set(ds.real_names)
    else:
        assert not ds.real_names and "real" not in ds.splits
    train_clips = set(ds.clips("train").names)
    assert not train_clips & set(ds.real_names)
    assert ds.attributes(ds.clips("train").names[0]) is not None
    item = TextMotionDataset(ds, "train", seed=0)[0]
    assert item["features"].shape[1] == 263 and item["length"] % 4 == 0
    assert WindowDataset(ds, "train", stride=32)[0]["features"].shape == (64, 263)


def test_builtin_builder_is_data_prep_declared_in_pyproject():
    import data_prep.builtin

    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]
    value = declared[ENTRY_POINT_GROUP]["builtin"]
    assert EntryPoint("builtin", value, ENTRY_POINT_GROUP).load() is data_prep.builtin.CORPUS
    # The installed metadata agrees with pyproject.toml (fails on an install predating it).
    corpora._FOUND.pop("builtin", None)
    assert corpus_builder("builtin") is data_prep.builtin.CORPUS
    assert data_prep.builtin.CORPUS.version == data_prep.builtin.GENERATOR_VERSION


def _install_plugin(tmp_path, monkeypatch, dist: str, lines: list[str]) -> None:
    """A package on sys.path whose metadata declares `lines` under mogeflow.corpora."""
    info = tmp_path / f"{dist}-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\n" + "\n".join(lines) + "\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(corpora, "_FOUND", {})


def test_corpus_builder_found_through_entry_points(tmp_path, monkeypatch):
    (tmp_path / "fake_corpora.py").write_text(
        "from mogeflow.data.corpora import CorpusBuilder\n"
        "GOOD = CorpusBuilder(name='fake', build=lambda out, size, seed: out, version='3')\n"
        "MISNAMED = CorpusBuilder(name='other', build=lambda out, size, seed: out, version='1')\n"
        "NOT_A_BUILDER = object()\n")
    _install_plugin(tmp_path, monkeypatch, "fake_corpora_a",
                    ["fake = fake_corpora:GOOD", "misnamed = fake_corpora:MISNAMED",
                     "plain = fake_corpora:NOT_A_BUILDER", "twice = fake_corpora:GOOD"])
    found = corpus_builder("fake")
    assert found.version == "3" and corpus_builder("fake") is found
    with pytest.raises(TypeError, match="must name a CorpusBuilder called 'misnamed'"):
        corpus_builder("misnamed")
    with pytest.raises(TypeError, match="got <object"):
        corpus_builder("plain")
    with pytest.raises(LookupError, match="no corpus builder 'absent' is installed"):
        corpus_builder("absent")
    other = tmp_path / "second"
    other.mkdir()
    _install_plugin(other, monkeypatch, "fake_corpora_b", ["twice = fake_corpora:MISNAMED"])
    with pytest.raises(ValueError, match="several packages declare the corpus builder 'twice'"):
        corpus_builder("twice")


def test_builtin_without_builder_says_why(tmp_path, monkeypatch):
    monkeypatch.setattr(corpora, "_FOUND", {})
    monkeypatch.setattr(corpora, "entry_points", lambda **_: [])
    with pytest.raises(LookupError, match="cannot build the built-in corpus into .*reinstall"):
        ensure_builtin(root=tmp_path / "corpus")
    assert not (tmp_path / "corpus").exists()
