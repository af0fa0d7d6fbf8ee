"""Reading HumanML3D / KIT-ML folders: captions, samples, sub-spans, length filter, bad input."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from conftest import fixture_path
from data_folders import write_folder, write_kit_folder

from mogeflow.data import (
    Caption,
    DataWarning,
    LengthPolicy,
    MotionDataset,
    load_dataset,
    parse_caption_line,
    read_captions,
)


@pytest.fixture
def sample_dir():
    return fixture_path("humanml3d_sample/new_joint_vecs/012314.npy").parents[1]


@pytest.fixture
def folder(tmp_path, sample_dir):
    return write_folder(tmp_path / "ds", sample_dir)


def open_dataset(path, tmp_path, **kwargs):
    return load_dataset(path, cache_dir=tmp_path / "cache", progress=False, **kwargs)


def test_caption_line_fields():
    c = parse_caption_line("a person jumps up.#a/DET person/NOUN jump/VERB up/ADV#1.5#nan\n")
    assert c == Caption("a person jumps up.", ("a/DET", "person/NOUN", "jump/VERB", "up/ADV"),
                        1.5, 0.0)
    assert c.words == ["a", "person", "jump", "up"]
    assert c.pos == ["DET", "NOUN", "VERB", "ADV"]
    assert not c.whole_clip
    assert parse_caption_line(c.to_line()) == c
    assert parse_caption_line("walks#walk/VERB#0.0#0.0").whole_clip


@pytest.mark.parametrize("line, message", [
    ("a person walks#a/DET person/NOUN walk/VERB", "needs 4"),
    ("#a/DET#0.0#0.0", "empty caption"),
    ("a person walks#a person walk/VERB#0.0#0.0", "word/POS"),
    ("a person walks#walk/VERB#zero#0.0", "not numbers"),
    ("a person walks#walk/VERB#3.0#2.0", "not a valid interval"),
])
def test_bad_caption_lines(line, message):
    with pytest.raises(ValueError, match=message):
        parse_caption_line(line)


def test_read_captions_lists_bad_lines(tmp_path):
    path = tmp_path / "X.txt"
    path.write_text("a person waves.#a/DET person/NOUN wave/VERB#0.0#0.0\n\n"
                    "broken line without fields\n")
    captions, problems = read_captions(path)
    assert [c.text for c in captions] == ["a person waves."]
    assert [p.item for p in problems] == ["X.txt:3"]
    assert "needs 4" in problems[0].reason


def test_samples_subspans_and_length_filter(folder, tmp_path):
    ds = open_dataset(folder, tmp_path)
    assert ds.skeleton.name == "humanml3d" and ds.fps == 20.0
    train = ds.split("train")
    assert [s.name for s in train] == ["A", "B", "B@20-90", "MA"]
    full = np.load(folder / "new_joint_vecs" / "A.npy")
    span = train[2]
    # 1.0 s .. 4.5 s at 20 fps = frames 20..90 of clip B (the fixture's first 130 frames).
    assert (span.clip, span.start, span.length) == ("B", 20, 70)
    np.testing.assert_array_equal(span.features, full[20:90])
    assert span.texts == ["the person raises both arms."]
    motion = ds.motion(span)
    assert motion.text == "the person raises both arms." and motion.fps == 20.0
    assert motion.joints.shape == (70, 22, 3) and motion.meta["start"] == 20
    # The whole clip B keeps only its whole-clip caption.
    assert train[1].texts == ["a man walks in a straight line."]
    assert train[0].texts[1] == "someone takes a few steps forward."
    with pytest.warns(DataWarning, match=r"(?s)skipped 1 of 2 samples.*shorter than 40 frames: D"):
        test = ds.split("test")
    assert [s.name for s in test] == ["E"]
    assert [(s.item, s.reason) for s in ds.skipped("test")] == [("D", "shorter than 40 frames")]


def test_policy_limits_are_inclusive_and_kit_default(folder, tmp_path):
    ds = open_dataset(folder, tmp_path, policy=LengthPolicy(min_frames=30, max_frames=130))
    with pytest.warns(DataWarning, match=r"A, MA"):
        names = [s.name for s in ds.split("train")]
    assert names == ["B", "B@20-90"]
    assert [s.name for s in ds.split("test")] == ["D", "E"]
    assert LengthPolicy.for_skeleton("kit").min_frames == 24
    with pytest.raises(ValueError, match="min_frames"):
        LengthPolicy(min_frames=2, unit_length=4)


def test_kit_folder_detected_from_width(tmp_path, sample_dir):
    folder = write_kit_folder(tmp_path / "kit", sample_dir)
    ds = open_dataset(folder, tmp_path)
    assert ds.skeleton.name == "kit" and ds.fps == 12.5 and ds.feature_dim == 251
    assert [(s.name, s.length) for s in ds.split("train")] == [("K1", 169), ("K2", 30)]
    with pytest.raises(ValueError, match="shape"):
        _ = open_dataset(folder, tmp_path, skeleton="humanml3d").mean


def test_missing_folders_and_split_files(folder, tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        MotionDataset(tmp_path / "nowhere")
    (folder / "val.txt").unlink()
    ds = open_dataset(folder, tmp_path)
    assert ds.splits == ["train", "test"]
    with pytest.raises(FileNotFoundError, match=r"val\.txt.*splits \['train', 'test'\]"):
        ds.split("val")
    shutil.rmtree(folder / "texts")
    with pytest.raises(FileNotFoundError, match="no texts/ folder"):
        open_dataset(folder, tmp_path)


def test_no_split_file_at_all(folder, tmp_path):
    for split in ("train", "val", "test"):
        (folder / f"{split}.txt").unlink()
    with pytest.raises(FileNotFoundError, match="no split file.*train.txt"):
        open_dataset(folder, tmp_path)


def test_missing_statistics_point_to_write_statistics(folder, tmp_path, sample_dir):
    from mogeflow.data import write_statistics

    (folder / "Std.npy").unlink()
    ds = open_dataset(folder, tmp_path)
    with pytest.raises(FileNotFoundError, match=r"Std\.npy is missing.*write_statistics"):
        _ = ds.std
    mean, std = write_statistics(folder)
    train = np.concatenate([np.load(folder / "new_joint_vecs" / f"{n}.npy")
                            for n in ("A", "B", "MA")])
    np.testing.assert_allclose(mean, train.mean(0), atol=1e-5)
    # Std is averaged within each group, e.g. all 63 ric dims share one value.
    np.testing.assert_allclose(std[4:67], train[:, 4:67].std(0).mean(), rtol=1e-4)
    np.testing.assert_allclose(std[1:3], train[:, 1:3].std(0).mean(), rtol=1e-4)
    np.testing.assert_array_equal(np.load(folder / "Std.npy"), std)


def test_bad_statistics(folder, tmp_path):
    std = np.load(folder / "Std.npy")
    std[7] = 0.0
    np.save(folder / "Std.npy", std)
    with pytest.raises(ValueError, match=r"non-positive std at dims \[7\]"):
        _ = open_dataset(folder, tmp_path).std
    std[7] = np.nan
    np.save(folder / "Std.npy", std)
    with pytest.raises(ValueError, match=r"NaN/inf at dims \[7\]"):
        _ = open_dataset(folder, tmp_path).std


def test_bad_clips_are_listed_with_reasons(folder, tmp_path):
    a = np.load(folder / "new_joint_vecs" / "A.npy")
    nan = a.copy()
    nan[5, 10] = np.nan
    nan[9, 0] = np.inf
    np.save(folder / "new_joint_vecs" / "MA.npy", nan)
    np.save(folder / "new_joint_vecs" / "B.npy", a[:, :251])
    (folder / "train.txt").write_text("A\nB\nMA\nGHOST\nA\n")
    (folder / "texts" / "A.txt").write_text(
        (folder / "texts" / "A.txt").read_text() + "no fields here\n")
    ds = open_dataset(folder, tmp_path)
    with pytest.warns(DataWarning) as record:
        samples = ds.split("train")
    messages = "\n".join(str(w.message) for w in record)
    assert "skipped 4 of 5 clips" in messages
    assert "NaN/inf values in 2 frames: MA" in messages
    assert "features of shape (170, 251), expected (T, 263) for humanml3d: B" in messages
    assert "missing new_joint_vecs/GHOST.npy: GHOST" in messages
    assert "listed twice in train.txt: A" in messages
    assert "A.txt:3" in messages
    assert [s.name for s in samples] == ["A"]
    assert len(samples[0].captions) == 2


def test_clip_without_caption_file_is_reported(folder, tmp_path):
    (folder / "texts" / "C.txt").unlink()
    ds = open_dataset(folder, tmp_path)
    with pytest.warns(DataWarning, match=r"caption file texts/C\.txt missing"):
        table = ds.clips("val")
    assert table.names == ["C"]
    with pytest.warns(DataWarning, match="no usable caption: C"):
        assert ds.split("val") == []


def test_real_subset_and_attributes(folder, tmp_path):
    (folder / "real.txt").write_text("E\n")
    (folder / "attributes").mkdir()
    (folder / "attributes" / "E.json").write_text('{"segments": [{"action": "walk"}]}')
    ds = open_dataset(folder, tmp_path)
    assert ds.splits == ["train", "val", "test", "real"]
    with pytest.warns(DataWarning):
        assert [s.name for s in ds.split("real")] == ["E"]
    assert ds.clips("real").names == ["E"]
    assert ds.attributes("E") == {"segments": [{"action": "walk"}]}
    assert ds.attributes("A") is None
    (folder / "real.txt").write_text("A\n")
    with pytest.raises(ValueError, match=r"not in the test split: \['A'\]"):
        _ = open_dataset(folder, tmp_path).real_names


def test_card_numbers(folder, tmp_path):
    ds = open_dataset(folder, tmp_path)
    with pytest.warns(DataWarning):
        card = ds.summary()
    assert card.clips == 6
    assert card.frames == 170 + 130 + 170 + 100 + 30 + 90
    assert card.hours == pytest.approx(690 / 20 / 3600)
    assert card.captions == 2 + 2 + 2 + 2 + 1 + 2
    assert {s: v.samples for s, v in card.splits.items()} == {"train": 4, "val": 1, "test": 1}
    assert card.splits["test"].skipped_samples == 1
    # Sample lengths 170, 130, 70, 170, 100, 90 frames -> seconds 8.5, 6.5, 3.5, 8.5, 5, 4.5.
    assert card.histogram_counts == [0, 0, 0, 1, 1, 1, 1, 0, 2]
    words = {"a", "person", "walk", "forward", "and", "then", "stop", "someone", "take", "few",
             "step", "once", "man", "in", "straight", "line", "the", "raise", "both", "arm"}
    assert card.vocabulary == len(words)
    text = ds.card()
    assert "clips        6" in text and "fingerprint" in text and "8-9" in text
    assert "skeleton='humanml3d'" in repr(ds)
