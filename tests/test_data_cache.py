"""Split caches (one .npz per split, no re-read on a hit) and dataset fingerprints."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
from conftest import fixture_path
from data_folders import write_folder

from mogeflow.data import DatasetFolder, MotionDataset


@pytest.fixture
def folder(tmp_path):
    sample_dir = fixture_path("humanml3d_sample/new_joint_vecs/012314.npy").parents[1]
    return write_folder(tmp_path / "ds", sample_dir)


@pytest.fixture
def reads(monkeypatch):
    """Counts clip files read from disk (every read goes through `DatasetFolder._read_features`)."""
    count = {"n": 0}
    original = DatasetFolder._read_features

    def counting(self, name):
        count["n"] += 1
        return original(self, name)

    monkeypatch.setattr(DatasetFolder, "_read_features", counting)
    return count


def dataset(folder, cache):
    return MotionDataset(folder, cache_dir=cache, progress=False)


def test_second_load_reads_no_clip_file(folder, tmp_path, reads):
    cache = tmp_path / "cache"
    first = dataset(folder, cache).clips("train")
    assert reads["n"] == 3
    assert len(list(cache.glob("ds-train-*.npz"))) == 1
    second = dataset(folder, cache).clips("train")
    assert reads["n"] == 3
    assert second.names == first.names == ["A", "B", "MA"]
    np.testing.assert_array_equal(second.features, first.features)
    assert second.captions == first.captions
    np.testing.assert_array_equal(second.clip(1),
                                  np.load(folder / "new_joint_vecs" / "B.npy"))


def test_touching_a_file_rereads_but_keeps_the_fingerprint(folder, tmp_path, reads):
    cache = tmp_path / "cache"
    before = dataset(folder, cache).fingerprint
    assert reads["n"] == 6
    st = (folder / "texts" / "C.txt").stat()
    os.utime(folder / "texts" / "C.txt", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    after = dataset(folder, cache).fingerprint
    assert reads["n"] == 7  # only val (clip C) was re-read
    assert after == before


def test_fingerprint_follows_content(folder, tmp_path):
    cache = tmp_path / "cache"
    base = dataset(folder, cache).fingerprint
    copy = shutil.copytree(folder, tmp_path / "copy")
    assert dataset(copy, cache).fingerprint == base

    x = np.load(folder / "new_joint_vecs" / "E.npy")
    x[10, 3] += 0.01
    np.save(folder / "new_joint_vecs" / "E.npy", x)
    changed_clip = dataset(folder, cache).fingerprint
    assert changed_clip != base

    (copy / "texts" / "A.txt").write_text("a person jogs.#a/DET person/NOUN jog/VERB#0.0#0.0\n")
    changed_caption = dataset(copy, cache).fingerprint
    assert changed_caption not in (base, changed_clip)

    mean = np.load(copy / "Mean.npy")
    np.save(copy / "Mean.npy", mean + 1e-3)
    assert dataset(copy, cache).fingerprint not in (base, changed_clip, changed_caption)


def test_damaged_cache_file_is_rebuilt(folder, tmp_path, reads):
    cache = tmp_path / "cache"
    dataset(folder, cache).clips("val")
    (path,) = cache.glob("ds-val-*.npz")
    path.write_bytes(b"not an npz")
    assert dataset(folder, cache).clips("val").names == ["C"]
    assert reads["n"] == 2


def test_without_cache_nothing_is_written(folder, tmp_path):
    ds = MotionDataset(folder, cache_dir=tmp_path / "cache", use_cache=False, progress=False)
    assert ds.clips("train").names == ["A", "B", "MA"]
    assert not (tmp_path / "cache").exists()


def test_default_cache_root_follows_env(folder, tmp_path, monkeypatch):
    monkeypatch.setenv("MOGEFLOW_CACHE", str(tmp_path / "mc"))
    MotionDataset(folder, progress=False).clips("val")
    assert len(list((tmp_path / "mc" / "splits").glob("ds-val-*.npz"))) == 1
