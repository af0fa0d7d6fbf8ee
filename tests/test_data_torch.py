"""Normalisation variants, unit cropping, window / text-motion datasets and padded batches."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
import torch
from conftest import fixture_path
from data_folders import write_folder
from torch.utils.data import DataLoader

from mogeflow.data import (
    MAX_MOTION_FRAMES,
    DataWarning,
    MotionDataset,
    Normalizer,
    Skipped,
    TextMotionDataset,
    WindowDataset,
    collate_padded,
    tokenizer_std,
    unit_crop,
)
from mogeflow.data.problems import EXAMPLES, SkipReport


@pytest.fixture
def ds(tmp_path):
    sample_dir = fixture_path("humanml3d_sample/new_joint_vecs/012314.npy").parents[1]
    folder = write_folder(tmp_path / "ds", sample_dir)
    return MotionDataset(folder, cache_dir=tmp_path / "cache", progress=False)


def test_normalisation_variants_by_hand(ds):
    x = ds.clips("train").clip(0)[:5]
    plain = ds.normalizer("plain").normalize(x)
    np.testing.assert_allclose(plain, (x - ds.mean) / ds.std, rtol=1e-6)
    tok = ds.normalizer("tokenizer")
    # Root dims 0:4 and the contacts 259:263 get std / 5; the other 255 dims keep theirs.
    np.testing.assert_array_equal(tok.std[:4], ds.std[:4] / 5)
    np.testing.assert_array_equal(tok.std[259:], ds.std[259:] / 5)
    np.testing.assert_array_equal(tok.std[4:259], ds.std[4:259])
    np.testing.assert_allclose(tok.normalize(x)[:, [0, 3, 260]], 5 * plain[:, [0, 3, 260]],
                               rtol=1e-5)
    np.testing.assert_allclose(tok.normalize(x)[:, 4:259], plain[:, 4:259], rtol=1e-6)
    np.testing.assert_array_equal(tokenizer_std(ds.std, "humanml3d"), tok.std)
    # KIT: the contacts are the last four of 251 dims.
    kit = tokenizer_std(np.ones(251, np.float32), "kit")
    assert np.nonzero(kit != 1)[0].tolist() == [0, 1, 2, 3, 247, 248, 249, 250]


def test_normalizer_round_trip_numpy_and_torch(ds):
    norm = ds.normalizer("tokenizer")
    x = ds.clips("val").clip(0)
    np.testing.assert_allclose(norm.denormalize(norm.normalize(x)), x, atol=1e-4)
    t = torch.tensor(x, dtype=torch.float64)
    back = norm.denormalize(norm.normalize(t))
    assert back.dtype == torch.float64
    torch.testing.assert_close(back, t)
    assert norm.fingerprint != ds.normalizer("plain").fingerprint
    with pytest.raises(ValueError, match="'plain' or 'tokenizer'"):
        ds.normalizer("feat_bias")
    with pytest.raises(ValueError, match=r"shape \(263,\)"):
        Normalizer.from_statistics(np.zeros(251), np.ones(251))


def test_unit_crop():
    assert unit_crop(170, 4) == (0, 168)
    assert unit_crop(43, 4) == (0, 40)
    rng = np.random.default_rng(0)
    starts = {unit_crop(171, 4, rng)[0] for _ in range(200)}
    assert starts == {0, 1, 2, 3}
    lengths = [unit_crop(171, 4, rng, drop_unit_prob=0.5)[1] for _ in range(400)]
    assert set(lengths) == {164, 168}
    assert 0.4 < lengths.count(164) / 400 < 0.6
    assert all(s + n <= 171 for s, n in (unit_crop(171, 4, rng, 0.5) for _ in range(200)))


def test_window_dataset_indexes_every_window(ds):
    windows = WindowDataset(ds, "train", window=64, stride=1)
    # Clips A, B, MA: 170, 130, 170 frames -> 107 + 67 + 107 windows.
    assert len(windows) == 107 + 67 + 107
    item = windows[107 + 5]
    assert (item["name"], item["start"]) == ("B", 5)
    raw = ds.clips("train").clip(1)[5:69]
    np.testing.assert_allclose(item["features"].numpy(),
                               ds.normalizer("tokenizer").normalize(raw), rtol=1e-6)
    assert windows[len(windows) - 1]["start"] == 106
    with pytest.raises(IndexError):
        windows[len(windows)]
    strided = WindowDataset(ds, "train", window=64, stride=16)
    assert len(strided) == 7 + 5 + 7
    with pytest.warns(DataWarning, match="shorter than the 64-frame window: D"):
        assert len(WindowDataset(ds, "test")) == 90 - 64 + 1
    with pytest.raises(ValueError, match="no clip"), pytest.warns(DataWarning, match="500"):
        WindowDataset(ds, "val", window=500)


def test_short_clips_warning_is_short_and_the_list_is_kept(ds):
    with pytest.warns(DataWarning) as record:
        windows = WindowDataset(ds, "train", window=150)
    (message,) = [str(w.message) for w in record]
    assert "skipped 1 of 3 clips" in message and "shorter than the 150-frame window: B" in message
    assert "full list" not in message  # every name fits in the message
    assert windows.skipped == [Skipped("B", "shorter than the 150-frame window")]


def test_skip_report_names_a_few_and_says_where_the_rest_are():
    names = [f"{i:06d}" for i in range(364)]
    report = SkipReport("clips", "windows of split 'train' of /data", full_list="X.skipped")
    for name in names:
        report.add(name, "shorter than the 64-frame window")
    report.add("M000001", "NaN values")
    message = report.message(total=1000)
    assert message.splitlines() == [
        "skipped 365 of 1000 clips in windows of split 'train' of /data:",
        f"  364 x shorter than the 64-frame window: {', '.join(names[:EXAMPLES])}, ... "
        f"({364 - EXAMPLES} more)",
        "  1 x NaN values: M000001",
        "  full list: X.skipped"]
    assert [s.item for s in report.items][:364] == names


def test_window_loader_is_reproducible(ds):
    windows = WindowDataset(ds, "train", stride=8)

    def order(seed):
        loader = DataLoader(windows, batch_size=4, shuffle=True,
                            generator=torch.Generator().manual_seed(seed))
        batch = next(iter(loader))
        starts = batch["start"].tolist()
        return batch["features"].shape, list(zip(batch["name"], starts, strict=True))

    assert order(3) == order(3)
    assert order(3)[0] == (4, 64, 263)
    assert order(3) != order(4)


def test_text_motion_pairs_and_sampled_captions(ds):
    pairs = TextMotionDataset(ds, "train", mode="pairs", random_crop=False)
    # A: 2 captions, B: 1, B@20-90: 1, MA: 2.
    assert len(pairs) == 6
    assert [pairs[i]["caption"] for i in (0, 1)] == ["a person walks forward and then stops.",
                                                     "someone takes a few steps forward."]
    item = pairs[3]
    assert item["name"] == "B@20-90" and item["length"] == 68
    assert item["tokens"] == ["the/DET", "person/NOUN", "raise/VERB", "both/DET", "arm/NOUN"]
    raw = ds.clips("train").clip(1)[20:88]
    np.testing.assert_allclose(item["features"].numpy(), ds.normalizer().normalize(raw),
                               rtol=1e-6)

    sampled = TextMotionDataset(ds, "train", mode="sample", seed=7, drop_unit_prob=0.3)
    assert len(sampled) == 4
    draws = [(sampled[0]["caption"], sampled[0]["length"]) for _ in range(3)]
    assert len(set(draws)) == 1  # the same item in the same epoch is the same draw
    captions, lengths = set(), set()
    for epoch in range(40):
        sampled.set_epoch(epoch)
        captions.add(sampled[0]["caption"])
        lengths.add(sampled[0]["length"])
        assert sampled[0]["length"] % 4 == 0
    assert captions == {"a person walks forward and then stops.",
                        "someone takes a few steps forward."}
    assert lengths == {164, 168}
    with pytest.raises(ValueError, match="mode"):
        TextMotionDataset(ds, "train", mode="all")

    def crops(seed):
        d = TextMotionDataset(ds, "train", seed=seed)
        return [(d[i]["caption"], d[i]["features"][0, 0].item()) for i in range(len(d))]

    assert crops(torch.Generator().manual_seed(5)) == crops(torch.Generator().manual_seed(5))
    assert crops(1) != crops(2)


def test_collate_padded_masks(ds):
    items = TextMotionDataset(ds, "train", mode="pairs", random_crop=False)
    batch = collate_padded([items[i] for i in (0, 3, 2)])
    assert batch["features"].shape == (3, 168, 263)
    assert batch["lengths"].tolist() == [168, 68, 128]
    assert batch["mask"].dtype == torch.bool
    assert batch["mask"].sum(1).tolist() == [168, 68, 128]
    assert batch["mask"][1, 67] and not batch["mask"][1, 68]
    assert torch.all(batch["features"][1, 68:] == 0)
    torch.testing.assert_close(batch["features"][1, :68], items[3]["features"])
    assert batch["captions"][1] == "the person raises both arms."
    assert batch["names"] == ["A", "B@20-90", "B"]
    assert len(batch["tokens"][1]) == 5

    loader = DataLoader(items, batch_size=6, collate_fn=partial(collate_padded,
                                                              pad_to=MAX_MOTION_FRAMES))
    full = next(iter(loader))
    assert full["features"].shape == (6, 196, 263) and full["mask"].shape == (6, 196)
    with pytest.raises(ValueError, match="more than pad_to=100"):
        collate_padded([items[0]], pad_to=100)
    with pytest.raises(ValueError, match="empty batch"):
        collate_padded([])
    windows = collate_padded([WindowDataset(ds, "train")[i] for i in range(2)])
    assert windows["mask"].all() and "captions" not in windows
