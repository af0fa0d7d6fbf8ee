"""`load_dataset("builtin")`: built once on first use into the cache, then found."""

from __future__ import annotations

import sys
import types

import pytest
from conftest import fixture_path
from data_folders import write_folder

from mogeflow.data import DataWarning, TextMotionDataset, WindowDataset, load_dataset
from mogeflow.data.loading import builtin_folder, ensure_builtin


@pytest.fixture
def fake_generator(monkeypatch):
    """A stand-in `data_prep.builtin` writing the fixture-based folder; counts its builds."""
    sample_dir = fixture_path("humanml3d_sample/new_joint_vecs/012314.npy").parents[1]
    calls = []

    def build_corpus(out_dir, size="tiny", seed=0, include_real=True):
        calls.append((size, seed))
        write_folder(out_dir, sample_dir)
        (out_dir / "real.txt").write_text("E\n")
        return out_dir

    module = types.ModuleType("data_prep.builtin")
    module.build_corpus = build_corpus
    module.GENERATOR_VERSION = "7"
    monkeypatch.setitem(sys.modules, "data_prep.builtin", module)
    return module, calls


def test_builtin_is_built_once_then_found(fake_generator, tmp_path, monkeypatch):
    module, fake_generator = fake_generator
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
    module.GENERATOR_VERSION = "8"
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

    module = types.ModuleType("data_prep.builtin")
    module.build_corpus = build_corpus
    monkeypatch.setitem(sys.modules, "data_prep.builtin", module)
    with pytest.raises(RuntimeError, match="generator crashed"):
        ensure_builtin(root=tmp_path / "corpus")
    assert list(tmp_path.iterdir()) == []


def test_real_builtin_tiny(request):
    pytest.importorskip("data_prep.builtin", reason="the CORPUS part is not written yet")
    ds = request.getfixturevalue("builtin_tiny")  # the session's corpus (tests/conftest.py)
    card = ds.summary()
    assert card.skeleton == "humanml3d" and card.fps == 20.0
    assert card.splits["train"].samples > card.splits["test"].samples > 0
    assert 200 <= card.clips <= 400
    # The ground truth describes the very clip the loader read.
    for name, frames in zip(ds.clips("val").names, ds.clips("val").lengths, strict=True):
        assert ds.attributes(name)["num_frames"] == frames
    assert card.vocabulary > 30
    assert ds.real_names and {s.clip for s in ds.split("real")} <= set(ds.real_names)
    train_clips = set(ds.clips("train").names)
    assert not train_clips & set(ds.real_names)
    assert ds.attributes(ds.clips("train").names[0]) is not None
    item = TextMotionDataset(ds, "train", seed=0)[0]
    assert item["features"].shape[1] == 263 and item["length"] % 4 == 0
    assert WindowDataset(ds, "train", stride=32)[0]["features"].shape == (64, 263)
